//! The first-hit baseline (paper Figure 4): opaque traversal, closest-hit.

use super::variants::{Source, Variant};
use super::Stages;
use crate::query::HitLayout;

pub struct FirstHitPass;

impl FirstHitPass {
    pub(crate) fn stages(layout: HitLayout, bary: bool) -> Stages {
        let v = |s| Variant::of(s).layout(layout.into()).bary(bary);
        Stages::Pipeline {
            raygen: v(Source::FirstHitRgen),
            any_hit: None,
            closest_hit: Some(v(Source::FirstHitRchit)),
        }
    }
}
