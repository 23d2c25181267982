//! The gather pass on the ray tracing pipeline: ray generation traces each
//! ray once; the any-hit shader records every candidate and ignores it
//! (paper section 2), sorting progressively or leaving order to `SortPass`.

use super::layout::PushConstants;
use super::{gather_defines, spirv, GatherMode};
use crate::error::Result;
use crate::query::{HitLayout, SortMode};
use crate::vk::{AccelStruct, Context, RayTracingPipeline, RtShaders};
use ash::vk;
use std::sync::Arc;

pub struct GatherPass {
    pipeline: RayTracingPipeline,
}

impl GatherPass {
    pub fn new(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        layout: HitLayout,
        sort: SortMode,
        bary: bool,
        mode: GatherMode,
    ) -> Result<Self> {
        let defs = gather_defines(layout, sort, bary, mode);
        let shaders = RtShaders {
            raygen: spirv("gather/gather.rgen", &defs)?,
            miss: spirv("gather/gather.rmiss", &[])?,
            any_hit: Some(spirv("gather/gather.rahit", &defs)?),
            closest_hit: None,
        };
        let pipeline = RayTracingPipeline::new(
            ctx,
            &shaders,
            std::mem::size_of::<PushConstants>() as u32,
            tlas,
        )?;
        Ok(Self { pipeline })
    }

    /// Records the launch; rays are laid out `width` per row.
    pub fn record(&self, cmd: vk::CommandBuffer, push: &PushConstants, width: u32, height: u32) {
        self.pipeline
            .record(cmd, bytemuck::bytes_of(push), width, height);
    }
}
