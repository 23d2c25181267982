// multihit.glsl: the one header for hit records, rays, per-ray statistics,
// push constants and bindings. Mirrored in Rust by src/passes/layout.rs
// (#[repr(C)] structs with size assertions): change both together.
//
// Variants (set by build.rs from src/passes/variants.rs):
//   LAYOUT_AOS | LAYOUT_SOA        hit buffer layout (paper section 2.2)
//   SORT_PROGRESSIVE | SORT_UNSORTED | SORT_HOST
//                                  insertion sort in any-hit, gather unsorted, or
//                                  append every candidate for the host to sort
//                                  and merge (the own BVH's all-hit gather)
//   BARY_ON | BARY_OFF             record barycentrics
//   MODE_KEEP | MODE_CULL | MODE_PROBE
//                                  keep-N (ignore every candidate); N-closest
//                                  with node culling (accept the candidate that
//                                  becomes the N-th of a full buffer so tmax
//                                  shrinks, Gribble 2019); the tie probe that
//                                  follows culling (see RAY_TIED)
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_scalar_block_layout : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#ifdef SIMD_ON
// Where the device has subgroup ballots in this stage (src/vk/context.rs
// decides per stage): sort SIMD utilisation (SORT_STEP), and compute
// kernels sharing out tiles on CPU devices (tiles.glsl).
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_ballot : require
#endif
#ifdef BVH_WIDE
// The wide traversal (bvh.glsl): one ray per subgroup, lanes are children.
#extension GL_KHR_shader_subgroup_vote : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#endif

#define BINDING_TLAS 0

// The shared structs (Ray, SortSimd, RayStats, the push constants `pc`,
// the geometry and instance tables, the own BVH's records), the FLAG_*
// and RAY_* bits and each struct's X_SIZE, generated from
// src/layout/shared.rs with the Rust mirrors.
#include "layout.glsl"

// One hit as the shaders handle it. Order is (t, inst, geom, prim), i.e.
// (t, key); see hit_less. A hit loaded from the slots (load_hit) carries t,
// key and bary only: its prim, geom and inst read 0xffffffff (the host
// decodes them from the key), so compare stored hits by key.
struct Hit {
    float t;
    uint key;   // the triangle's rank in (inst, geom, prim) order: src/layout/record.rs
    uint prim;  // triangle index within its geometry (the caller's index)
    uint geom;  // geometry index within the instance's mesh (the caller's)
    uint inst;  // the scene's instance index (the caller's)
#ifdef BARY_ON
    vec2 bary;  // barycentrics of vertices 1 and 2
#endif
};

// SIMD utilisation of the sort (paper Table 1, Figure 5). Every iteration of
// a sort loop is a step; at each step a lane adds 1/a, a = the lanes of its
// subgroup in that loop (a ballot), and 1/S, S = the subgroup size. Summed
// over the lanes of one subgroup iteration both give 1 and a/S, so over any
// set of rays utilisation = sum(full) / sum(groups): the mean share of
// active lanes per subgroup iteration of the sort. Without ballots in the
// stage (SIMD_OFF) only steps are counted and groups stays 0.
#ifdef SIMD_ON
// A trace that stores counts only (FLAG_COUNTS_ONLY) skips the ballot: on
// lavapipe it is a loop over the lanes at every step of every insertion.
#define SORT_STEP(s)                                                                            \
    {                                                                                           \
        s.steps++;                                                                              \
        if ((pc.flags & FLAG_COUNTS_ONLY) == 0u) {                                              \
            s.groups += 1.0 / float(subgroupBallotBitCount(subgroupBallot(true)));              \
            s.full += 1.0 / float(gl_SubgroupSize);                                             \
        }                                                                                       \
    }
#else
#define SORT_STEP(s) { s.steps++; }
#endif
#define NO_SIMD SortSimd(0u, 0.0, 0.0)

// Culling ended with the ray's N-th hit within merge_eps of the committed t.
// The driver drops candidates at t >= the committed t (and its f32 box tests
// may cull one a few ulps below it), and one of those may tie the N-th hit
// (equal t, smaller id) or merge with it, so the probe pass traces such rays
// again over [committed - eps, committed + 2 eps] only, ignoring everything,
// and inserts what it finds that is not stored yet: RAY_TIED.

// Per-ray state carried in the ray payload while traversal runs.
struct GatherState {
    uint count;
    uint found;
    uint swaps;
    uint candidates;
    float committed;  // culling: t of the last accepted candidate (own BVH: of the N-th stored hit), else +inf
    SortSimd simd;
    float last_t;  // progressive sort: t of the farthest stored hit (slot count - 1); -inf when none or not known
    uint last_key;  // and its key (with last_t, where count > 0)
};


