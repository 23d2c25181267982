#version 460
// Post-traversal selection sort (paper section 2.2): one invocation per ray
// sorts that ray's gathered slots by (t, inst, geom, prim) and adds its swap
// count to the ray's statistics.
#include "multihit.glsl"

layout(local_size_x = 64) in;

void main() {
    // A ray's sort costs its hits squared: spread, as traversal is.
    uint group = spread_row(gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x,
                            gl_NumWorkGroups.x * gl_NumWorkGroups.y);
    uint ray = group * 64u + gl_LocalInvocationID.x;
    if (ray >= pc.ray_count) return;
    RayStats s = load_stats(ray);
    uint64_t base = slot_of(ray, 0u);
    uint swaps = 0u;
    for (uint i = 0u; i + 1u < s.count; i++) {
        uint m = i;
        Hit mh = load_hit(base + uint64_t(i));
        for (uint j = i + 1u; j < s.count; j++) {
            SORT_STEP(s.simd);
            Hit e = load_hit(base + uint64_t(j));
            if (hit_less(e, mh)) { m = j; mh = e; }
        }
        if (m != i) {
            store_hit(base + uint64_t(m), load_hit(base + uint64_t(i)));
            store_hit(base + uint64_t(i), mh);
            swaps++;
        }
    }
    s.swaps += swaps;
    store_stats(ray, s);
}
