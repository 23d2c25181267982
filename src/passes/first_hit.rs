//! The first-hit baseline (paper Figure 4): opaque traversal, closest-hit.

use super::{bary_define, layout_define, spirv, Launch};
use crate::error::Result;
use crate::query::HitLayout;
use crate::vk::{AccelStruct, Context, RtShaders};
use std::sync::Arc;

pub struct FirstHitPass;

impl FirstHitPass {
    pub fn build(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        layout: HitLayout,
        bary: bool,
    ) -> Result<Launch> {
        let defs = [layout_define(layout), bary_define(bary)];
        Launch::pipeline(
            ctx,
            tlas,
            &RtShaders {
                raygen: spirv("gather/firsthit.rgen", &defs)?,
                miss: spirv("gather/gather.rmiss", &[])?,
                any_hit: None,
                closest_hit: Some(spirv("gather/firsthit.rchit", &defs)?),
            },
        )
    }
}
