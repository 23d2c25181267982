//! Acceleration structures built on the device: BLASes as the build plan
//! says (src/scene/plan.rs: one per mesh, or merged parts with a transform
//! per geometry), compacted where the driver reports a compacted size, and
//! a TLAS over its entries.

use super::{Buffer, Context};
use crate::error::{Result, VkContext};
use ash::vk;
use gpu_allocator::MemoryLocation;
use std::sync::Arc;
use std::time::Instant;

/// An acceleration structure and the buffer holding it.
pub struct AccelStruct {
    ctx: Arc<Context>,
    pub(crate) raw: vk::AccelerationStructureKHR,
    _buffer: Buffer,
    address: u64,
}

impl AccelStruct {
    fn new(ctx: &Arc<Context>, ty: vk::AccelerationStructureTypeKHR, size: u64) -> Result<Self> {
        let buffer = Buffer::new(
            ctx,
            "acceleration structure",
            size,
            vk::BufferUsageFlags::ACCELERATION_STRUCTURE_STORAGE_KHR,
            MemoryLocation::GpuOnly,
        )?;
        let ci = vk::AccelerationStructureCreateInfoKHR::default()
            .buffer(buffer.raw)
            .size(size)
            .ty(ty);
        // SAFETY: the buffer is large enough and outlives the structure (field order).
        let raw = unsafe { ctx.accel.create_acceleration_structure(&ci, None) }
            .vk("creating an acceleration structure")?;
        let ai =
            vk::AccelerationStructureDeviceAddressInfoKHR::default().acceleration_structure(raw);
        let address = unsafe { ctx.accel.get_acceleration_structure_device_address(&ai) };
        Ok(Self {
            ctx: ctx.clone(),
            raw,
            _buffer: buffer,
            address,
        })
    }

    pub fn address(&self) -> u64 {
        self.address
    }
}

impl Drop for AccelStruct {
    fn drop(&mut self) {
        // SAFETY: no GPU work using the structure is pending when it is dropped.
        unsafe {
            self.ctx
                .accel
                .destroy_acceleration_structure(self.raw, None)
        };
    }
}

/// One triangle geometry of a BLAS, by device addresses.
#[derive(Debug, Clone, Copy)]
pub struct BlasGeometry {
    pub vertex_address: u64,
    pub vertex_count: u32,
    pub index_address: u64,
    pub triangle_count: u32,
    /// A row-major 3x4 transform the builder applies (merged parts), or 0.
    pub transform_address: u64,
}

/// What building acceleration structures cost, as the builds measure it.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct AccelStats {
    /// BLAS bytes as built, and after compaction.
    pub blas_bytes: u64,
    pub blas_bytes_compacted: u64,
    pub tlas_bytes: u64,
    /// The largest scratch buffer a build needed.
    pub scratch_bytes: u64,
    pub build_ms: f64,
}

fn scratch_buffer(ctx: &Arc<Context>, size: u64) -> Result<(Buffer, u64)> {
    let align = ctx.info().min_scratch_offset_alignment.max(1) as u64;
    let buf = Buffer::new(
        ctx,
        "acceleration structure scratch",
        size + align,
        vk::BufferUsageFlags::empty(),
        MemoryLocation::GpuOnly,
    )?;
    let addr = buf.address().next_multiple_of(align);
    Ok((buf, addr))
}

fn build_barrier(ctx: &Context, cmd: vk::CommandBuffer) {
    let barrier = vk::MemoryBarrier::default()
        .src_access_mask(vk::AccessFlags::ACCELERATION_STRUCTURE_WRITE_KHR)
        .dst_access_mask(
            vk::AccessFlags::ACCELERATION_STRUCTURE_READ_KHR
                | vk::AccessFlags::ACCELERATION_STRUCTURE_WRITE_KHR,
        );
    // SAFETY: a plain barrier in a recording command buffer.
    unsafe {
        ctx.device.cmd_pipeline_barrier(
            cmd,
            vk::PipelineStageFlags::ACCELERATION_STRUCTURE_BUILD_KHR,
            vk::PipelineStageFlags::ACCELERATION_STRUCTURE_BUILD_KHR
                | vk::PipelineStageFlags::RAY_TRACING_SHADER_KHR
                | vk::PipelineStageFlags::COMPUTE_SHADER,
            vk::DependencyFlags::empty(),
            &[barrier],
            &[],
            &[],
        )
    };
}

