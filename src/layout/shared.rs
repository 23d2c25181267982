//! Every struct and constant the host and the shaders share (except the
//! hit record, `record.rs`, whose fields depend on the query), described
//! once. `build.rs` turns the description into the GLSL declarations
//! (`layout.glsl`, included by shaders/include/multihit.glsl), the WGSL
//! kernel's (prepended to shaders/wgsl/gather.wgsl) and the Rust
//! `#[repr(C)]` mirrors (`layout.rs`, included by `crate::layout`), with
//! every field's offset asserted on both sides: `assert!(offset_of!(..))`
//! in Rust, and for WGSL the build fails where WGSL's alignment rules would
//! put a field elsewhere than the GLSL scalar layout does.
//!
//! Compiled by `build.rs` through `#[path]` (with `generate.rs`, which
//! writes the declarations), so it must only use `std`.

/// A field's type.
#[derive(Clone, Copy)]
pub enum Ty {
    U32,
    F32,
    U64,
    Vec2,
    Vec3,
    Vec4,
    UVec3,
    /// Another struct of this description.
    Struct(&'static str),
    /// `n` of a type.
    Array(&'static Ty, u32),
}

/// One field.
pub struct Field {
    pub name: &'static str,
    pub ty: Ty,
    pub doc: &'static str,
}

/// Where a struct is declared.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Use {
    /// GLSL and Rust.
    Glsl,
    /// GLSL, WGSL and Rust.
    GlslWgsl,
    /// WGSL and Rust (the WGSL kernel's own parameters).
    Wgsl,
}

/// One struct.
pub struct Struct {
    pub name: &'static str,
    pub doc: &'static str,
    /// Rust derives beyond `Debug, Clone, Copy, Default, Pod, Zeroable`.
    pub derives: &'static str,
    pub used: Use,
    pub fields: &'static [Field],
}

const fn f(name: &'static str, ty: Ty, doc: &'static str) -> Field {
    Field { name, ty, doc }
}

use Ty::*;

/// The structs, each after the ones it holds.
pub const STRUCTS: &[Struct] = &[
    Struct {
        name: "Ray",
        doc: "One ray as the shaders read it: 32 bytes.",
        derives: "PartialEq, serde::Serialize",
        used: Use::GlslWgsl,
        fields: &[
            f("origin", Vec3, ""),
            f("tmin", F32, "hits need t >= tmin"),
            f("dir", Vec3, "need not be unit length: t is in units of |dir|"),
            f("tmax", F32, "and t <= tmax"),
        ],
    },
    Struct {
        name: "SortSimd",
        doc: "The sort's SIMD utilisation counters of one ray (SORT_STEP in \
              multihit.glsl): utilisation over any set of rays is sum(full) / sum(groups).",
        derives: "PartialEq, serde::Serialize",
        used: Use::GlslWgsl,
        fields: &[
            f("steps", U32, "iterations of the sort's loops this ray ran"),
            f("groups", F32, "sum over those steps of 1 / (active lanes of the subgroup)"),
            f("full", F32, "sum over those steps of 1 / (subgroup size)"),
        ],
    },
    Struct {
        name: "RayStats",
        doc: "Per-ray counters the shaders write once per ray: 40 bytes.",
        derives: "PartialEq, serde::Serialize",
        used: Use::GlslWgsl,
        fields: &[
            f("count", U32, "hits stored (and returned) for this ray"),
            f(
                "found",
                U32,
                "distinct crossings seen, stored or not (after merging); past a full \
                 buffer nothing is left to merge with, so a crossing met twice there counts \
                 twice: overflow is still detected exactly",
            ),
            f("swaps", U32, "record moves made by the sort"),
            f("candidates", U32, "candidates offered (any-hit invocations), before merging"),
            f("flags", U32, "RAY_TIED, RAY_OVERFLOWED"),
            f("passes", U32, "traversals this ray took (2 for probed rays)"),
            f(
                "committed",
                F32,
                "culling: the final committed t; otherwise +inf (first-hit: the hit's t)",
            ),
            f("simd", Struct("SortSimd"), "the sort's SIMD utilisation counters"),
        ],
    },
    Struct {
        name: "PushConstants",
        doc: "Push constants of every pass: 128 bytes, the least \
              maxPushConstantsSize a device may have. In GLSL the push-constant block `pc`.",
        derives: "",
        used: Use::Glsl,
        fields: &[
            f("rays", U64, "Ray[ray_count]"),
            f(
                "hits",
                U64,
                "hit slots: ray_count x capacity records (AoS) or field arrays (SoA)",
            ),
            f("stats", U64, "RayStats[ray_count]"),
            f("geoms", U64, "GeometryEntry per geometry of each mesh"),
            f("instances", U64, "InstanceEntry per scene instance"),
            f("slots", U64, "ray_count x capacity, the SoA field array length"),
            f("ray_count", U32, ""),
            f("launch_width", U32, "rays launch as a 2D grid: ray = y * launch_width + x"),
            f("capacity", U32, "hit slots per ray: N, or the all-hit capacity"),
            f(
                "merge_eps",
                F32,
                "|dt| within which adjacent reports of one surface may be one crossing",
            ),
            f("flags", U32, "FLAG_*"),
            f("retrace_eps", F32, "epsilon re-trace: the step past each hit, in t units"),
            f(
                "offsets",
                U64,
                "FLAG_CSR: uint offsets[ray_count + 1], ray r's slots are offsets[r] .. offsets[r + 1]",
            ),
            f("ids", U64, "the id table: driver indices -> the caller's (caller_ids)"),
            f("bvh_nodes", U64, "compute backend: its own BVH's nodes (src/bvh), else 0"),
            f("bvh_tris", U64, "and triangles"),
            f("bvh_instances", U64, "two levels: BvhInstance per scene instance, else 0"),
            f(
                "tiles",
                U64,
                "compute kernels on a CPU device: the tile counter (tiles.glsl), else 0",
            ),
            f("bvh_status", U64, "compute backend: its traversal guard (BvhStatus), else 0"),
        ],
    },
    Struct {
        name: "GeometryEntry",
        doc: "One entry of the geometry table (pc.geoms), per mesh geometry: the device \
              addresses of its triangles' vertex indices (the caller's order) and of its \
              vertices (mesh space).",
        derives: "",
        used: Use::Glsl,
        fields: &[f("indices", U64, ""), f("vertices", U64, "")],
    },
    Struct {
        name: "InstanceEntry",
        doc: "One entry of the instance table (pc.instances), per scene instance: the rows \
              of its object-to-world transform, which the merge rule needs to place a \
              stored hit's triangle, and its mesh's first geometry-table entry.",
        derives: "",
        used: Use::GlslWgsl,
        fields: &[
            f("rows", Array(&Vec4, 3), "object to world, rows of a 3x4 affine"),
            f("first_geometry", U32, ""),
            f("pad", Array(&U32, 3), ""),
        ],
    },
    Struct {
        name: "BvhNode",
        doc: "One node of the own BVH, 32 bytes: inner nodes have count 0 and children \
              first, first + 1; leaves hold triangles first .. first + count (a top-level \
              leaf of two levels: count BVH_INSTANCE_LEAF, first its BvhInstance).",
        derives: "",
        used: Use::Glsl,
        fields: &[
            f("lo", Vec3, ""),
            f("first", U32, ""),
            f("hi", Vec3, ""),
            f("count", U32, ""),
        ],
    },
    Struct {
        name: "BvhTri",
        doc: "One triangle of the own BVH with the caller's ids and its record key, 64 \
              bytes (inst: BVH_CURRENT_INSTANCE in a two-level BVH's mesh trees).",
        derives: "",
        used: Use::Glsl,
        fields: &[
            f("v0", Vec3, ""),
            f("inst", U32, ""),
            f("v1", Vec3, ""),
            f("geom", U32, ""),
            f("v2", Vec3, ""),
            f("prim", U32, ""),
            f(
                "key",
                U32,
                "the hit record's key (src/layout/record.rs); in a mesh tree the rank \
                 within the mesh, the instance's first key added by the kernel",
            ),
            f("pad", Array(&U32, 3), "a record per 64-byte cache line"),
        ],
    },
    Struct {
        name: "BvhInstance",
        doc: "One instance of a two-level BVH, 64 bytes: world to object space and the \
              root node of its mesh's BVH.",
        derives: "",
        used: Use::Glsl,
        fields: &[
            f("to_object", Array(&Vec4, 3), "rows of a 3x4 affine"),
            f("root", U32, ""),
            f("inst", U32, "the scene instance"),
            f("pad", Array(&U32, 2), ""),
        ],
    },
    Struct {
        name: "BvhStatus",
        doc: "The compute backend's words of one launch (pc.bvh_status): its traversal \
              guard (a traversal past max_steps steps ends and counts itself in aborted, \
              which the host turns into an error) and the spill pool of a host-sorted \
              all-hit launch (candidates past their ray's slots, insert.glsl).",
        derives: "",
        used: Use::Glsl,
        fields: &[
            f(
                "aborted",
                U32,
                "traversals that took more than max_steps steps (next-hit and epsilon \
                 re-trace trace a ray several times)",
            ),
            f(
                "spilled",
                U32,
                "spill entries claimed (past spill_entries: those candidates were lost and \
                 their rays flagged RAY_OVERFLOWED)",
            ),
            f("max_steps", U32, "steps (nodes visited) a traversal may take: Bvh::max_visits"),
            f("spill_entries", U32, "entries the spill pool holds (0: no pool)"),
            f(
                "spill",
                U64,
                "the spill pool: spill_entries entries of SPILL_HEADER_SIZE bytes (the ray, \
                 then 0) and an AoS hit record",
            ),
        ],
    },
    Struct {
        name: "WgslParams",
        doc: "The WGSL kernel's parameters (binding 1; `Params` in gather.wgsl).",
        derives: "",
        used: Use::Wgsl,
        fields: &[
            f("ray_count", U32, ""),
            f("launch_width", U32, ""),
            f("capacity", U32, "hit slots per ray (N, or the all-hit capacity)"),
            f("merge_eps", F32, ""),
            f("flags", U32, "FLAG_MERGE, FLAG_SPREAD"),
            f("slots", U32, "ray_count x capacity (SoA array length)"),
            f("pad", Array(&U32, 2), ""),
        ],
    },
];

/// Sizes the code relies on beyond the structs' own (push constants must
/// fit the least maxPushConstantsSize).
pub const SIZES: &[(&str, u32)] = &[
    ("Ray", 32),
    ("RayStats", 40),
    ("PushConstants", 128),
    ("GeometryEntry", 16),
    ("InstanceEntry", 64),
    ("BvhNode", 32),
    ("BvhTri", 64),
    ("BvhInstance", 64),
    ("BvhStatus", 24),
    ("WgslParams", 32),
];

/// One shared constant.
pub struct Const {
    pub name: &'static str,
    pub value: u32,
    pub doc: &'static str,
    /// Declared in WGSL too.
    pub wgsl: bool,
}

const fn c(name: &'static str, value: u32, wgsl: bool, doc: &'static str) -> Const {
    Const {
        name,
        value,
        doc,
        wgsl,
    }
}

/// `PushConstants::flags` bits, `RayStats::flags` bits, and the own BVH's
/// markers.
pub const CONSTS: &[Const] = &[
    c(
        "FLAG_MERGE",
        1,
        true,
        "merge reports of one crossing (same_crossing)",
    ),
    c(
        "FLAG_ALL_HITS",
        2,
        false,
        "max hits = all: detect overflow past capacity",
    ),
    c(
        "FLAG_CSR",
        4,
        false,
        "exact-size output: per-ray slots from a prefix sum of counts",
    ),
    c(
        "FLAG_SPREAD",
        8,
        true,
        "CPU device: rows of work in spread order (spread_row)",
    ),
    c(
        "FLAG_REPEATS",
        16,
        false,
        "own BVH with spatial splits: a triangle may be met twice",
    ),
    c(
        "FLAG_COUNTS_ONLY",
        32,
        false,
        "statistics of count, found and flags only: RayStats' other words are not written \
         (Query::full_stats false)",
    ),
    c(
        "FLAG_LIVE_TILES",
        64,
        false,
        "shared tiles: only those listed after the two tile counters (their count, then their \
         indices); the host writes the statistics of the others' rays",
    ),
    c(
        "RAY_TIED",
        1,
        true,
        "culling ended with the N-th hit within the tie slack of the committed t: the tie \
         probe traces the ray again",
    ),
    c(
        "RAY_OVERFLOWED",
        2,
        false,
        "the ray had more crossings than its slots (all-hit)",
    ),
    c(
        "BVH_INSTANCE_LEAF",
        0x8000_0000,
        false,
        "a top-level leaf's count: one instance, first its BvhInstance",
    ),
    c(
        "BVH_WIDE_EMPTY",
        0xffff_fffe,
        false,
        "a wide BVH group's unused child slot (its count; src/bvh/wide.rs)",
    ),
    c(
        "BVH_CURRENT_INSTANCE",
        0xffff_ffff,
        false,
        "BvhTri::inst of a two-level BVH: the instance being traversed",
    ),
    c(
        "SPILL_HEADER_SIZE",
        8,
        false,
        "bytes before a spill entry's hit record: the ray (launch index), then 0",
    ),
];
