//! Rust mirrors of the structs in `shaders/include/multihit.glsl`. The
//! assertions fail the build if the two drift apart.

pub use crate::hits::RayStats;
pub use crate::rays::Ray;

/// Push constants shared by every pass.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PushConstants {
    pub rays: u64,
    pub hits: u64,
    pub stats: u64,
    pub geoms: u64,
    pub instances: u64,
    pub slots: u64,
    pub ray_count: u32,
    pub launch_width: u32,
    pub capacity: u32,
    pub merge_eps: f32,
    pub flags: u32,
    /// Epsilon re-trace: the step past each hit, in t units.
    pub retrace_eps: f32,
    /// `FLAG_CSR`: u32 offsets[ray_count + 1] of each ray's slots.
    pub offsets: u64,
    /// The id table (`caller_ids` in multihit.glsl).
    pub ids: u64,
    /// The compute backend's BVH nodes and triangles (src/bvh.rs), else 0.
    pub bvh_nodes: u64,
    pub bvh_tris: u64,
    /// Two levels: the instances, else 0.
    pub bvh_instances: u64,
    /// Compute kernels on a CPU device: the counter their workgroups take
    /// tiles from (shaders/include/tiles.glsl), else 0.
    pub tiles: u64,
    /// The compute backend: its traversal guard (`BvhStatus` in bvh.glsl,
    /// [`BvhStatus`] here), else 0.
    pub bvh_status: u64,
}
/// Bytes of [`PushConstants`].
pub const PUSH_CONSTANT_SIZE: usize = 128;
const _: () = assert!(std::mem::size_of::<PushConstants>() == PUSH_CONSTANT_SIZE);
const _: () = assert!(std::mem::offset_of!(PushConstants, ray_count) == 48);

/// One entry of the geometry table (`GeometryEntry` in multihit.glsl), per
/// mesh geometry: the device addresses of its triangles' vertex indices
/// (the caller's order) and of its vertices (mesh space).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GeometryEntry {
    pub indices: u64,
    pub vertices: u64,
}
const _: () = assert!(std::mem::size_of::<GeometryEntry>() == 16);
const _: () = assert!(std::mem::offset_of!(GeometryEntry, vertices) == 8);

/// One entry of the instance table (`InstanceEntry` in multihit.glsl and
/// gather.wgsl), per scene instance: the rows of its object-to-world
/// transform, which the merge rule needs to place a stored hit's triangle,
/// and its mesh's first geometry-table entry.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct InstanceEntry {
    pub rows: [[f32; 4]; 3],
    pub first_geometry: u32,
    pub pad: [u32; 3],
}
const _: () = assert!(std::mem::size_of::<InstanceEntry>() == 64);
const _: () = assert!(std::mem::offset_of!(InstanceEntry, first_geometry) == 48);

impl InstanceEntry {
    pub fn new(transform: &glam::DAffine3, first_geometry: u32) -> Self {
        let m = transform.matrix3;
        let c = [m.x_axis, m.y_axis, m.z_axis];
        let mut rows = [[0f32; 4]; 3];
        for (r, row) in rows.iter_mut().enumerate() {
            for k in 0..3 {
                row[k] = c[k][r] as f32;
            }
            row[3] = transform.translation[r] as f32;
        }
        Self {
            rows,
            first_geometry,
            pad: [0; 3],
        }
    }
}

/// The compute backend's traversal guard (`BvhStatusRef` in bvh.glsl).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BvhStatus {
    /// Traversals that took more than `max_steps` steps (next-hit and
    /// epsilon re-trace trace a ray several times).
    pub aborted: u32,
    /// Steps (nodes visited) a traversal may take: `Bvh::max_visits`.
    pub max_steps: u32,
}
const _: () = assert!(std::mem::size_of::<BvhStatus>() == 8);

pub const FLAG_MERGE: u32 = 1;
pub const FLAG_ALL_HITS: u32 = 2;
pub const FLAG_CSR: u32 = 4;
/// Rows of work in `spread_row` order (multihit.glsl): set on CPU devices.
pub const FLAG_SPREAD: u32 = 8;
/// The compute backend's BVH may report a triangle twice (spatial splits):
/// the gather drops exact repeats.
pub const FLAG_REPEATS: u32 = 16;

// The stored hit records, generated from src/layout/record.rs.
include!(concat!(env!("OUT_DIR"), "/record.rs"));
