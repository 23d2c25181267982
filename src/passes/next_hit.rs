//! Exact next-hit (multi-pass) and epsilon re-trace: the methods that find
//! hits one traversal at a time (`nexthit.glsl`, `gather/eps.rgen`).

use super::{bary_define, layout_define, spirv, Launch};
use crate::error::{Error, Result};
use crate::query::{Backend, HitLayout};
use crate::vk::{AccelStruct, Context, RtShaders};
use std::sync::Arc;

/// The shaders of a one-hit-per-traversal method in both forms.
struct OneHitShaders {
    what: &'static str,
    raygen: &'static str,
    any_hit: Option<&'static str>,
    closest_hit: Option<&'static str>,
    compute: &'static str,
}

fn build(
    ctx: &Arc<Context>,
    tlas: &AccelStruct,
    backend: Backend,
    layout: HitLayout,
    bary: bool,
    s: OneHitShaders,
) -> Result<Launch> {
    let defs = [layout_define(layout), bary_define(bary)];
    match backend {
        Backend::Pipeline => Launch::pipeline(
            ctx,
            tlas,
            &RtShaders {
                raygen: spirv(s.raygen, &defs)?,
                miss: spirv("gather/gather.rmiss", &[])?,
                any_hit: s.any_hit.map(|f| spirv(f, &defs)).transpose()?,
                closest_hit: s.closest_hit.map(|f| spirv(f, &defs)).transpose()?,
            },
        ),
        Backend::RayQuery => Launch::ray_query(ctx, tlas, spirv(s.compute, &defs)?),
        Backend::Wgsl => Err(Error::Query(format!("{} has no WGSL kernel", s.what))),
        Backend::Compute => Err(Error::Query(format!(
            "{} has no compute-backend kernel",
            s.what
        ))),
    }
}

pub struct NextHitPass;

impl NextHitPass {
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        backend: Backend,
        layout: HitLayout,
        bary: bool,
    ) -> Result<Launch> {
        let shaders = OneHitShaders {
            what: "next-hit",
            raygen: "gather/nexthit.rgen",
            any_hit: Some("gather/nexthit.rahit"),
            closest_hit: None,
            compute: "query/nexthit.comp",
        };
        build(ctx, tlas, backend, layout, bary, shaders)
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
        let shaders = OneHitShaders {
            what: "epsilon re-trace",
            raygen: "gather/eps.rgen",
            any_hit: None,
            closest_hit: Some("gather/firsthit.rchit"),
            compute: "query/eps.comp",
        };
        build(ctx, tlas, backend, layout, bary, shaders)
    }
}
