//! The gather pass (paper section 2): every triangle candidate is recorded
//! and ignored, sorting progressively or leaving order to `SortPass`; with
//! culling, the N-th of a full buffer is accepted; the probe after culling.
//! One GLSL body (`insert.glsl`) behind two entry points: the ray tracing
//! pipeline (raygen + any-hit) and an inline ray query (compute); and the
//! same algorithm in WGSL (shaders/wgsl/gather.wgsl) through naga.

use super::{gather_defines, simd_define, spirv, GatherMode, Launch};
use crate::error::Result;
use crate::query::{Backend, Query, Traversal};
use crate::vk::{AccelStruct, Context, RtShaders};
use std::sync::Arc;

pub struct GatherPass;

impl GatherPass {
    /// The traversal pass of `q` (backend, layout, sort, barycentrics) in
    /// `mode`; `walk` is the compute backend's resolved traversal.
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        q: &Query,
        mode: GatherMode,
        walk: Traversal,
    ) -> Result<Launch> {
        let backend = q.backend;
        let defs = gather_defines(q.layout, q.sort, q.barycentrics, mode);
        let info = ctx.info();
        let with_simd = |ballot: bool| {
            let mut d = defs.to_vec();
            d.push(simd_define(ballot));
            d
        };
        match backend {
            Backend::Pipeline => Launch::pipeline(
                ctx,
                tlas,
                &RtShaders {
                    raygen: spirv("gather/gather.rgen", &defs)?,
                    miss: spirv("gather/gather.rmiss", &[])?,
                    any_hit: Some(spirv(
                        "gather/gather.rahit",
                        &with_simd(info.ballot_any_hit),
                    )?),
                    closest_hit: None,
                },
            ),
            Backend::RayQuery => Launch::ray_query(
                ctx,
                tlas,
                spirv("query/gather.comp", &with_simd(info.ballot_compute))?,
            ),
            Backend::Wgsl => Launch::wgsl(ctx, spirv("wgsl/gather.wgsl", &defs)?),
            Backend::Compute => {
                let mut d = with_simd(info.ballot_compute);
                d.push(super::variants::OWN_BVH);
                d.push(super::bvh_define(walk));
                Launch::compute(ctx, spirv("query/gather.comp", &d)?)
            }
        }
    }
}
