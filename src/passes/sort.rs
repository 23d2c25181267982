//! Post-traversal selection sort (paper section 2.2), one invocation per ray.

use super::layout::PushConstants;
use super::spirv;
use super::variants::{Source, Variant};
use crate::error::Result;
use crate::query::HitLayout;
use crate::vk::{ComputePipeline, Context};
use ash::vk;
use std::sync::Arc;

/// Matches `local_size_x` in shaders/sort/selection_sort.comp.
const WORKGROUP: u32 = 64;

pub struct SortPass {
    pipeline: ComputePipeline,
}

impl SortPass {
    /// The sort's shader for `layout` and barycentrics, with or without
    /// subgroup ballots in compute.
    pub(crate) fn variant(layout: HitLayout, bary: bool, ballot: bool) -> Variant {
        Variant::of(Source::SelectionSort)
            .layout(layout.into())
            .bary(bary)
            .simd(ballot)
    }

    pub fn new(ctx: &Arc<Context>, layout: HitLayout, bary: bool) -> Result<Self> {
        let code = spirv(&Self::variant(layout, bary, ctx.info().ballot_compute))?;
        let pipeline =
            ComputePipeline::new(ctx, code, std::mem::size_of::<PushConstants>() as u32, None)?;
        Ok(Self { pipeline })
    }

    pub fn record(&self, cmd: vk::CommandBuffer, push: &PushConstants) {
        self.pipeline.record(
            cmd,
            bytemuck::bytes_of(push),
            push.ray_count.div_ceil(WORKGROUP),
        );
    }
}
