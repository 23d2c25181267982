//! The device buffers of one query's hits: sized to the query (fixed
//! slots or exact size), within the device's limits, and the push
//! constants that address them.

use super::*;

impl GpuHits {
    /// Allocates the slots and statistics for `rays` under `query` on
    /// `tracer`'s device, checking the device's limits.
    pub fn new(tracer: &Tracer, rays: &GpuRays, query: &Query) -> Result<Self> {
        if query.sort == SortMode::Host {
            return Err(Error::Query(
                "host sorting leaves the device's slots unsorted and merges them on the host \
                 with the host's rays: trace through Tracer::trace, or sort on the device \
                 (progressive or post-pass)"
                    .into(),
            ));
        }
        Self::for_tracer(tracer, rays, query, None, false)
    }

    /// `new`, host sorting included: the tracer's own launches, which read
    /// back with the rays and the scene (`read_merged`). With the host's
    /// copy of the rays, the tiles that miss the scene are skipped where
    /// the tracer and query allow it (`Tracer::live_tiles`). `spill`: the
    /// caller traces the overflowed rays of an every-hit trace again, so
    /// candidates past their slots may go to a spill pool (`spill_pool`).
    pub(super) fn for_tracer(
        tracer: &Tracer,
        rays: &GpuRays,
        query: &Query,
        host_rays: Option<&[crate::Ray]>,
        spill: bool,
    ) -> Result<Self> {
        query.validate()?;
        if query.output == Output::Exact {
            return Err(Error::Query(
                "exact-size output needs a count pass and a readback of its total before the \
                 buffers exist: use Tracer::trace (GpuHits are fixed-capacity)"
                    .into(),
            ));
        }
        let ctx = &tracer.ctx;
        let info = ctx.info();
        if query.backend.uses_ray_query() && !info.ray_query {
            return Err(Error::MissingFeature(format!(
                "ray queries (VK_KHR_ray_query) on {}: the ray query backend is unavailable \
                 here; use the pipeline backend",
                info.name
            )));
        }
        let n = rays.count;
        if n == 0 {
            return Err(Error::Rays("no rays".into()));
        }
        if n as u64 > info.max_ray_dispatch_invocation_count as u64 {
            return Err(Error::Limit(format!(
                "{n} rays in one launch, over maxRayDispatchInvocationCount ({})",
                info.max_ray_dispatch_invocation_count
            )));
        }
        let cap = query.slots_per_ray();
        let slots = n as u64 * cap as u64;
        let hit_bytes = slots * query.record_size();
        let max_buffer = max_buffer_bytes(info);
        if hit_bytes > max_buffer {
            return Err(Error::Limit(format!(
                "{n} rays x {cap} hit slots x {} bytes = {hit_bytes} bytes, over the device's \
                 buffer limit ({max_buffer} bytes); trace fewer rays, or lower the query's max hits or capacity",
                query.record_size()
            )));
        }
        let mut out = Self::allocate(tracer, rays, query, slots, None, host_rays, spill)?;
        // WGSL has no device addresses: its buffers are bound.
        let wgsl = if query.backend == Backend::Wgsl {
            if hit_bytes > info.max_storage_buffer_range as u64 || slots * 4 > u32::MAX as u64 {
                return Err(Error::Limit(format!(
                    "{hit_bytes} bytes of hit slots: the WGSL kernel binds them as one storage \
                     buffer, at most maxStorageBufferRange ({} bytes); use another backend or \
                     fewer rays or slots",
                    info.max_storage_buffer_range
                )));
            }
            let Some(ray_buf) = &rays.buffer else {
                return Err(Error::Query(
                    "the WGSL backend binds its ray buffer: use GpuRays::upload".into(),
                ));
            };
            let params = WgslParams {
                ray_count: n,
                launch_width: rays.launch_width,
                capacity: cap,
                merge_eps: out.push.merge_eps,
                flags: out.push.flags,
                slots: slots as u32,
                pad: [0; 2],
            };
            let params =
                Buffer::upload(ctx, "WGSL params", &[params], vk::BufferUsageFlags::empty())?;
            let set = DescriptorSet::new(
                ctx,
                vk::ShaderStageFlags::COMPUTE,
                tracer
                    .tlas
                    .as_ref()
                    .ok_or_else(|| Error::Internal("the WGSL kernel without a TLAS".into()))?,
                &[
                    &params,
                    ray_buf,
                    &out.hits,
                    &out.stats,
                    &tracer.indices,
                    &tracer.geometry_words,
                    &tracer.instance_table,
                    &tracer.id_table,
                    &tracer.vertices,
                ],
            )?;
            Some((params, set))
        } else {
            None
        };
        out.wgsl = wgsl;
        Ok(out)
    }

