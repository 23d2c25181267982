//! Pipelines: a ray tracing pipeline with its shader binding table and the
//! TLAS descriptor, a compute pipeline, and GPU timestamps.

use super::{AccelStruct, Buffer, Context};
use crate::error::{Error, Result, VkContext};
use ash::vk;
use gpu_allocator::MemoryLocation;
use std::sync::Arc;

/// Creates a shader module from SPIR-V bytes; the caller destroys it.
fn shader_module(ctx: &Context, spirv: &[u8]) -> Result<vk::ShaderModule> {
    let words: Vec<u32> = spirv
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let ci = vk::ShaderModuleCreateInfo::default().code(&words);
    // SAFETY: the words are SPIR-V compiled by build.rs.
    unsafe { ctx.device.create_shader_module(&ci, None) }.vk("creating a shader module")
}

fn push_range(stages: vk::ShaderStageFlags, size: u32) -> [vk::PushConstantRange; 1] {
    [vk::PushConstantRange {
        stage_flags: stages,
        offset: 0,
        size,
    }]
}

const RT_STAGES: vk::ShaderStageFlags = vk::ShaderStageFlags::from_raw(
    vk::ShaderStageFlags::RAYGEN_KHR.as_raw()
        | vk::ShaderStageFlags::ANY_HIT_KHR.as_raw()
        | vk::ShaderStageFlags::CLOSEST_HIT_KHR.as_raw()
        | vk::ShaderStageFlags::MISS_KHR.as_raw(),
);

/// A descriptor set with the TLAS at binding 0 (`BINDING_TLAS` in
/// multihit.glsl) and `buffers.len()` storage buffers at bindings 1.., used
/// by the ray tracing, ray query and WGSL pipelines.
pub struct DescriptorSet {
    ctx: Arc<Context>,
    layout: vk::DescriptorSetLayout,
    pool: vk::DescriptorPool,
    set: vk::DescriptorSet,
}

/// The set layout: TLAS at 0, then `storage` storage buffers.
fn set_layout_bindings(
    stages: vk::ShaderStageFlags,
    storage: u32,
) -> Vec<vk::DescriptorSetLayoutBinding<'static>> {
    let mut b = vec![vk::DescriptorSetLayoutBinding::default()
        .binding(0)
        .descriptor_type(vk::DescriptorType::ACCELERATION_STRUCTURE_KHR)
        .descriptor_count(1)
        .stage_flags(stages)];
    for i in 0..storage {
        b.push(
            vk::DescriptorSetLayoutBinding::default()
                .binding(1 + i)
                .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                .descriptor_count(1)
                .stage_flags(stages),
        );
    }
    b
}

/// Creates the layout of a [`DescriptorSet`]; the caller destroys it.
fn create_set_layout(
    ctx: &Context,
    stages: vk::ShaderStageFlags,
    storage: u32,
) -> Result<vk::DescriptorSetLayout> {
    let bindings = set_layout_bindings(stages, storage);
    let sli = vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings);
    // SAFETY: plain creation from a filled-in create info.
    unsafe { ctx.device.create_descriptor_set_layout(&sli, None) }.vk("creating a set layout")
}

