//! How the tracer builds a scene's acceleration structures: the options
//! of `Tracer::with_options`. Hits are the same whatever is chosen.

use super::order::BuildOrder;
use super::Scene;

/// One BLAS per mesh, or the meshes used by a single instance merged into
/// BLASes with one geometry per part (the part's transform applied by the
/// builder), so the TLAS holds few, non-overlapping entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BlasMode {
    PerMesh,
    Merged,
    /// [`crate::scene::BuildPlan::AUTO_RULE`].
    #[default]
    Auto,
}

impl BlasMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::PerMesh => "per-mesh",
            Self::Merged => "merged",
            Self::Auto => "auto",
        }
    }
}

/// What the tracer does with the scene's order and parts before the driver
/// builds its BVHs. Hits are the same whatever is chosen (ids are always the
/// caller's); only build and trace times differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct BuildOptions {
    pub order: BuildOrder,
    pub blas: BlasMode,
    /// Also build the library's own BVH for the compute backend (host time
    /// and 64 bytes or so per triangle on the device).
    pub own_bvh: bool,
    /// How that BVH handles instances.
    pub instancing: Instancing,
    /// How that BVH splits its nodes.
    pub splits: Splits,
    /// Build the own BVH only (implies `own_bvh`): no build order, no
    /// driver BLAS or TLAS, so only the compute backend traces (the
    /// others are refused). A call that only traces with it saves the
    /// driver's build: 40 ms of m35's on lavapipe, and its device memory.
    pub compute_only: bool,
    /// How many triangles its leaves hold at most.
    pub leaves: Leaves,
    /// Keep the own BVH on disk and load it when the same scene is built
    /// with the same options again, instead of building it (m35: a 9 MB
    /// file loaded and checked in a few ms instead of an 88-140 ms
    /// build). Off by default: it writes under the user's cache folder
    /// ([`crate::bvh::cache`]); `MULTIHIT_NO_CACHE=1` turns it off.
    pub bvh_cache: bool,
}

/// The own BVH's leaf size: nodes of at most this many triangles are not
/// split. Packets (8 rays test every triangle of a leaf together) want
/// fewer, larger leaves than single-ray lanes do: on lavapipe leaves of 8
/// made packets 1-10 % faster on camera rays (shells, soup, m35 at
/// 512x512, every method) and lanes up to 9 % slower.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub enum Leaves {
    /// Eight on CPU devices (packets for camera rays, the wide kernel for
    /// others, which was as fast either way), four on GPUs (lanes).
    #[default]
    Auto,
    Four,
    Eight,
}

impl Leaves {
    /// Triangles per leaf at most, on a CPU device or not.
    pub fn triangles(self, cpu_device: bool) -> usize {
        match self {
            Leaves::Four => 4,
            Leaves::Eight => 8,
            Leaves::Auto if cpu_device => 8,
            Leaves::Auto => 4,
        }
    }
}

/// How the own BVH handles instances.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub enum Instancing {
    /// Two levels where flattening would more than double the triangles
    /// (a mesh used several times), else flattened: one level traces faster
    /// (no ray transforms, no overlapping instance boxes), two levels keep
    /// memory to the scene's unique triangles.
    #[default]
    Auto,
    /// Every instance's triangles in world space, one level.
    Flatten,
    /// A BVH per mesh under a BVH of the instances.
    TwoLevel,
}

impl Instancing {
    /// Whether `scene` gets two levels.
    pub fn two_level(self, scene: &Scene) -> bool {
        match self {
            Instancing::Flatten => false,
            Instancing::TwoLevel => true,
            Instancing::Auto => scene.instance_triangle_count() > 2 * scene.unique_triangle_count(),
        }
    }
}

/// How the builder splits a node's triangles.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub enum Splits {
    /// Object splits, and spatial splits (Stich, Friedrich, Dietrich 2009)
    /// where the two sides' boxes overlap: a triangle may then sit in
    /// several leaves, clipped to each one's box. Long thin triangles (CAD
    /// slivers) then stop widening every box above them: m35 and havoc
    /// take 30-40% fewer traversal steps, for up to 50% more triangle
    /// references. A ray may meet such a triangle twice, with the same t
    /// and ids: the gather drops the repeat (FLAG_REPEATS).
    #[default]
    Spatial,
    /// Object splits only (binned SAH): each triangle in one leaf.
    Object,
}