/// Builds one BLAS per entry of `meshes`. Geometry is left non-opaque so any-hit sees
/// every candidate, and flagged NO_DUPLICATE_ANY_HIT_INVOCATION so no
/// triangle is reported twice for one ray.
pub fn build_blases(
    ctx: &Arc<Context>,
    meshes: &[Vec<BlasGeometry>],
    compact: bool,
    stats: &mut AccelStats,
) -> Result<Vec<AccelStruct>> {
    let start = Instant::now();
    let geometries: Vec<Vec<vk::AccelerationStructureGeometryKHR>> = meshes
        .iter()
        .map(|geoms| {
            geoms
                .iter()
                .map(|g| {
                    let mut tri = vk::AccelerationStructureGeometryTrianglesDataKHR::default()
                        .vertex_format(vk::Format::R32G32B32_SFLOAT)
                        .vertex_data(vk::DeviceOrHostAddressConstKHR {
                            device_address: g.vertex_address,
                        })
                        .vertex_stride(12)
                        .max_vertex(g.vertex_count.saturating_sub(1))
                        .index_type(vk::IndexType::UINT32)
                        .index_data(vk::DeviceOrHostAddressConstKHR {
                            device_address: g.index_address,
                        });
                    if g.transform_address != 0 {
                        tri = tri.transform_data(vk::DeviceOrHostAddressConstKHR {
                            device_address: g.transform_address,
                        });
                    }
                    vk::AccelerationStructureGeometryKHR::default()
                        .geometry_type(vk::GeometryTypeKHR::TRIANGLES)
                        .geometry(vk::AccelerationStructureGeometryDataKHR { triangles: tri })
                        .flags(vk::GeometryFlagsKHR::NO_DUPLICATE_ANY_HIT_INVOCATION)
                })
                .collect()
        })
        .collect();
    let flags = vk::BuildAccelerationStructureFlagsKHR::PREFER_FAST_TRACE
        | if compact {
            vk::BuildAccelerationStructureFlagsKHR::ALLOW_COMPACTION
        } else {
            vk::BuildAccelerationStructureFlagsKHR::empty()
        };
    // Sizes and structures.
    let mut blases = Vec::with_capacity(meshes.len());
    let mut scratch_sizes = Vec::with_capacity(meshes.len());
    for (mesh, geoms) in meshes.iter().zip(&geometries) {
        let info = vk::AccelerationStructureBuildGeometryInfoKHR::default()
            .ty(vk::AccelerationStructureTypeKHR::BOTTOM_LEVEL)
            .flags(flags)
            .mode(vk::BuildAccelerationStructureModeKHR::BUILD)
            .geometries(geoms);
        let counts: Vec<u32> = mesh.iter().map(|g| g.triangle_count).collect();
        let mut sizes = vk::AccelerationStructureBuildSizesInfoKHR::default();
        // SAFETY: info and counts describe the same geometries.
        unsafe {
            ctx.accel.get_acceleration_structure_build_sizes(
                vk::AccelerationStructureBuildTypeKHR::DEVICE,
                &info,
                &counts,
                &mut sizes,
            )
        };
        blases.push(AccelStruct::new(
            ctx,
            vk::AccelerationStructureTypeKHR::BOTTOM_LEVEL,
            sizes.acceleration_structure_size,
        )?);
        scratch_sizes.push(sizes.build_scratch_size);
        stats.blas_bytes += sizes.acceleration_structure_size;
    }
    // Build in batches whose scratch fits in a modest budget.
    const SCRATCH_BUDGET: u64 = 256 << 20;
    let align = ctx.info().min_scratch_offset_alignment.max(1) as u64;
    let mut first = 0;
    while first < meshes.len() {
        let mut last = first;
        let mut total = 0u64;
        while last < meshes.len()
            && (last == first
                || total + scratch_sizes[last].next_multiple_of(align) <= SCRATCH_BUDGET)
        {
            total += scratch_sizes[last].next_multiple_of(align);
            last += 1;
        }
        stats.scratch_bytes = stats.scratch_bytes.max(total);
        let (_scratch, base) = scratch_buffer(ctx, total)?;
        ctx.submit_and_wait("building BLASes", |cmd| {
            let mut offset = 0u64;
            for i in first..last {
                let info = vk::AccelerationStructureBuildGeometryInfoKHR::default()
                    .ty(vk::AccelerationStructureTypeKHR::BOTTOM_LEVEL)
                    .flags(flags)
                    .mode(vk::BuildAccelerationStructureModeKHR::BUILD)
                    .geometries(&geometries[i])
                    .dst_acceleration_structure(blases[i].raw)
                    .scratch_data(vk::DeviceOrHostAddressKHR {
                        device_address: base + offset,
                    });
                offset += scratch_sizes[i].next_multiple_of(align);
                let ranges: Vec<_> = meshes[i]
                    .iter()
                    .map(|g| vk::AccelerationStructureBuildRangeInfoKHR {
                        primitive_count: g.triangle_count,
                        ..Default::default()
                    })
                    .collect();
                // SAFETY: every address points into live buffers of the right size.
                unsafe {
                    ctx.accel
                        .cmd_build_acceleration_structures(cmd, &[info], &[&ranges])
                };
            }
            build_barrier(ctx, cmd);
            Ok(())
        })?;
        first = last;
    }
    if compact && !blases.is_empty() {
        blases = compact_blases(ctx, blases, stats)?;
    } else {
        stats.blas_bytes_compacted = stats.blas_bytes;
    }
    stats.build_ms += start.elapsed().as_secs_f64() * 1e3;
    Ok(blases)
}

