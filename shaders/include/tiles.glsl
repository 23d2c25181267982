// tiles.glsl: the 8x8 tiles of the launch grid that a compute kernel's
// workgroups trace. Included last by shaders/query/*.comp, which define
//   void trace_at(uvec2 tile, uint li)
// (the ray of invocation `li`, 0..63, of the tile's 8x8 workgroup).
//
// On a GPU each workgroup traces its own tile. A CPU driver's thread pool
// hands each of its T threads one contiguous 1/T of a dispatch's
// workgroups (lavapipe's lp_cs_tpool), so a scene that fills part of the
// image leaves threads idle (m35 at 512x512: 81% of the traversal work in
// the top half). There (pc.tiles, set on CPU devices with ballots) the
// tracer dispatches a few workgroups and each subgroup takes whole tiles
// from that counter in row order until none is left: every thread works
// to the end, and at any moment the threads trace neighbouring tiles, so
// each core's cache holds what its next tile needs. Whole tiles per take
// keep the atomics rare; subgroups, not workgroups, take them because a
// workgroup barrier costs lavapipe more than the balance gains (and a
// subgroup barrier on shared memory nearly as much).

#ifdef SIMD_ON
layout(buffer_reference, scalar, buffer_reference_align = 4) buffer TileCounterRef { uint v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer TileListRef { uint v; };

// Subgroup-uniform: the next tile of the shared counter.
uint take_tile() {
    uint t = 0u;
    if (subgroupElect()) t = atomicAdd(TileCounterRef(pc.tiles).v, 1u);
    return subgroupBroadcastFirst(t);
}
#endif

void main() {
#ifdef SIMD_ON
    if (pc.tiles != 0ul) {
        // The launch grid in tiles (rays are launched as rows of launch_width).
        uint rows = uint((uint64_t(pc.ray_count) + uint64_t(pc.launch_width) - 1ul) /
                         uint64_t(pc.launch_width));
        uint across = (pc.launch_width + 7u) / 8u;
        uint tiles = across * ((rows + 7u) / 8u);
        // FLAG_LIVE_TILES: only the tiles listed after the two counters
        // (their count, then their indices, in row order); the host found
        // every ray of the others misses the scene's box, and writes their
        // statistics itself (src/tracer/live_tiles.rs).
        bool listed = (pc.flags & FLAG_LIVE_TILES) != 0u;
        if (listed) tiles = TileListRef(pc.tiles + 8ul).v;
        for (uint t = take_tile(); t < tiles; t = take_tile()) {
            uint at = listed ? TileListRef(pc.tiles + 12ul + 4ul * uint64_t(t)).v : t;
            uvec2 tile = uvec2(at % across, at / across);
#ifdef BVH_WIDE
            // One ray at a time, every lane on it (bvh.glsl's wide traversal).
            for (uint li = 0u; li < 64u; li++) trace_at(tile, li);
#else
            for (uint li = gl_SubgroupInvocationID; li < 64u; li += gl_SubgroupSize) trace_at(tile, li);
#endif
        }
        return;
    }
#endif
#ifdef BVH_WIDE
    for (uint li = gl_SubgroupID; li < 64u; li += gl_NumSubgroups) trace_at(gl_WorkGroupID.xy, li);
#else
    trace_at(gl_WorkGroupID.xy, gl_LocalInvocationIndex);
#endif
}
