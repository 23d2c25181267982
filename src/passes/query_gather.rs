//! The gather pass as an inline ray query in a compute shader: the same
//! insertion, keep-N, merge and culling body as the any-hit shader, driven
//! by a `rayQueryProceedEXT` loop.

use super::layout::PushConstants;
use super::{gather_defines, spirv, GatherMode};
use crate::error::Result;
use crate::query::{HitLayout, SortMode};
use crate::vk::{AccelStruct, ComputePipeline, Context};
use ash::vk;
use std::sync::Arc;

/// Matches `local_size_x/y` in shaders/query/gather.comp: 8x8 ray tiles.
const TILE: u32 = 8;

pub struct QueryGatherPass {
    pipeline: ComputePipeline,
}

impl QueryGatherPass {
    pub fn new(
        ctx: &Arc<Context>,
        tlas: &AccelStruct,
        layout: HitLayout,
        sort: SortMode,
        bary: bool,
        mode: GatherMode,
    ) -> Result<Self> {
        let code = spirv(
            "query/gather.comp",
            &gather_defines(layout, sort, bary, mode),
        )?;
        let pipeline = ComputePipeline::new(
            ctx,
            code,
            std::mem::size_of::<PushConstants>() as u32,
            Some(tlas),
        )?;
        Ok(Self { pipeline })
    }

    /// Records the dispatch over a `width` x `height` ray grid.
    pub fn record(&self, cmd: vk::CommandBuffer, push: &PushConstants, width: u32, height: u32) {
        self.pipeline.record_2d(
            cmd,
            bytemuck::bytes_of(push),
            width.div_ceil(TILE),
            height.div_ceil(TILE),
        );
    }
}
