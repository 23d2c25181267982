#version 460
// Exact next-hit as a ray query (see nexthit.glsl): the closest phase
// confirms the best candidate so far, the tie phase confirms nothing.
// OWN_BVH: the compute backend, the same searches over the library's own
// BVH (bvh.glsl): the closest phase lowers the limit to the best so far.
#ifndef OWN_BVH
#extension GL_EXT_ray_query : require
#endif
#ifdef BVH_PACKET
#extension GL_KHR_shader_subgroup_vote : require
#extension GL_KHR_shader_subgroup_ballot : require
#endif
#include "multihit.glsl"
#include "insert.glsl"
#include "nexthit.glsl"

layout(local_size_x = 8, local_size_y = 8) in;

#ifdef OWN_BVH
#define BVH_STATE NextState
void bvh_candidate(uint ray, inout NextState p, Hit h, inout float limit) {
    if (next_candidate(p, h)) limit = min(limit, h.t);
}
#include "bvh.glsl"

// `live`: false for lanes with nothing to search (packets need them in).
void search(inout NextState p, Ray r, float lo, float hi, bool live) {
#ifndef BVH_PACKET
    if (!live) return;
#endif
    bvh_trace(p.ray, r, p, lo, hi, live);
}
#else
#include "rayquery.glsl"
layout(set = 0, binding = BINDING_TLAS) uniform accelerationStructureEXT tlas;

#define BVH_ANY_LANE(b) (b)
void search(inout NextState p, Ray r, float lo, float hi, bool live) {
    if (!live) return;
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsNoOpaqueEXT, 0xFF, r.origin, lo, r.dir, hi);
    while (rayQueryProceedEXT(q)) {
        if (rayQueryGetIntersectionTypeEXT(q, false) != gl_RayQueryCandidateIntersectionTriangleEXT) continue;
        Hit h;
        RQ_HIT(h, q, false);
        if (next_candidate(p, h)) rayQueryConfirmIntersectionEXT(q);
    }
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
    NextState p;
    p.last = before_all();
    p.candidates = 0u;
    p.ray = ray;
    p.count = 0u;
    uint count = 0u, found = 0u, passes = 0u;
    // Each round: the closest hit past the last, then its ties. `done`
    // lanes sit the rest out (a packet goes on while any lane searches).
    bool done = !live;
    while (BVH_ANY_LANE(!done)) {
        float lo = count == 0u ? r.tmin : max(r.tmin, p.last.t - tie_window(p.last.t));
        p.best = no_hit();
        p.phase = PHASE_CLOSEST;
        search(p, r, lo, r.tmax, !done);
        bool ties = false;
        if (!done) {
            passes++;
            if (isinf(p.best.t)) {
                done = true;
            } else {
                found++;
                done = count == pc.capacity;
                ties = !done;
            }
        }
        float t = p.best.t;
        float w = tie_window(t);
        if (ties) p.phase = PHASE_TIES;
        search(p, r, max(lo, t - w), min(r.tmax, t + w), ties);
        if (ties) {
            passes++;
            store_hit(slot_of(ray, count), p.best);
            count++;
            p.count = count;
            p.last = p.best;
            if (count == pc.capacity && (pc.flags & FLAG_ALL_HITS) == 0u) done = true;
        }
    }
    if (live) store_stats(ray, RayStats(count, found, 0u, p.candidates, 0u, passes, 1.0 / 0.0, NO_SIMD));
}

#include "tiles.glsl"
