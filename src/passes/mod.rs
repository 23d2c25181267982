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
use crate::query::{Backend, HitLayout, Method, Query, SortMode, Traversal};
use crate::vk::{
    AccelStruct, ComputePipeline, Context, DescriptorSet, DeviceInfo, RayTracingPipeline, RtShaders,
};
use ash::vk;
use layout::PushConstants;
use std::sync::Arc;
use variants::{Layout, Order, Source, Variant, Walk};

static SHADERS: &[(&str, &[u8])] = include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// What a gather pass does with candidates (`MODE_*` in multihit.glsl).
pub use variants::Mode as GatherMode;

/// The SPIR-V of one variant. Every variant a valid query needs is
/// compiled (`tests::every_valid_query_has_its_shaders`): a miss is a bug.
pub(crate) fn spirv(v: &Variant) -> Result<&'static [u8]> {
    let name = v.name();
    SHADERS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| Error::Internal(format!("no compiled shader variant {name}")))
}

impl From<HitLayout> for Layout {
    fn from(l: HitLayout) -> Self {
        match l {
            HitLayout::Aos => Layout::Aos,
            HitLayout::Soa => Layout::Soa,
        }
    }
}

impl From<SortMode> for Order {
    fn from(s: SortMode) -> Self {
        match s {
            SortMode::Progressive => Order::Progressive,
            SortMode::PostPass | SortMode::None => Order::Unsorted,
            SortMode::Host => Order::Host,
        }
    }
}

/// The own BVH's kernel for a resolved traversal (`Auto` is resolved by the
/// tracer before a kernel is chosen).
pub(crate) fn walk_of(t: Traversal) -> Walk {
    match t {
        Traversal::Packet => Walk::Packet,
        Traversal::Wide => Walk::Wide,
        _ => Walk::Lane,
    }
}

/// Where the device has subgroup ballots: they pick a stage's variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Ballots {
    pub any_hit: bool,
    pub compute: bool,
}

impl Ballots {
    pub fn of(info: &DeviceInfo) -> Self {
        Self {
            any_hit: info.ballot_any_hit,
            compute: info.ballot_compute,
        }
    }
}

/// The shaders of one traversal pass: a ray tracing pipeline's stages
/// (its miss shader is always `gather.rmiss`), or one compute kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stages {
    Pipeline {
        raygen: Variant,
        any_hit: Option<Variant>,
        closest_hit: Option<Variant>,
    },
    /// A ray-query, own-BVH or WGSL kernel (told apart by the variant).
    Kernel(Variant),
}

impl Stages {
    /// Every shader of the pass (what `Launch::build` compiles).
    #[cfg(test)]
    pub fn variants(&self) -> Vec<Variant> {
        match *self {
            Self::Pipeline {
                raygen,
                any_hit,
                closest_hit,
            } => [
                Some(raygen),
                Some(Variant::of(Source::GatherMiss)),
                any_hit,
                closest_hit,
            ]
            .into_iter()
            .flatten()
            .collect(),
            Self::Kernel(v) => vec![v],
        }
    }
}

/// The traversal pass `q`'s method runs in `mode`, with `walk` the compute
/// backend's resolved traversal.
pub(crate) fn traversal_stages(
    q: &Query,
    mode: GatherMode,
    walk: Traversal,
    ballots: Ballots,
) -> Result<Stages> {
    Ok(match q.method {
        Method::FirstHit if q.backend == Backend::Pipeline => {
            FirstHitPass::stages(q.layout, q.barycentrics)
        }
        // One closest-hit traversal: the re-trace kernel's first pass
        // (N = 1 ends it there).
        Method::FirstHit | Method::EpsRetrace => EpsRetracePass::stages(q, walk, ballots)?,
        Method::Gather | Method::Cull => GatherPass::stages(q, mode, walk, ballots),
        Method::NextHit => NextHitPass::stages(q, walk, ballots)?,
    })
}

/// Storage buffers of the WGSL kernel after the TLAS (bindings 1..=9 in
/// shaders/wgsl/gather.wgsl): params, rays, hits, stats, indices, geometry
/// first words, the instance table, the id table, vertices.
pub const WGSL_BUFFERS: u32 = 9;