// Ray tracing stages hand the hit slots from raygen to any-hit and back
// within one ray: their shaders define HIT_MEMORY as shadercallcoherent
// before including this header, so those writes are visible across the
// shader calls (GL_EXT_ray_tracing); compute needs nothing.
#ifndef HIT_MEMORY
#define HIT_MEMORY
#endif
layout(buffer_reference, scalar, buffer_reference_align = 4) buffer RayRef { Ray v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) HIT_MEMORY buffer StatsRef { RayStats v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) HIT_MEMORY buffer FloatRef { float v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) HIT_MEMORY buffer UintRef { uint v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) HIT_MEMORY buffer Vec2Ref { vec2 v; };
layout(buffer_reference, scalar, buffer_reference_align = 8) buffer AddrRef { uint64_t v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) buffer TriRef { uvec3 v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) buffer Vec3Ref { vec3 v; };

layout(buffer_reference, scalar, buffer_reference_align = 8) readonly buffer GeometryEntryRef { GeometryEntry v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer InstanceEntryRef { InstanceEntry v; };
InstanceEntry instance_entry(uint inst) {
    return InstanceEntryRef(pc.instances + INSTANCE_ENTRY_SIZE * uint64_t(inst)).v;
}


// All addressing is 64-bit so buffers past maxStorageBufferRange (and 2^32
// elements) work.
uint csr_offset(uint ray) { return UintRef(pc.offsets + 4ul * uint64_t(ray)).v; }
uint64_t slot_of(uint ray, uint k) {
    if ((pc.flags & FLAG_CSR) != 0u) return uint64_t(csr_offset(ray)) + uint64_t(k);
    return uint64_t(ray) * uint64_t(pc.capacity) + uint64_t(k);
}
// Slots of one ray: the fixed capacity, or its share of the exact-size buffer.
uint ray_capacity(uint ray) {
    if ((pc.flags & FLAG_CSR) != 0u) return csr_offset(ray + 1u) - csr_offset(ray);
    return pc.capacity;
}

// The row of a dispatch's `rows` rows that its i-th row of workgroups
// works on. A CPU driver's thread pool hands each of its T threads one
// contiguous 1/T of a dispatch's workgroups (lavapipe's lp_cs_tpool, x
// fastest), so a scene that fills one part of the image leaves threads
// idle: on m35 at 512x512 the top half holds 81% of the traversal work.
// With FLAG_SPREAD (set on CPU devices) rows go in a bit-reversal-like
// order (even rows first, recursively), so any contiguous share of them
// interleaves over the whole image. A bijection on [0, rows) for every
// rows. For the passes whose invocations cannot share out their work
// (ray tracing launches, the post-pass sort); compute traversal kernels
// take tiles from a counter instead (tiles.glsl), which also keeps each
// core on neighbouring tiles.
uint spread_row(uint i, uint rows) {
    if ((pc.flags & FLAG_SPREAD) == 0u) return i;
    uint row = 0u, step = 1u;
    while (rows > 1u) {
        uint evens = (rows + 1u) / 2u;
        if (i < evens) {
            rows = evens;
        } else {
            i -= evens;
            rows -= evens;
            row += step;
        }
        step *= 2u;
    }
    return row;
}
// Launch row y of `rows`: bands of 8 rows (as tall as a compute tile, so
// a core keeps to neighbouring rows) in spread_row order; the rows past
// the last full band stay where they are.
uint spread_launch_row(uint y, uint rows) {
    uint bands = rows / 8u;
    if (y >= bands * 8u) return y;
    return spread_row(y / 8u, bands) * 8u + y % 8u;
}
// A ray tracing stage's ray.
#define LAUNCH_RAY() \
    (spread_launch_row(gl_LaunchIDEXT.y, gl_LaunchSizeEXT.y) * pc.launch_width + gl_LaunchIDEXT.x)

// Rays and statistics as 64-bit words (RAY_FROM_WORDS, RAY_STATS_PAIRS:
// layout.glsl): on a CPU device each per-lane load or store is a loop over
// the lanes whatever its width. Both records are 8-byte aligned.
// The one pair of 64-bit word types: read-only inputs (rays, the own BVH)
// and the hit memory (statistics, hit records: record.glsl).
layout(buffer_reference, scalar, buffer_reference_align = 8) readonly buffer WordRef { uint64_t v; };
layout(buffer_reference, scalar, buffer_reference_align = 8) HIT_MEMORY buffer HitWordRef { uint64_t v; };
uvec2 load_word64(uint64_t a) { return unpackUint2x32(WordRef(a).v); }
#define MH_WORD(k) p[(k) >> 1u][(k) & 1u]
Ray load_ray(uint ray) {
    uint64_t a = pc.rays + RAY_SIZE * uint64_t(ray);
    uvec2 p[RAY_WORDS64];
    for (uint k = 0u; k < RAY_WORDS64; k++) p[k] = load_word64(a + 8ul * k);
    return RAY_FROM_WORDS(MH_WORD);
}
// Packet kernels keep lanes without a ray in the loop: they get an empty
// ray (tmin = tmax = 0) instead of a load past the ray buffer.
Ray load_ray_or_none(uint ray, bool live) {
    if (live) return load_ray(ray);
    return Ray(vec3(0.0), 0.0, vec3(0.0, 0.0, 1.0), 0.0);
}

#define MH_STORE_STATS(k, lo, hi) HitWordRef(a + 8ul * (k)).v = packUint2x32(uvec2(lo, hi));
void store_stats(uint ray, RayStats s) {
    uint64_t a = pc.stats + RAY_STATS_SIZE * uint64_t(ray);
    RAY_STATS_PAIRS(s, MH_STORE_STATS)
}
RayStats load_stats(uint ray) {
    uint64_t a = pc.stats + RAY_STATS_SIZE * uint64_t(ray);
    uvec2 p[RAY_STATS_WORDS64];
    for (uint k = 0u; k < RAY_STATS_WORDS64; k++) p[k] = unpackUint2x32(HitWordRef(a + 8ul * k).v);
    return RAY_STATS_FROM_WORDS(MH_WORD);
}

// The stored record (generated from src/layout/record.rs): HitRecord,
// HIT_SIZE, load_record / store_record / load_t for AoS and SoA.
#include "record.glsl"

Hit load_hit(uint64_t s) {
    HitRecord r = load_record(s);
    Hit h;
    h.t = r.t;
    h.key = r.key;
    h.prim = 0xffffffffu;
    h.geom = 0xffffffffu;
    h.inst = 0xffffffffu;
#ifdef BARY_ON
    h.bary = r.bary;
#endif
    return h;
}
// The stored record of a hit: what the slots and the spill pool keep.
HitRecord record_of(Hit h) {
    HitRecord r;
    r.t = h.t;
    r.key = h.key;
#ifdef BARY_ON
    r.bary = h.bary;
#endif
    return r;
}
void store_hit(uint64_t s, Hit h) { store_record(s, record_of(h)); }

// The tracer builds its BVHs from triangles, geometries and instances in a
// spatial order (src/scene/order.rs), and may merge single-use meshes into
// one BLAS; the driver then reports its own indices. The id table maps them
// back, as 32-bit words at pc.ids (src/scene/plan.rs builds it):
//   [0] = S (first word of the sources), [1] = M (of the maps),
//   [2] = K (of the instances' first keys), [3] = G (of the geometries'
//   first triangles within their mesh and triangle counts);
//   [4 + 2c], [5 + 2c] = instance base, first source of TLAS entry c
//                        (c = gl_InstanceCustomIndexEXT);
//   [S + 4s .. S + 4s + 2] = instance offset, caller's geometry, map of
//                        source s (= first source + gl_GeometryIndexEXT);
//   [M + map + p]      = the caller's primitive at build position p
//                        (map = 0xffffffff: the caller's order);
//   [K + i]            = first key of scene instance i;
//   [G + 2e], [G + 2e + 1] = first triangle and triangle count of geometry-
//                        table entry e (instance i's first_geometry + geometry).
// Every stage maps a candidate before anything compares or stores it, so
// ids, keys, ties and merging all follow the caller's numbering.
uint id_word(uint64_t w) { return UintRef(pc.ids + 4ul * w).v; }
uint64_t geometry_entry(uint inst, uint geom) {
    uint first = InstanceEntryRef(pc.instances + INSTANCE_ENTRY_SIZE * uint64_t(inst)).v.first_geometry;
    return uint64_t(first) + uint64_t(geom);
}
// Triangles in geometry `geom` of instance `inst`.
uint geometry_triangles(uint inst, uint geom) {
    return id_word(uint64_t(id_word(3ul)) + 2ul * geometry_entry(inst, geom) + 1ul);
}
// The record key of the caller's (inst, geom, prim): src/layout/record.rs.
uint key_of(uint inst, uint geom, uint prim) {
    return id_word(uint64_t(id_word(2ul)) + uint64_t(inst))
        + id_word(uint64_t(id_word(3ul)) + 2ul * geometry_entry(inst, geom)) + prim;
}
Hit caller_ids(Hit h) {
    uint e_inst = id_word(4ul + 2ul * uint64_t(h.inst));
    uint e_src = id_word(5ul + 2ul * uint64_t(h.inst));
    uint64_t s = uint64_t(id_word(0ul)) + 4ul * uint64_t(e_src + h.geom);
    h.inst = e_inst + id_word(s);
    h.geom = id_word(s + 1ul);
    uint map = id_word(s + 2ul);
    if (map != 0xffffffffu) h.prim = id_word(uint64_t(id_word(1ul)) + uint64_t(map) + uint64_t(h.prim));
    h.key = key_of(h.inst, h.geom, h.prim);
    return h;
}

// The library's order: t, then instance, geometry, primitive. Total and
// deterministic, so equal-t hits come out the same way in every mode.
bool hit_less(Hit a, Hit b) {
    if (a.t != b.t) return a.t < b.t;
    return a.key < b.key;
}