fn compact_blases(
    ctx: &Arc<Context>,
    blases: Vec<AccelStruct>,
    stats: &mut AccelStats,
) -> Result<Vec<AccelStruct>> {
    let n = blases.len() as u32;
    let qi = vk::QueryPoolCreateInfo::default()
        .query_type(vk::QueryType::ACCELERATION_STRUCTURE_COMPACTED_SIZE_KHR)
        .query_count(n);
    // SAFETY: the pool is destroyed below on every path.
    let pool = unsafe { ctx.device.create_query_pool(&qi, None) }.vk("creating a query pool")?;
    let result = (|| {
        let handles: Vec<_> = blases.iter().map(|b| b.raw).collect();
        ctx.submit_and_wait("querying compacted sizes", |cmd| {
            unsafe {
                ctx.device.cmd_reset_query_pool(cmd, pool, 0, n);
                ctx.accel.cmd_write_acceleration_structures_properties(
                    cmd,
                    &handles,
                    vk::QueryType::ACCELERATION_STRUCTURE_COMPACTED_SIZE_KHR,
                    pool,
                    0,
                );
            }
            Ok(())
        })?;
        let mut sizes = vec![0u64; n as usize];
        unsafe {
            ctx.device.get_query_pool_results(
                pool,
                0,
                &mut sizes,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk("reading compacted sizes")?;
        if sizes.contains(&0) {
            // The driver reported no compacted size: keep what was built.
            stats.blas_bytes_compacted = stats.blas_bytes;
            return Ok(blases);
        }
        let mut compacted = Vec::with_capacity(blases.len());
        for &s in &sizes {
            compacted.push(AccelStruct::new(
                ctx,
                vk::AccelerationStructureTypeKHR::BOTTOM_LEVEL,
                s,
            )?);
            stats.blas_bytes_compacted += s;
        }
        ctx.submit_and_wait("compacting BLASes", |cmd| {
            for (src, dst) in blases.iter().zip(&compacted) {
                let ci = vk::CopyAccelerationStructureInfoKHR::default()
                    .src(src.raw)
                    .dst(dst.raw)
                    .mode(vk::CopyAccelerationStructureModeKHR::COMPACT);
                unsafe { ctx.accel.cmd_copy_acceleration_structure(cmd, &ci) };
            }
            build_barrier(ctx, cmd);
            Ok(())
        })?;
        Ok(compacted)
    })();
    unsafe { ctx.device.destroy_query_pool(pool, None) };
    result
}

/// One TLAS instance: a BLAS, a row-major 3x4 object-to-world transform and
/// the custom index the shaders read (the mesh's first geometry-table entry).
#[derive(Debug, Clone, Copy)]
pub struct TlasInstance {
    pub blas_address: u64,
    pub transform: [f32; 12],
    pub custom_index: u32,
}

/// Builds the TLAS over `instances`.
pub fn build_tlas(
    ctx: &Arc<Context>,
    instances: &[TlasInstance],
    stats: &mut AccelStats,
) -> Result<AccelStruct> {
    let start = Instant::now();
    let raw: Vec<vk::AccelerationStructureInstanceKHR> = instances
        .iter()
        .map(|i| vk::AccelerationStructureInstanceKHR {
            transform: vk::TransformMatrixKHR {
                matrix: i.transform,
            },
            instance_custom_index_and_mask: vk::Packed24_8::new(i.custom_index, 0xff),
            // Both faces count: multi-hit reports every crossing, front or back
            // (and mirrored instances flip facing).
            instance_shader_binding_table_record_offset_and_flags: vk::Packed24_8::new(
                0,
                vk::GeometryInstanceFlagsKHR::TRIANGLE_FACING_CULL_DISABLE.as_raw() as u8,
            ),
            acceleration_structure_reference: vk::AccelerationStructureReferenceKHR {
                device_handle: i.blas_address,
            },
        })
        .collect();
    // SAFETY: AccelerationStructureInstanceKHR is a 64-byte repr(C) struct of
    // plain integers and floats, so viewing it as bytes is sound.
    let bytes = unsafe {
        std::slice::from_raw_parts(
            raw.as_ptr() as *const u8,
            raw.len() * std::mem::size_of::<vk::AccelerationStructureInstanceKHR>(),
        )
    };
    let instance_buffer = Buffer::from_slice(
        ctx,
        "TLAS instances",
        bytes,
        vk::BufferUsageFlags::ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_KHR,
    )?;
    let data = vk::AccelerationStructureGeometryInstancesDataKHR::default().data(
        vk::DeviceOrHostAddressConstKHR {
            device_address: instance_buffer.address(),
        },
    );
    let geometry = [vk::AccelerationStructureGeometryKHR::default()
        .geometry_type(vk::GeometryTypeKHR::INSTANCES)
        .geometry(vk::AccelerationStructureGeometryDataKHR { instances: data })];
    let info = vk::AccelerationStructureBuildGeometryInfoKHR::default()
        .ty(vk::AccelerationStructureTypeKHR::TOP_LEVEL)
        .flags(vk::BuildAccelerationStructureFlagsKHR::PREFER_FAST_TRACE)
        .mode(vk::BuildAccelerationStructureModeKHR::BUILD)
        .geometries(&geometry);
    let count = instances.len() as u32;
    let mut sizes = vk::AccelerationStructureBuildSizesInfoKHR::default();
    unsafe {
        ctx.accel.get_acceleration_structure_build_sizes(
            vk::AccelerationStructureBuildTypeKHR::DEVICE,
            &info,
            &[count],
            &mut sizes,
        )
    };
    let tlas = AccelStruct::new(
        ctx,
        vk::AccelerationStructureTypeKHR::TOP_LEVEL,
        sizes.acceleration_structure_size,
    )?;
    let (_scratch, scratch) = scratch_buffer(ctx, sizes.build_scratch_size)?;
    let info = info
        .dst_acceleration_structure(tlas.raw)
        .scratch_data(vk::DeviceOrHostAddressKHR {
            device_address: scratch,
        });
    let range = [vk::AccelerationStructureBuildRangeInfoKHR {
        primitive_count: count,
        ..Default::default()
    }];
    ctx.submit_and_wait("building the TLAS", |cmd| {
        // SAFETY: the instance and scratch buffers live until the wait returns.
        unsafe {
            ctx.accel
                .cmd_build_acceleration_structures(cmd, &[info], &[&range])
        };
        build_barrier(ctx, cmd);
        Ok(())
    })?;
    stats.tlas_bytes = sizes.acceleration_structure_size;
    stats.scratch_bytes = stats.scratch_bytes.max(sizes.build_scratch_size);
    stats.build_ms += start.elapsed().as_secs_f64() * 1e3;
    Ok(tlas)
}