/// The WGSL kernel's `Params` (binding 1), generated from src/layout/shared.rs.
pub use crate::layout::WgslParams;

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
    /// The pipeline of `stages`: a ray tracing pipeline, or the kernel's
    /// compute pipeline as its variant needs (the TLAS bound for ray
    /// queries, a descriptor set for WGSL, neither for the own BVH).
    /// `tlas` is None for a tracer built `compute_only`, which
    /// `GpuHits::allocate` lets run the compute kernels only.
    pub(crate) fn build(
        ctx: &Arc<Context>,
        tlas: Option<&AccelStruct>,
        stages: &Stages,
    ) -> Result<Self> {
        let tlas = || tlas.ok_or_else(|| Error::Internal("a driver pass without a TLAS".into()));
        match *stages {
            Stages::Pipeline {
                raygen,
                any_hit,
                closest_hit,
            } => Self::pipeline(
                ctx,
                tlas()?,
                &RtShaders {
                    raygen: spirv(&raygen)?,
                    miss: spirv(&Variant::of(Source::GatherMiss))?,
                    any_hit: any_hit.as_ref().map(spirv).transpose()?,
                    closest_hit: closest_hit.as_ref().map(spirv).transpose()?,
                },
            ),
            Stages::Kernel(v) if v.source == Source::GatherWgsl => Self::wgsl(ctx, spirv(&v)?),
            Stages::Kernel(v) if v.own_bvh.is_some() => Self::compute(ctx, spirv(&v)?),
            Stages::Kernel(v) => Self::ray_query(ctx, tlas()?, spirv(&v)?),
        }
    }

    fn pipeline(ctx: &Arc<Context>, tlas: &AccelStruct, shaders: &RtShaders<'_>) -> Result<Self> {
        let size = std::mem::size_of::<PushConstants>() as u32;
        Ok(Self::Pipeline(Box::new(RayTracingPipeline::new(
            ctx, shaders, size, tlas,
        )?)))
    }

    fn ray_query(ctx: &Arc<Context>, tlas: &AccelStruct, code: &[u8]) -> Result<Self> {
        let size = std::mem::size_of::<PushConstants>() as u32;
        Ok(Self::RayQuery(ComputePipeline::new(
            ctx,
            code,
            size,
            Some(tlas),
        )?))
    }

    fn compute(ctx: &Arc<Context>, code: &[u8]) -> Result<Self> {
        let size = std::mem::size_of::<PushConstants>() as u32;
        Ok(Self::Compute(ComputePipeline::new(ctx, code, size, None)?))
    }

    fn wgsl(ctx: &Arc<Context>, code: &[u8]) -> Result<Self> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::query::{MaxHits, Output};

    /// Every query `Query::validate` accepts, on every backend, with and
    /// without subgroup ballots: each shader its passes ask for is
    /// compiled (a miss would be a library bug at run time).
    #[test]
    fn every_valid_query_has_its_shaders() {
        let mut checked = 0;
        for backend in [
            Backend::Pipeline,
            Backend::RayQuery,
            Backend::Wgsl,
            Backend::Compute,
        ] {
            for method in [
                Method::FirstHit,
                Method::Gather,
                Method::Cull,
                Method::NextHit,
                Method::EpsRetrace,
            ] {
                for layout in [HitLayout::Aos, HitLayout::Soa] {
                    for sort in [
                        SortMode::Progressive,
                        SortMode::PostPass,
                        SortMode::None,
                        SortMode::Host,
                    ] {
                        for max_hits in [MaxHits::N(1), MaxHits::N(4), MaxHits::All] {
                            for barycentrics in [false, true] {
                                for output in [Output::Fixed, Output::Exact] {
                                    let q = Query {
                                        backend,
                                        method,
                                        layout,
                                        sort,
                                        max_hits,
                                        barycentrics,
                                        output,
                                        ..Query::default()
                                    };
                                    if q.validate().is_ok() {
                                        checked += check(&q);
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        assert!(checked > 500, "{checked} shader lookups");
    }

    /// What build.rs compiled is exactly the variant lists, once each.
    #[test]
    fn the_compiled_table_is_the_variant_lists() {
        let mut listed: Vec<String> = variants::shader_variants()
            .iter()
            .chain(&variants::wgsl_variants())
            .map(Variant::name)
            .collect();
        listed.sort();
        let mut compiled: Vec<String> = SHADERS.iter().map(|(n, _)| n.to_string()).collect();
        compiled.sort();
        assert_eq!(listed, compiled);
    }

    /// The variants `q` needs in every mode its method runs, for each
    /// traversal and ballot setting; returns how many were looked up.
    fn check(q: &Query) -> usize {
        let modes: &[GatherMode] = match q.method {
            Method::Cull => &[GatherMode::Cull, GatherMode::Probe, GatherMode::Keep],
            _ => &[GatherMode::Keep],
        };
        let mut n = 0;
        for &mode in modes {
            for walk in [Traversal::Lane, Traversal::Packet, Traversal::Wide] {
                for (any_hit, compute) in [(false, false), (true, true), (false, true)] {
                    // Wide traversal resolves only where compute has ballots.
                    if walk == Traversal::Wide && !compute {
                        continue;
                    }
                    let b = Ballots { any_hit, compute };
                    let stages = traversal_stages(q, mode, walk, b)
                        .unwrap_or_else(|e| panic!("{}: {e}", q.label()));
                    let mut vs = stages.variants();
                    if q.sort == SortMode::PostPass {
                        vs.push(SortPass::variant(q.layout, q.barycentrics, compute));
                    }
                    if q.output == Output::Exact {
                        vs.push(Variant::of(Source::Scan));
                    }
                    for v in vs {
                        assert!(spirv(&v).is_ok(), "{}: no {}", q.label(), v.name());
                        n += 1;
                    }
                }
            }
        }
        n
    }
}
