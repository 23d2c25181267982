#version 460
// Epsilon re-trace as a ray query (see gather/eps.rgen): opaque closest
// hit, new origin past it by retrace_eps, again. OWN_BVH: the compute
// backend, the closest hit of the library's own BVH (bvh.glsl).
#ifndef OWN_BVH
#extension GL_EXT_ray_query : require
#endif
#ifdef BVH_PACKET
#extension GL_KHR_shader_subgroup_vote : require
#extension GL_KHR_shader_subgroup_ballot : require
#endif
#include "multihit.glsl"

layout(local_size_x = 8, local_size_y = 8) in;

#ifdef OWN_BVH
#define BVH_STATE Hit
// The closest candidate so far; the limit follows it down.
void bvh_candidate(uint ray, inout Hit best, Hit h, inout float limit) {
    if (h.t < best.t) {
        best = h;
        limit = h.t;
    }
}
#include "bvh.glsl"

// The closest hit of the ray from o in [lo, hi]: false where none.
// `live`: false for lanes with nothing to trace (packets need them in).
bool closest(uint ray, vec3 o, vec3 dir, float lo, float hi, bool live, out Hit h) {
    h.t = 1.0 / 0.0;
#ifndef BVH_PACKET
    if (!live) return false;
#endif
    Ray q;
    q.origin = o;
    q.dir = dir;
    q.tmin = lo;
    q.tmax = hi;
    bvh_trace(ray, q, h, lo, hi, live);
    return !isinf(h.t);
}
#else
#include "rayquery.glsl"
layout(set = 0, binding = BINDING_TLAS) uniform accelerationStructureEXT tlas;

#define BVH_ANY_LANE(b) (b)
bool closest(uint ray, vec3 o, vec3 dir, float lo, float hi, bool live, out Hit h) {
    if (!live) return false;
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFF, o, lo, dir, hi);
    while (rayQueryProceedEXT(q)) {}
    if (rayQueryGetIntersectionTypeEXT(q, true) != gl_RayQueryCommittedIntersectionTriangleEXT) return false;
    RQ_HIT(h, q, true);
    return true;
}
#endif

void trace_at(uvec2 tile, uint li) {
#ifdef BVH_PACKET
    uvec2 id = bvh_packet_pixel(tile, li);
#else
    uvec2 id = tile * 8u + uvec2(li % 8u, li / 8u);
#endif
    uint ray = id.y * pc.launch_width + id.x;
    bool live = id.x < pc.launch_width && ray < pc.ray_count;
#ifndef BVH_PACKET
    if (!live) return;
#endif
    Ray r = load_ray_or_none(ray, live);
    vec3 o = r.origin;
    float base = 0.0;
    uint count = 0u, found = 0u, passes = 0u;
    // `done` lanes sit the rest out (a packet goes on while any lane traces).
    bool done = !live;
    while (BVH_ANY_LANE(!done)) {
        float lo = count == 0u ? r.tmin : 0.0;
        Hit h;
        bool hit = closest(ray, o, r.dir, lo, r.tmax - base, !done, h);
        if (done) continue;
        passes++;
        if (!hit) {
            done = true;
            continue;
        }
        found++;
        if (count == pc.capacity) {
            done = true;
            continue;
        }
        float t = h.t;
        h.t = base + t;
        store_hit(slot_of(ray, count), h);
        count++;
        if (count == pc.capacity && (pc.flags & FLAG_ALL_HITS) == 0u) {
            done = true;
            continue;
        }
        float step = t + pc.retrace_eps;
        o += step * r.dir;
        base += step;
    }
    if (live) store_stats(ray, RayStats(count, found, 0u, found, 0u, passes, 1.0 / 0.0, NO_SIMD));
}

#include "tiles.glsl"
