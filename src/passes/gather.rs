//! The gather pass (paper section 2): every triangle candidate is recorded
//! and ignored, sorting progressively or leaving order to `SortPass`; with
//! culling, the N-th of a full buffer is accepted; the probe after culling.
//! One GLSL body (`insert.glsl`) behind three entry points: the ray tracing
//! pipeline (raygen + any-hit), an inline ray query and the own BVH
//! (compute); and the same algorithm in WGSL (shaders/wgsl/gather.wgsl)
//! through naga.

use super::variants::{Source, Variant};
use super::{walk_of, Ballots, GatherMode, Stages};
use crate::query::{Backend, Query, Traversal};

pub struct GatherPass;

impl GatherPass {
    /// The shaders of `q`'s gather (backend, layout, sort, barycentrics)
    /// in `mode`; `walk` is the compute backend's resolved traversal.
    pub(crate) fn stages(q: &Query, mode: GatherMode, walk: Traversal, b: Ballots) -> Stages {
        let body = |s| {
            Variant::of(s)
                .layout(q.layout.into())
                .order(q.sort.into())
                .bary(q.barycentrics)
                .mode(mode)
        };
        match q.backend {
            Backend::Pipeline => Stages::Pipeline {
                raygen: body(Source::GatherRgen),
                any_hit: Some(body(Source::GatherRahit).simd(b.any_hit)),
                closest_hit: None,
            },
            Backend::RayQuery => Stages::Kernel(body(Source::GatherComp).simd(b.compute)),
            Backend::Wgsl => Stages::Kernel(body(Source::GatherWgsl)),
            Backend::Compute => Stages::Kernel(
                body(Source::GatherComp)
                    .simd(b.compute)
                    .own_bvh(walk_of(walk)),
            ),
        }
    }
}