impl DescriptorSet {
    pub fn new(
        ctx: &Arc<Context>,
        stages: vk::ShaderStageFlags,
        tlas: &AccelStruct,
        buffers: &[&Buffer],
    ) -> Result<Self> {
        let d = &ctx.device;
        // SAFETY (this function): handles are owned by the returned value, or
        // destroyed by Drop of the partially built value on error.
        let layout = create_set_layout(ctx, stages, buffers.len() as u32)?;
        let mut this = Self {
            ctx: ctx.clone(),
            layout,
            pool: vk::DescriptorPool::null(),
            set: vk::DescriptorSet::null(),
        };
        let mut sizes = vec![vk::DescriptorPoolSize {
            ty: vk::DescriptorType::ACCELERATION_STRUCTURE_KHR,
            descriptor_count: 1,
        }];
        if !buffers.is_empty() {
            sizes.push(vk::DescriptorPoolSize {
                ty: vk::DescriptorType::STORAGE_BUFFER,
                descriptor_count: buffers.len() as u32,
            });
        }
        let pi = vk::DescriptorPoolCreateInfo::default()
            .max_sets(1)
            .pool_sizes(&sizes);
        this.pool =
            unsafe { d.create_descriptor_pool(&pi, None) }.vk("creating a descriptor pool")?;
        let layouts = [layout];
        let ai = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(this.pool)
            .set_layouts(&layouts);
        this.set = unsafe { d.allocate_descriptor_sets(&ai) }.vk("allocating a descriptor set")?[0];
        let handles = [tlas.raw];
        let mut as_write = vk::WriteDescriptorSetAccelerationStructureKHR::default()
            .acceleration_structures(&handles);
        let mut write = vk::WriteDescriptorSet::default()
            .dst_set(this.set)
            .dst_binding(0)
            .descriptor_type(vk::DescriptorType::ACCELERATION_STRUCTURE_KHR)
            .push_next(&mut as_write);
        // ash does not derive the count from a pushed-next write.
        write.descriptor_count = 1;
        let infos: Vec<[vk::DescriptorBufferInfo; 1]> = buffers
            .iter()
            .map(|b| {
                [vk::DescriptorBufferInfo {
                    buffer: b.raw,
                    offset: 0,
                    range: vk::WHOLE_SIZE,
                }]
            })
            .collect();
        let mut writes = vec![write];
        for (i, info) in infos.iter().enumerate() {
            writes.push(
                vk::WriteDescriptorSet::default()
                    .dst_set(this.set)
                    .dst_binding(1 + i as u32)
                    .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                    .buffer_info(info),
            );
        }
        unsafe { d.update_descriptor_sets(&writes, &[]) };
        Ok(this)
    }
}

impl Drop for DescriptorSet {
    fn drop(&mut self) {
        let d = &self.ctx.device;
        // SAFETY: no pending GPU work uses the set; null handles are ignored.
        unsafe {
            d.destroy_descriptor_pool(self.pool, None);
            d.destroy_descriptor_set_layout(self.layout, None);
        }
    }
}

/// Shaders of a ray tracing pipeline: ray generation, miss, and a triangle
/// hit group with an any-hit and/or a closest-hit shader.
pub struct RtShaders<'a> {
    pub raygen: &'a [u8],
    pub miss: &'a [u8],
    pub any_hit: Option<&'a [u8]>,
    pub closest_hit: Option<&'a [u8]>,
}

/// A ray tracing pipeline bound to one TLAS.
pub struct RayTracingPipeline {
    ctx: Arc<Context>,
    raw: vk::Pipeline,
    layout: vk::PipelineLayout,
    tlas_set: DescriptorSet,
    _sbt: Buffer,
    regions: [vk::StridedDeviceAddressRegionKHR; 4],
}

