//! What a tracer's build cost: the driver's acceleration structures, the
//! scene's tables on the device, and the compute backend's own BVH.

use crate::vk::AccelStats;

/// What uploading a scene and building its acceleration structures cost
/// (`multihit info --scene`).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BuildStats {
    /// The driver's builds: BLAS and TLAS bytes, scratch, host ms.
    #[serde(flatten)]
    pub accel: AccelStats,
    /// Scene vertex and index buffers on the device (each mesh once,
    /// however many instances use it).
    pub vertex_bytes: u64,
    pub index_bytes: u64,
    /// Triangles in build order, kept for rebuilding merged BLASes (0 when
    /// freed after the build).
    pub build_index_bytes: u64,
    /// The table mapping the driver's ids to the caller's.
    pub id_table_bytes: u64,
    /// The triangle/geometry/instance order handed to the builder
    /// (`BuildOrder`), and host ms spent computing it.
    pub order: String,
    pub order_ms: f64,
    /// `BlasMode` used and why, BLAS and TLAS instance counts.
    pub blas_mode: String,
    pub blas_reason: String,
    pub blas_count: usize,
    pub tlas_instance_count: usize,
    /// The compute backend's own BVH: host build ms and device bytes (0
    /// when not built).
    pub own_bvh_ms: f64,
    /// It came from the BVH cache (`BuildOptions::bvh_cache`): `own_bvh_ms`
    /// is the load and check.
    pub own_bvh_cached: bool,
    pub own_bvh_bytes: u64,
    /// 1: instances flattened, 2: a BVH per mesh under one of instances.
    pub own_bvh_levels: u32,
    /// Distinct triangles in it, and its triangle references (more where
    /// spatial splits put a triangle in several leaves).
    pub own_bvh_triangles: u64,
    pub own_bvh_references: u64,
    /// How it split its nodes.
    pub own_bvh_splits: crate::bvh::Splits,
    /// Triangles per leaf at most.
    pub own_bvh_leaf: usize,
}
