//! Exact next-hit (multi-pass) and epsilon re-trace: the methods that find
//! hits one traversal at a time (`nexthit.glsl`, `gather/eps.rgen`).

use super::{bary_define, layout_define, spirv, Launch};
use crate::error::{Error, Result};
use crate::query::{Backend, HitLayout};
use crate::vk::{AccelStruct, Context, RtShaders};
use std::sync::Arc;

pub struct NextHitPass;

impl NextHitPass {
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        backend: Backend,
        layout: HitLayout,
        bary: bool,
    ) -> Result<Launch> {
        let defs = [layout_define(layout), bary_define(bary)];
        match backend {
            Backend::Pipeline => Launch::pipeline(
                ctx,
                tlas,
                &RtShaders {
                    raygen: spirv("gather/nexthit.rgen", &defs)?,
                    miss: spirv("gather/gather.rmiss", &[])?,
                    any_hit: Some(spirv("gather/nexthit.rahit", &defs)?),
                    closest_hit: None,
                },
            ),
            Backend::RayQuery => Launch::ray_query(ctx, tlas, spirv("query/nexthit.comp", &defs)?),
            Backend::Wgsl => Err(Error::Query("next-hit has no WGSL kernel".into())),
        }
    }
}

pub struct EpsRetracePass;

impl EpsRetracePass {
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        backend: Backend,
        layout: HitLayout,
        bary: bool,
    ) -> Result<Launch> {
        let defs = [layout_define(layout), bary_define(bary)];
        match backend {
            Backend::Pipeline => Launch::pipeline(
                ctx,
                tlas,
                &RtShaders {
                    raygen: spirv("gather/eps.rgen", &defs)?,
                    miss: spirv("gather/gather.rmiss", &[])?,
                    any_hit: None,
                    closest_hit: Some(spirv("gather/firsthit.rchit", &defs)?),
                },
            ),
            Backend::RayQuery => Launch::ray_query(ctx, tlas, spirv("query/eps.comp", &defs)?),
            Backend::Wgsl => Err(Error::Query("epsilon re-trace has no WGSL kernel".into())),
        }
    }
}
