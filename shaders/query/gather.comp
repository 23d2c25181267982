#version 460
// Gathering as an inline ray query: the same insertion, keep-N, merge and
// culling code as the any-hit shader (insert.glsl), driven by a
// rayQueryProceedEXT loop that never confirms a candidate, except the N-th
// of a full buffer when culling.
//
// Workgroups are 8x8 tiles of the launch grid. Camera rays are launched
// with the image width as the grid width, so a tile is an 8x8 pixel block:
// neighbouring rays, similar BVH paths, less divergence than 64 pixels of
// one row (the ray tracing pipeline gets the same 2D launch).
//
// OWN_BVH: the compute backend, the same body traversing the library's own
// BVH (bvh.glsl) instead of a ray query: no ray tracing extension needed.
#ifndef OWN_BVH
#extension GL_EXT_ray_query : require
#endif
#ifdef BVH_PACKET
#extension GL_KHR_shader_subgroup_vote : require
#extension GL_KHR_shader_subgroup_ballot : require
#endif
#include "multihit.glsl"
#include "insert.glsl"
#ifdef OWN_BVH
#define BVH_STATE GatherState
// Culling on our own traversal needs no accept: the limit follows the N-th
// closest stored hit whenever the slots are full (true N-th culling), and
// keeps OWN_CULL_SLACK x tie_slack beyond it, the interval the driver's
// path leaves to its tie probe (probe_begin: + 2 slack, and one more for a
// merge that moves the N-th hit by up to merge_eps), so every candidate
// that could be kept or merged into the N closest is still reported and
// no ray needs probing (gather_end flags none).
#define OWN_CULL_SLACK 3.0
void bvh_candidate(uint ray, inout GatherState g, Hit h, inout float limit) {
    on_candidate(ray, g, h);
#ifdef MODE_CULL
    if (g.count > 0u && g.count == ray_capacity(ray)) {
        // on_candidate committed h if it is the N-th; a closer one moves
        // the N-th hit nearer.
#ifdef SORT_PROGRESSIVE
        g.committed = g.last_t;  // the farthest of the sorted slots, kept by insert_hit
#else
        g.committed = farthest_t(ray, g.count);
#endif
        limit = min(limit, g.committed + OWN_CULL_SLACK * tie_slack(g.committed));
    }
#endif
}
#include "bvh.glsl"
#else
#include "rayquery.glsl"
#endif

layout(local_size_x = 8, local_size_y = 8) in;
#ifndef OWN_BVH
layout(set = 0, binding = BINDING_TLAS) uniform accelerationStructureEXT tlas;
#endif

#ifdef BVH_PACKET
// Packet traversal needs every lane of a subgroup in the loop: no early
// return before it; a lane without a ray traces an empty interval.
void trace_at(uvec2 tile, uint li) {
    uvec2 id = bvh_packet_pixel(tile, li);
    uint ray = id.y * pc.launch_width + id.x;
    bool live = id.x < pc.launch_width && ray < pc.ray_count;
    Ray r = load_ray_or_none(ray, live);
    GatherState g;
    float lo = 1.0, hi = 0.0;
    if (live) {
        lo = r.tmin;
        hi = r.tmax;
#ifdef MODE_PROBE
        live = probe_begin(ray, r, g, lo, hi);
#else
        g = gather_begin();
#endif
    }
    bvh_trace(ray, r, g, lo, hi, live);
    if (live) {
#ifdef MODE_PROBE
        probe_end(ray, g);
#else
        gather_end(ray, g);
#endif
    }
}
#else
void trace_at(uvec2 tile, uint li) {
    uvec2 id = tile * 8u + uvec2(li % 8u, li / 8u);
    uint ray = id.y * pc.launch_width + id.x;
    if (id.x >= pc.launch_width || ray >= pc.ray_count) return;
    Ray r = load_ray(ray);
    GatherState g;
    float lo = r.tmin, hi = r.tmax;
#ifdef MODE_PROBE
    if (!probe_begin(ray, r, g, lo, hi)) return;
#else
    g = gather_begin();
#endif
#ifdef OWN_BVH
    bvh_trace(ray, r, g, lo, hi, true);
#else
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsNoOpaqueEXT, 0xFF, r.origin, lo, r.dir, hi);
    while (rayQueryProceedEXT(q)) {
        if (rayQueryGetIntersectionTypeEXT(q, false) != gl_RayQueryCandidateIntersectionTriangleEXT) continue;
        Hit h;
        RQ_HIT(h, q, false);
        if (on_candidate(ray, g, h)) rayQueryConfirmIntersectionEXT(q);
    }
#endif
#ifdef MODE_PROBE
    probe_end(ray, g);
#else
    gather_end(ray, g);
#endif
}
#endif

#include "tiles.glsl"
