//! Exact next-hit (multi-pass) and epsilon re-trace: the methods that find
//! hits one traversal at a time (`nexthit.glsl`, `gather/eps.rgen`).

use super::variants::{Source, Variant};
use super::{walk_of, Ballots, Stages};
use crate::error::{Error, Result};
use crate::query::{Backend, Query, Traversal};

/// The shaders of a one-hit-per-traversal method in both forms.
struct OneHitShaders {
    what: &'static str,
    raygen: Source,
    any_hit: Option<Source>,
    closest_hit: Option<Source>,
    compute: Source,
}

fn stages(q: &Query, walk: Traversal, b: Ballots, s: OneHitShaders) -> Result<Stages> {
    let v = |s| Variant::of(s).layout(q.layout.into()).bary(q.barycentrics);
    Ok(match q.backend {
        Backend::Pipeline => Stages::Pipeline {
            raygen: v(s.raygen),
            any_hit: s.any_hit.map(v),
            closest_hit: s.closest_hit.map(v),
        },
        Backend::RayQuery => Stages::Kernel(v(s.compute).simd(b.compute)),
        Backend::Wgsl => return Err(Error::Query(format!("{} has no WGSL kernel", s.what))),
        Backend::Compute => Stages::Kernel(v(s.compute).simd(b.compute).own_bvh(walk_of(walk))),
    })
}

pub struct NextHitPass;

impl NextHitPass {
    /// `walk`: the compute backend's resolved traversal.
    pub(crate) fn stages(q: &Query, walk: Traversal, b: Ballots) -> Result<Stages> {
        let shaders = OneHitShaders {
            what: "next-hit",
            raygen: Source::NextHitRgen,
            any_hit: Some(Source::NextHitRahit),
            closest_hit: None,
            compute: Source::NextHitComp,
        };
        stages(q, walk, b, shaders)
    }
}

pub struct EpsRetracePass;

impl EpsRetracePass {
    /// `walk`: the compute backend's resolved traversal.
    pub(crate) fn stages(q: &Query, walk: Traversal, b: Ballots) -> Result<Stages> {
        let shaders = OneHitShaders {
            what: "epsilon re-trace",
            raygen: Source::EpsRgen,
            any_hit: None,
            closest_hit: Some(Source::FirstHitRchit),
            compute: Source::EpsComp,
        };
        stages(q, walk, b, shaders)
    }
}
