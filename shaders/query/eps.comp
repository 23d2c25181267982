#version 460
// Epsilon re-trace as a ray query (see gather/eps.rgen): opaque closest
// hit, new origin past it by retrace_eps, again.
#extension GL_EXT_ray_query : require
#include "multihit.glsl"
#include "rayquery.glsl"

layout(local_size_x = 8, local_size_y = 8) in;
layout(set = 0, binding = BINDING_TLAS) uniform accelerationStructureEXT tlas;

void main() {
    uvec2 id = gl_GlobalInvocationID.xy;
    uint ray = id.y * pc.launch_width + id.x;
    if (id.x >= pc.launch_width || ray >= pc.ray_count) return;
    Ray r = load_ray(ray);
    vec3 o = r.origin;
    float base = 0.0;
    uint count = 0u, found = 0u, passes = 0u;
    for (;;) {
        rayQueryEXT q;
        float lo = count == 0u ? r.tmin : 0.0;
        rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFF, o, lo, r.dir, r.tmax - base);
        while (rayQueryProceedEXT(q)) {}
        passes++;
        if (rayQueryGetIntersectionTypeEXT(q, true) != gl_RayQueryCommittedIntersectionTriangleEXT) break;
        found++;
        if (count == pc.capacity) break;
        Hit h;
        RQ_HIT(h, q, true);
        float t = h.t;
        h.t = base + t;
        store_hit(slot_of(ray, count), h);
        count++;
        if (count == pc.capacity && (pc.flags & FLAG_ALL_HITS) == 0u) break;
        float step = t + pc.retrace_eps;
        o += step * r.dir;
        base += step;
    }
    store_stats(ray, RayStats(count, found, 0u, found, 0u, passes, 1.0 / 0.0, NO_SIMD));
}