    /// Exact-size slots: `total` records laid out by the scanned offsets in
    /// `scan` (ray r owns offsets[r] .. offsets[r + 1]).
    pub(super) fn exact(
        tracer: &Tracer,
        rays: &GpuRays,
        query: &Query,
        scan: ScanBuffers,
        total: u64,
    ) -> Result<Self> {
        Self::allocate(tracer, rays, query, total.max(1), Some(scan), None, false)
    }

    /// The slot and statistics buffers and the push constants addressing
    /// them: `slots` records, laid out by `csr`'s offsets when given, else
    /// `slots_per_ray` per ray; `host_rays` and `spill` as in `for_tracer`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn allocate(
        tracer: &Tracer,
        rays: &GpuRays,
        query: &Query,
        slots: u64,
        csr: Option<ScanBuffers>,
        host_rays: Option<&[crate::Ray]>,
        spill: bool,
    ) -> Result<Self> {
        tracer.check_backend(query.backend)?;
        let ctx = &tracer.ctx;
        let hit_bytes = slots * query.record_size();
        // Kept between launches (`Tracer::set_buffer_reuse`), except the
        // WGSL kernel's, bound whole as storage buffers (a larger kept one
        // could pass maxStorageBufferRange).
        let gpu = |what, bytes| {
            if query.backend == Backend::Wgsl {
                let b = Buffer::new(
                    ctx,
                    what,
                    bytes,
                    vk::BufferUsageFlags::empty(),
                    MemoryLocation::GpuOnly,
                )?;
                return Ok::<_, Error>(Pooled::owned(b));
            }
            tracer
                .buffers
                .take(ctx, what, bytes, MemoryLocation::GpuOnly)
        };
        let hits = gpu("hit slots", hit_bytes)?;
        let stats = gpu(
            "ray stats",
            rays.count as u64 * std::mem::size_of::<RayStats>() as u64,
        )?;
        let mut flags = 0;
        if query.merge {
            flags |= FLAG_MERGE;
        }
        if query.max_hits == MaxHits::All {
            flags |= FLAG_ALL_HITS;
        }
        if csr.is_some() {
            flags |= FLAG_CSR;
        }
        if ctx.info().is_cpu() {
            flags |= FLAG_SPREAD;
        }
        if query.counts_only() {
            flags |= FLAG_COUNTS_ONLY;
        }
        if query.backend == Backend::Compute && tracer.own_bvh.as_ref().is_some_and(|b| b.repeats) {
            flags |= FLAG_REPEATS;
        }
        let mut push = PushConstants {
            rays: rays.address,
            hits: hits.address(),
            stats: stats.address(),
            geoms: tracer.geometry_table.address(),
            instances: tracer.instance_table.address(),
            slots,
            ray_count: rays.count,
            launch_width: rays.launch_width,
            capacity: query.slots_per_ray(),
            merge_eps: query
                .merge_eps
                .unwrap_or_else(|| tracer.default_merge_eps()),
            flags,
            retrace_eps: query
                .retrace_eps
                .unwrap_or_else(|| tracer.default_retrace_eps()),
            offsets: csr.as_ref().map_or(0, |c| c.offsets.address()),
            ids: tracer.id_table.address(),
            bvh_nodes: tracer.own_bvh.as_ref().map_or(0, |b| b.nodes.address()),
            bvh_tris: tracer.own_bvh.as_ref().map_or(0, |b| b.tris.address()),
            bvh_instances: tracer
                .own_bvh
                .as_ref()
                .and_then(|b| b.instances.as_ref())
                .map_or(0, Buffer::address),
            tiles: 0,
            bvh_status: 0,
        };
        // A CPU device's compute kernels share out their tiles
        // (shaders/include/tiles.glsl): a counter for the traversal and one
        // for the tie probe, zeroed where the passes are recorded; after
        // them the tiles to trace, where some are skipped.
        let live = host_rays.and_then(|r| tracer.live_tiles(query, r, rays.launch_width));
        let tiles = (tracer.share_tiles
            && matches!(query.backend, Backend::RayQuery | Backend::Compute))
        .then(|| match &live {
            Some(l) => Buffer::upload(
                ctx,
                "tile counters and live tiles",
                &l.words(),
                vk::BufferUsageFlags::empty(),
            ),
            None => Buffer::new(
                ctx,
                "tile counters",
                8,
                vk::BufferUsageFlags::empty(),
                MemoryLocation::GpuOnly,
            ),
        })
        .transpose()?;
        if live.is_some() {
            push.flags |= FLAG_LIVE_TILES;
        }
        // Host sorting of every hit in fixed slots, where the caller traces
        // the overflowed rays again: a pool for the candidates past their
        // slots, so that only rays that find it full are.
        let spill_entries = if spill
            && query.sort == SortMode::Host
            && query.max_hits == MaxHits::All
            && csr.is_none()
            && query.backend == Backend::Compute
        {
            tracer.spill_entries(rays.count)
        } else {
            0
        };
        let spill_pool = (spill_entries > 0)
            .then(|| {
                let bytes = spill_entries as u64 * spill_entry_bytes(query);
                tracer
                    .buffers
                    .take(ctx, "spill pool", bytes, MemoryLocation::GpuOnly)
            })
            .transpose()?;
        let bvh_status = tracer
            .own_bvh
            .as_ref()
            .filter(|_| query.backend == Backend::Compute)
            .map(|b| {
                let status = BvhStatus {
                    aborted: 0,
                    spilled: 0,
                    max_steps: b.max_steps,
                    spill_entries,
                    spill: spill_pool.as_ref().map_or(0, |p| p.address()),
                };
                Buffer::upload(ctx, "BVH status", &[status], vk::BufferUsageFlags::empty())
            })
            .transpose()?;
        if let Some(b) = &bvh_status {
            push.bvh_status = b.address();
        }
        tracer.slot_meter.add(hit_bytes);
        Ok(Self {
            hits,
            stats,
            query: query.clone(),
            ray_count: rays.count,
            capacity: query.slots_per_ray(),
            slots,
            hit_bytes,
            push,
            wgsl: None,
            generation: tracer.generation,
            keys: tracer.keys.clone(),
            csr,
            tiles,
            live,
            bvh_status,
            spill: spill_pool,
            meter: tracer.slot_meter.clone(),
        })
    }

    /// Device address of the hit slots.
    pub fn hits_address(&self) -> u64 {
        self.hits.address()
    }

    /// Device address of the per-ray statistics (`RayStats`, 40 bytes each).
    pub fn stats_address(&self) -> u64 {
        self.stats.address()
    }

    /// Slots per ray.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// The query these buffers were made for: its `layout` (AoS/SoA),
    /// `barycentrics` (record size 16 or 24 bytes) and `sort` say how to
    /// read the slots (see the type's documentation).
    pub fn query(&self) -> &Query {
        &self.query
    }

    /// Bytes of hit slots (the device memory the hits take).
    pub fn hit_bytes(&self) -> u64 {
        self.hit_bytes
    }

    /// The push constants ([`PUSH_CONSTANT_SIZE`] bytes, `PushConstants` in
    /// [`crate::GLSL_HEADER`]) that let an application's shader including
    /// the header address these hits: ray, hit and statistics addresses, ray
    /// count, capacity, and the id table `caller_ids` maps the driver's
    /// indices with.
    pub fn push_constants(&self) -> [u8; PUSH_CONSTANT_SIZE] {
        let mut out = [0u8; PUSH_CONSTANT_SIZE];
        out.copy_from_slice(bytemuck::bytes_of(&self.push));
        out
    }
}

/// Bytes of one spill pool entry of `query`'s launches: the ray, then its
/// AoS hit record (BvhStatus::spill).
pub(super) fn spill_entry_bytes(query: &Query) -> u64 {
    SPILL_HEADER_SIZE as u64 + query.record_size()
}