impl RayTracingPipeline {
    pub fn new(
        ctx: &Arc<Context>,
        shaders: &RtShaders<'_>,
        push_size: u32,
        tlas: &AccelStruct,
    ) -> Result<Self> {
        let d = &ctx.device;
        let tlas_set = DescriptorSet::new(ctx, vk::ShaderStageFlags::RAYGEN_KHR, tlas, &[])?;
        // SAFETY (this function): every handle created is owned by the returned
        // value, or destroyed by Drop of a partially built value on error.
        let mut this = Self {
            ctx: ctx.clone(),
            raw: vk::Pipeline::null(),
            layout: vk::PipelineLayout::null(),
            tlas_set,
            _sbt: Buffer::new(
                ctx,
                "shader binding table",
                16,
                vk::BufferUsageFlags::SHADER_BINDING_TABLE_KHR,
                MemoryLocation::CpuToGpu,
            )?,
            regions: Default::default(),
        };
        let layouts = [this.tlas_set.layout];
        let ranges = push_range(RT_STAGES, push_size);
        let li = vk::PipelineLayoutCreateInfo::default()
            .set_layouts(&layouts)
            .push_constant_ranges(&ranges);
        this.layout =
            unsafe { d.create_pipeline_layout(&li, None) }.vk("creating a pipeline layout")?;

        let mut modules = vec![shader_module(ctx, shaders.raygen)?];
        modules.push(shader_module(ctx, shaders.miss)?);
        let mut stages = vec![
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::RAYGEN_KHR)
                .module(modules[0])
                .name(c"main"),
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::MISS_KHR)
                .module(modules[1])
                .name(c"main"),
        ];
        let general = |i: u32| {
            vk::RayTracingShaderGroupCreateInfoKHR::default()
                .ty(vk::RayTracingShaderGroupTypeKHR::GENERAL)
                .general_shader(i)
                .closest_hit_shader(vk::SHADER_UNUSED_KHR)
                .any_hit_shader(vk::SHADER_UNUSED_KHR)
                .intersection_shader(vk::SHADER_UNUSED_KHR)
        };
        let mut hit = vk::RayTracingShaderGroupCreateInfoKHR::default()
            .ty(vk::RayTracingShaderGroupTypeKHR::TRIANGLES_HIT_GROUP)
            .general_shader(vk::SHADER_UNUSED_KHR)
            .closest_hit_shader(vk::SHADER_UNUSED_KHR)
            .any_hit_shader(vk::SHADER_UNUSED_KHR)
            .intersection_shader(vk::SHADER_UNUSED_KHR);
        if let Some(ah) = shaders.any_hit {
            modules.push(shader_module(ctx, ah)?);
            stages.push(
                vk::PipelineShaderStageCreateInfo::default()
                    .stage(vk::ShaderStageFlags::ANY_HIT_KHR)
                    .module(*modules.last().unwrap())
                    .name(c"main"),
            );
            hit = hit.any_hit_shader(stages.len() as u32 - 1);
        }
        if let Some(ch) = shaders.closest_hit {
            modules.push(shader_module(ctx, ch)?);
            stages.push(
                vk::PipelineShaderStageCreateInfo::default()
                    .stage(vk::ShaderStageFlags::CLOSEST_HIT_KHR)
                    .module(*modules.last().unwrap())
                    .name(c"main"),
            );
            hit = hit.closest_hit_shader(stages.len() as u32 - 1);
        }
        let groups = [general(0), general(1), hit];
        let pci = vk::RayTracingPipelineCreateInfoKHR::default()
            .stages(&stages)
            .groups(&groups)
            .max_pipeline_ray_recursion_depth(1)
            .layout(this.layout);
        let created = unsafe {
            ctx.rt.create_ray_tracing_pipelines(
                vk::DeferredOperationKHR::null(),
                ctx.pipeline_cache(),
                &[pci],
                None,
            )
        };
        for m in modules {
            unsafe { d.destroy_shader_module(m, None) };
        }
        this.raw = created.map_err(|(_, r)| Error::Vulkan {
            what: "creating a ray tracing pipeline",
            result: r,
        })?[0];

        // Shader binding table: raygen, miss, hit regions, each aligned to
        // the device's base alignment; raygen size equals its stride.
        let info = ctx.info();
        let handle = info.shader_group_handle_size as u64;
        let stride = handle.next_multiple_of(info.shader_group_handle_alignment.max(1) as u64);
        let base = info.shader_group_base_alignment.max(1) as u64;
        let region = stride.next_multiple_of(base);
        let handles = unsafe {
            ctx.rt.get_ray_tracing_shader_group_handles(
                this.raw,
                0,
                groups.len() as u32,
                groups.len() * handle as usize,
            )
        }
        .vk("reading shader group handles")?;
        let mut table = vec![0u8; (3 * region + base) as usize];
        let mut sbt = Buffer::new(
            ctx,
            "shader binding table",
            table.len() as u64,
            vk::BufferUsageFlags::SHADER_BINDING_TABLE_KHR,
            MemoryLocation::CpuToGpu,
        )?;
        let start = sbt.address().next_multiple_of(base) - sbt.address();
        for g in 0..3u64 {
            let dst = (start + g * region) as usize;
            let src = (g * handle) as usize;
            table[dst..dst + handle as usize].copy_from_slice(&handles[src..src + handle as usize]);
        }
        sbt.write(0, &table)?;
        let at = |g: u64, size: u64, stride: u64| vk::StridedDeviceAddressRegionKHR {
            device_address: sbt.address() + start + g * region,
            stride,
            size,
        };
        this.regions = [
            at(0, region, region),
            at(1, region, stride),
            at(2, region, stride),
            vk::StridedDeviceAddressRegionKHR::default(),
        ];
        this._sbt = sbt;

        Ok(this)
    }

    /// Records a `width` x `height` launch with the given push constants.
    pub fn record(&self, cmd: vk::CommandBuffer, push: &[u8], width: u32, height: u32) {
        let d = &self.ctx.device;
        // SAFETY: the pipeline, set and SBT are alive for as long as self.
        unsafe {
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::RAY_TRACING_KHR, self.raw);
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::RAY_TRACING_KHR,
                self.layout,
                0,
                &[self.tlas_set.set],
                &[],
            );
            d.cmd_push_constants(cmd, self.layout, RT_STAGES, 0, push);
            self.ctx.rt.cmd_trace_rays(
                cmd,
                &self.regions[0],
                &self.regions[1],
                &self.regions[2],
                &self.regions[3],
                width,
                height,
                1,
            );
        }
    }
}

