//! The first-hit baseline (paper Figure 4): opaque traversal, closest-hit.

use super::layout::PushConstants;
use super::{bary_define, layout_define, spirv};
use crate::error::Result;
use crate::query::HitLayout;
use crate::vk::{AccelStruct, Context, RayTracingPipeline, RtShaders};
use ash::vk;
use std::sync::Arc;

pub struct FirstHitPass {
    pipeline: RayTracingPipeline,
}

impl FirstHitPass {
    pub fn new(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        layout: HitLayout,
        bary: bool,
    ) -> Result<Self> {
        let (l, b) = (layout_define(layout), bary_define(bary));
        let shaders = RtShaders {
            raygen: spirv("gather/firsthit.rgen", &[l, b])?,
            miss: spirv("gather/gather.rmiss", &[])?,
            any_hit: None,
            closest_hit: Some(spirv("gather/firsthit.rchit", &[l, b])?),
        };
        let pipeline = RayTracingPipeline::new(
            ctx,
            &shaders,
            std::mem::size_of::<PushConstants>() as u32,
            tlas,
        )?;
        Ok(Self { pipeline })
    }

    pub fn record(&self, cmd: vk::CommandBuffer, push: &PushConstants, width: u32, height: u32) {
        self.pipeline
            .record(cmd, bytemuck::bytes_of(push), width, height);
    }
}
