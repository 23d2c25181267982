#version 460
// Exact-size output: the exclusive prefix sum of per-ray slot counts into
// CSR offsets (ray r's slots are offsets[r] .. offsets[r + 1]), as a
// multi-level block scan. Each workgroup scans 1024 values (256 lanes x 4)
// in shared memory and writes its total to `sums`; the host scans the
// sums the same way, level by level, until one block holds them, then adds
// each block's scanned sum back (phase 2).
//   phase 0: values = min(RayStats.candidates, clamp_to) of `valid` rays,
//            0 past them (so offsets[ray_count] is the total)
//   phase 1: values = a u32 array (the level below's sums)
//   phase 2: dst[i] += sums[i / 1024]
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_scalar_block_layout : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require

layout(local_size_x = 256) in;

layout(push_constant, scalar) uniform ScanPush {
    uint64_t src;
    uint64_t dst;
    uint64_t sums;
    uint n;          // values at this level
    uint valid;      // phase 0: rays with statistics
    uint phase;
    uint clamp_to;   // phase 0: slots per ray at most (N), or 0xffffffff
} sp;

layout(buffer_reference, scalar, buffer_reference_align = 4) buffer Words { uint v[]; };

// RayStats is 10 words; candidates is word 3 (shaders/include/multihit.glsl).
#define STATS_WORDS 10u
#define CANDIDATES 3u

uint value(uint i) {
    if (i >= sp.n) return 0u;
    if (sp.phase == 0u) {
        if (i >= sp.valid) return 0u;
        return min(Words(sp.src).v[i * STATS_WORDS + CANDIDATES], sp.clamp_to);
    }
    return Words(sp.src).v[i];
}

shared uint lane_sums[256];

void main() {
    // Wide dispatches come as 2D grids (ComputePipeline::record).
    uint block = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
    if (block * 1024u >= sp.n) return;
    uint lane = gl_LocalInvocationID.x;
    uint base = block * 1024u + lane * 4u;
    if (sp.phase == 2u) {
        uint add = Words(sp.sums).v[block];
        for (uint k = 0u; k < 4u; k++) {
            if (base + k < sp.n) Words(sp.dst).v[base + k] += add;
        }
        return;
    }
    uint own[4];
    uint total = 0u;
    for (uint k = 0u; k < 4u; k++) {
        own[k] = total;
        total += value(base + k);
    }
    lane_sums[lane] = total;
    barrier();
    // Inclusive scan of the lanes' totals (Hillis-Steele).
    for (uint off = 1u; off < 256u; off <<= 1u) {
        uint v = lane >= off ? lane_sums[lane - off] : 0u;
        barrier();
        lane_sums[lane] += v;
        barrier();
    }
    uint before = lane_sums[lane] - total;
    for (uint k = 0u; k < 4u; k++) {
        if (base + k < sp.n) Words(sp.dst).v[base + k] = before + own[k];
    }
    if (lane == 255u) Words(sp.sums).v[block] = lane_sums[255];
}
