//! Exact next-hit (multi-pass) and epsilon re-trace: the methods that find
//! hits one traversal at a time (`nexthit.glsl`, `gather/eps.rgen`).

use super::{bary_define, layout_define, simd_define, spirv, Launch};
use crate::error::{Error, Result};
use crate::query::{Backend, Query, Traversal};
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
    q: &Query,
    walk: Traversal,
    s: OneHitShaders,
) -> Result<Launch> {
    let defs = [layout_define(q.layout), bary_define(q.barycentrics)];
    let compute_defs = [defs[0], defs[1], simd_define(ctx.info().ballot_compute)];
    match q.backend {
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
        Backend::RayQuery => Launch::ray_query(ctx, tlas, spirv(s.compute, &compute_defs)?),
        Backend::Wgsl => Err(Error::Query(format!("{} has no WGSL kernel", s.what))),
        Backend::Compute => {
            let mut d = compute_defs.to_vec();
            d.push(super::variants::OWN_BVH);
            d.push(super::bvh_define(walk));
            Launch::compute(ctx, spirv(s.compute, &d)?)
        }
    }
}

pub struct NextHitPass;

impl NextHitPass {
    /// `walk`: the compute backend's resolved traversal.
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        q: &Query,
        walk: Traversal,
    ) -> Result<Launch> {
        let shaders = OneHitShaders {
            what: "next-hit",
            raygen: "gather/nexthit.rgen",
            any_hit: Some("gather/nexthit.rahit"),
            closest_hit: None,
            compute: "query/nexthit.comp",
        };
        build(ctx, tlas, q, walk, shaders)
    }
}

pub struct EpsRetracePass;

impl EpsRetracePass {
    /// `walk`: the compute backend's resolved traversal.
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        q: &Query,
        walk: Traversal,
    ) -> Result<Launch> {
        let shaders = OneHitShaders {
            what: "epsilon re-trace",
            raygen: "gather/eps.rgen",
            any_hit: None,
            closest_hit: Some("gather/firsthit.rchit"),
            compute: "query/eps.comp",
        };
        build(ctx, tlas, q, walk, shaders)
    }
}