impl Drop for RayTracingPipeline {
    fn drop(&mut self) {
        let d = &self.ctx.device;
        // SAFETY: no pending GPU work uses the pipeline; null handles are ignored.
        unsafe {
            d.destroy_pipeline(self.raw, None);
            d.destroy_pipeline_layout(self.layout, None);
        }
    }
}

/// A compute pipeline with push constants and, for ray queries, the TLAS
/// (`with_tlas`), or a set of TLAS + storage buffers bound per dispatch
/// (`with_bindings`, for kernels without buffer device addresses: WGSL).
pub struct ComputePipeline {
    ctx: Arc<Context>,
    raw: vk::Pipeline,
    layout: vk::PipelineLayout,
    tlas_set: Option<DescriptorSet>,
    /// The layout sets passed to `record_bound` must have.
    bound_layout: vk::DescriptorSetLayout,
}

impl ComputePipeline {
    pub fn new(
        ctx: &Arc<Context>,
        spirv: &[u8],
        push_size: u32,
        tlas: Option<&AccelStruct>,
    ) -> Result<Self> {
        let tlas_set = tlas
            .map(|t| DescriptorSet::new(ctx, vk::ShaderStageFlags::COMPUTE, t, &[]))
            .transpose()?;
        let set_layouts: Vec<_> = tlas_set.iter().map(|s| s.layout).collect();
        let mut this = Self {
            ctx: ctx.clone(),
            raw: vk::Pipeline::null(),
            layout: vk::PipelineLayout::null(),
            tlas_set,
            bound_layout: vk::DescriptorSetLayout::null(),
        };
        this.create(spirv, push_size, &set_layouts)?;
        Ok(this)
    }

    /// No push constants; the TLAS and `buffers` storage buffers come in a
    /// [`DescriptorSet`] per dispatch.
    pub fn with_bindings(ctx: &Arc<Context>, spirv: &[u8], buffers: u32) -> Result<Self> {
        let mut this = Self {
            ctx: ctx.clone(),
            raw: vk::Pipeline::null(),
            layout: vk::PipelineLayout::null(),
            tlas_set: None,
            bound_layout: create_set_layout(ctx, vk::ShaderStageFlags::COMPUTE, buffers)?,
        };
        let layouts = [this.bound_layout];
        this.create(spirv, 0, &layouts)?;
        Ok(this)
    }

    fn create(
        &mut self,
        spirv: &[u8],
        push_size: u32,
        set_layouts: &[vk::DescriptorSetLayout],
    ) -> Result<()> {
        let d = &self.ctx.device;
        let ranges = push_range(vk::ShaderStageFlags::COMPUTE, push_size);
        let li = vk::PipelineLayoutCreateInfo::default()
            .set_layouts(set_layouts)
            .push_constant_ranges(if push_size > 0 { &ranges[..] } else { &[] });
        // SAFETY: handles are owned by self and destroyed by Drop.
        self.layout =
            unsafe { d.create_pipeline_layout(&li, None) }.vk("creating a pipeline layout")?;
        let module = shader_module(&self.ctx, spirv)?;
        let stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(module)
            .name(c"main");
        let ci = vk::ComputePipelineCreateInfo::default()
            .stage(stage)
            .layout(self.layout);
        let created = unsafe { d.create_compute_pipelines(self.ctx.pipeline_cache(), &[ci], None) };
        unsafe { d.destroy_shader_module(module, None) };
        self.raw = created.map_err(|(_, r)| Error::Vulkan {
            what: "creating a compute pipeline",
            result: r,
        })?[0];
        Ok(())
    }

