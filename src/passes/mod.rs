//! One module per GPU pass: each owns its pipeline and records itself.
//! Shaders come from the table in `variants.rs`, compiled by `build.rs`.

mod first_hit;
mod gather;
pub mod layout;
mod next_hit;

mod scan;
mod sort;
pub mod variants;

pub use first_hit::FirstHitPass;
pub use gather::GatherPass;
pub use next_hit::{EpsRetracePass, NextHitPass};
pub use scan::{ScanBuffers, ScanPass};
pub use sort::SortPass;

use crate::error::{Error, Result};
use crate::query::{HitLayout, SortMode};
use crate::vk::{
    AccelStruct, ComputePipeline, Context, DescriptorSet, RayTracingPipeline, RtShaders,
};
use ash::vk;
use layout::PushConstants;
use std::sync::Arc;

static SHADERS: &[(&str, &[u8])] = include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// The SPIR-V of one variant.
pub(crate) fn spirv(file: &str, defines: &[&str]) -> Result<&'static [u8]> {
    let name = variants::variant_name(file, defines);
    SHADERS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| Error::Query(format!("no compiled shader variant {name}")))
}

/// The define of the compute backend's resolved traversal (`Auto` is
/// resolved by the tracer before a kernel is chosen).
pub(crate) fn bvh_define(walk: crate::query::Traversal) -> &'static str {
    match walk {
        crate::query::Traversal::Packet => variants::BVH_DEFINES[1],
        _ => variants::BVH_DEFINES[0],
    }
}

pub(crate) fn layout_define(l: HitLayout) -> &'static str {
    match l {
        HitLayout::Aos => variants::LAYOUT_DEFINES[0],
        HitLayout::Soa => variants::LAYOUT_DEFINES[1],
    }
}

pub(crate) fn bary_define(on: bool) -> &'static str {
    variants::BARY_DEFINES[on as usize]
}

pub(crate) fn simd_define(ballot: bool) -> &'static str {
    variants::SIMD_DEFINES[ballot as usize]
}

/// What a gather pass does with candidates (`MODE_*` in multihit.glsl).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GatherMode {
    Keep = 0,
    Cull = 1,
    Probe = 2,
}

/// Defines of the shared gather body (`insert.glsl`), in `variants.rs` order.
pub(crate) fn gather_defines(
    l: HitLayout,
    s: SortMode,
    bary: bool,
    mode: GatherMode,
) -> [&'static str; 4] {
    let sort = match s {
        SortMode::Progressive => variants::SORT_DEFINES[0],
        SortMode::PostPass | SortMode::None => variants::SORT_DEFINES[1],
    };
    [
        layout_define(l),
        sort,
        bary_define(bary),
        variants::MODE_DEFINES[mode as usize],
    ]
}

/// Storage buffers of the WGSL kernel after the TLAS (bindings 1..=9 in
/// shaders/wgsl/gather.wgsl): params, rays, hits, stats, indices, geometry
/// first words, the instance table, the id table, vertices.
pub const WGSL_BUFFERS: u32 = 9;

/// The WGSL kernel's `Params` (binding 1).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct WgslParams {
    pub ray_count: u32,
    pub launch_width: u32,
    pub capacity: u32,
    pub merge_eps: f32,
    pub flags: u32,
    pub slots: u32,
    pub pad: [u32; 2],
}
const _: () = assert!(std::mem::size_of::<WgslParams>() == 32);

/// Ray-query workgroups are 8x8 tiles of the launch grid
/// (`local_size_x/y` in shaders/query/*.comp).
const TILE: u32 = 8;

/// Workgroups dispatched where they share out the tiles from a counter
/// (`PushConstants::tiles`): at least the CPU driver's threads (lavapipe
/// runs at most 32); the ones past the threads find no tile left.
const SHARING_WORKGROUPS: u32 = 64;

/// One traversal pass in either form: a ray tracing pipeline launch or a
/// ray-query compute dispatch over the same 2D ray grid.
pub enum Launch {
    Pipeline(Box<RayTracingPipeline>),
    RayQuery(ComputePipeline),
    /// WGSL: buffers bound per trace through a descriptor set.
    Wgsl(ComputePipeline),
    /// The compute backend: push constants only.
    Compute(ComputePipeline),
}

impl Launch {
    pub(crate) fn pipeline(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        shaders: &RtShaders<'_>,
    ) -> Result<Self> {
        let size = std::mem::size_of::<PushConstants>() as u32;
        Ok(Self::Pipeline(Box::new(RayTracingPipeline::new(
            ctx, shaders, size, tlas,
        )?)))
    }

    pub(crate) fn ray_query(ctx: &Arc<Context>, tlas: &AccelStruct, code: &[u8]) -> Result<Self> {
        let size = std::mem::size_of::<PushConstants>() as u32;
        Ok(Self::RayQuery(ComputePipeline::new(
            ctx,
            code,
            size,
            Some(tlas),
        )?))
    }

    pub(crate) fn compute(ctx: &Arc<Context>, code: &[u8]) -> Result<Self> {
        let size = std::mem::size_of::<PushConstants>() as u32;
        Ok(Self::Compute(ComputePipeline::new(ctx, code, size, None)?))
    }

    pub(crate) fn wgsl(ctx: &Arc<Context>, code: &[u8]) -> Result<Self> {
        Ok(Self::Wgsl(ComputePipeline::with_bindings(
            ctx,
            code,
            WGSL_BUFFERS,
        )?))
    }

    /// Records the traversal of a `width` x `height` ray grid; `set` holds
    /// the WGSL kernel's buffers (see [`WGSL_BUFFERS`]).
    pub fn record(
        &self,
        cmd: vk::CommandBuffer,
        push: &PushConstants,
        set: Option<&DescriptorSet>,
        width: u32,
        height: u32,
    ) {
        let bytes = bytemuck::bytes_of(push);
        match self {
            Self::Wgsl(p) => {
                let set = set.expect("the WGSL kernel needs its descriptor set");
                p.record_bound(cmd, set, width.div_ceil(TILE), height.div_ceil(TILE))
            }
            Self::Pipeline(p) => p.record(cmd, bytes, width, height),
            Self::RayQuery(p) | Self::Compute(p) => {
                let (x, y) = (width.div_ceil(TILE), height.div_ceil(TILE));
                if push.tiles != 0 {
                    p.record_2d(cmd, bytes, x.saturating_mul(y).min(SHARING_WORKGROUPS), 1)
                } else {
                    p.record_2d(cmd, bytes, x, y)
                }
            }
        }
    }
}