    /// Records an `x` x `y` workgroup dispatch with `set` (made with this
    /// pipeline's binding count; see `with_bindings`).
    pub fn record_bound(&self, cmd: vk::CommandBuffer, set: &DescriptorSet, x: u32, y: u32) {
        let d = &self.ctx.device;
        // SAFETY: the pipeline and the set outlive the command buffer's
        // execution (the tracer waits for it before dropping either).
        unsafe {
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, self.raw);
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::COMPUTE,
                self.layout,
                0,
                &[set.set],
                &[],
            );
            d.cmd_dispatch(cmd, x, y, 1);
        }
    }

    /// Records a dispatch of `groups` workgroups, spread over x and y so no
    /// dimension passes maxComputeWorkGroupCount.
    pub fn record(&self, cmd: vk::CommandBuffer, push: &[u8], groups: u32) {
        let max_x = self.ctx.info().max_compute_work_group_count[0].max(1);
        let x = groups.min(max_x).max(1);
        let y = groups.div_ceil(x).max(1);
        self.record_2d(cmd, push, x, y);
    }

    /// Records an `x` x `y` workgroup dispatch.
    pub fn record_2d(&self, cmd: vk::CommandBuffer, push: &[u8], x: u32, y: u32) {
        let d = &self.ctx.device;
        // SAFETY: the pipeline and its set are alive for as long as self.
        unsafe {
            d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, self.raw);
            if let Some(s) = &self.tlas_set {
                d.cmd_bind_descriptor_sets(
                    cmd,
                    vk::PipelineBindPoint::COMPUTE,
                    self.layout,
                    0,
                    &[s.set],
                    &[],
                );
            }
            d.cmd_push_constants(cmd, self.layout, vk::ShaderStageFlags::COMPUTE, 0, push);
            d.cmd_dispatch(cmd, x, y, 1);
        }
    }
}

impl Drop for ComputePipeline {
    fn drop(&mut self) {
        // SAFETY: no pending GPU work uses the pipeline.
        unsafe {
            self.ctx.device.destroy_pipeline(self.raw, None);
            self.ctx.device.destroy_pipeline_layout(self.layout, None);
            self.ctx
                .device
                .destroy_descriptor_set_layout(self.bound_layout, None);
        }
    }
}

/// A barrier making shader writes visible to later shader reads/writes and
/// to transfers.
pub fn shader_barrier(ctx: &Context, cmd: vk::CommandBuffer) {
    let barrier = vk::MemoryBarrier::default()
        .src_access_mask(vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::TRANSFER_WRITE)
        .dst_access_mask(
            vk::AccessFlags::SHADER_READ
                | vk::AccessFlags::SHADER_WRITE
                | vk::AccessFlags::TRANSFER_READ,
        );
    let stages = vk::PipelineStageFlags::RAY_TRACING_SHADER_KHR
        | vk::PipelineStageFlags::COMPUTE_SHADER
        | vk::PipelineStageFlags::TRANSFER;
    // SAFETY: a plain barrier in a recording command buffer.
    unsafe {
        ctx.device.cmd_pipeline_barrier(
            cmd,
            stages,
            stages,
            vk::DependencyFlags::empty(),
            &[barrier],
            &[],
            &[],
        )
    };
}

/// GPU timestamps around recorded passes.
pub struct Timestamps {
    ctx: Arc<Context>,
    pool: vk::QueryPool,
    count: u32,
}

impl Timestamps {
    pub fn new(ctx: &Arc<Context>, count: u32) -> Result<Self> {
        let qi = vk::QueryPoolCreateInfo::default()
            .query_type(vk::QueryType::TIMESTAMP)
            .query_count(count);
        // SAFETY: destroyed in Drop.
        let pool =
            unsafe { ctx.device.create_query_pool(&qi, None) }.vk("creating a timestamp pool")?;
        Ok(Self {
            ctx: ctx.clone(),
            pool,
            count,
        })
    }

    pub fn record_reset(&self, cmd: vk::CommandBuffer) {
        unsafe {
            self.ctx
                .device
                .cmd_reset_query_pool(cmd, self.pool, 0, self.count)
        };
    }

    pub fn record(&self, cmd: vk::CommandBuffer, index: u32) {
        // SAFETY: index < count, checked by callers' fixed layouts.
        unsafe {
            self.ctx.device.cmd_write_timestamp(
                cmd,
                vk::PipelineStageFlags::ALL_COMMANDS,
                self.pool,
                index,
            )
        };
    }

    /// Timestamps in nanoseconds (after the work has completed).
    pub fn read_ns(&self) -> Result<Vec<f64>> {
        let mut raw = vec![0u64; self.count as usize];
        unsafe {
            self.ctx.device.get_query_pool_results(
                self.pool,
                0,
                &mut raw,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk("reading timestamps")?;
        let period = self.ctx.info().timestamp_period_ns as f64;
        Ok(raw.iter().map(|&t| t as f64 * period).collect())
    }
}

impl Drop for Timestamps {
    fn drop(&mut self) {
        unsafe { self.ctx.device.destroy_query_pool(self.pool, None) };
    }
}
