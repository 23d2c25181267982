//! Recording a query's passes (traversal, culling's tie probe, the
//! post-pass sort) into a command buffer, and the pipelines they use,
//! made on first use and cached.

use super::*;

impl Tracer {
    /// Records the passes of `out`'s query (traversal, culling's tie
    /// probe, the post-pass sort) into the caller's command buffer, which
    /// the caller submits. `out` must have been made for `rays`
    /// ([`GpuHits::new`]).
    ///
    /// Synchronisation: the passes are separated by barriers recorded here.
    /// Before this call the caller makes its writes of the rays visible to
    /// ray tracing and compute shader reads; after it, a barrier from
    /// `RAY_TRACING_SHADER | COMPUTE_SHADER` / `SHADER_WRITE` to whatever
    /// reads the hits is recorded here already (shader reads, writes and
    /// transfer reads). The rays, `out` and this tracer must stay alive and
    /// unmodified until the command buffer has finished executing.
    pub fn record(&self, cmd: vk::CommandBuffer, rays: &GpuRays, out: &GpuHits) -> Result<()> {
        self.record_passes(cmd, rays, out, &out.query, None)
    }

    /// [`Tracer::record`] into a command buffer of the library's own,
    /// submitted and waited for: for callers that keep hits on the device
    /// but do not manage command buffers.
    pub fn record_and_wait(&self, rays: &GpuRays, out: &GpuHits) -> Result<()> {
        self.ctx.submit_and_wait("tracing", |cmd| {
            self.record_passes(cmd, rays, out, &out.query, None)
        })
    }

    pub(super) fn record_passes(
        &self,
        cmd: vk::CommandBuffer,
        rays: &GpuRays,
        out: &GpuHits,
        query: &Query,
        ts: Option<&Timestamps>,
    ) -> Result<()> {
        if out.query != *query || out.ray_count != rays.count {
            return Err(Error::Query(format!(
                "these GpuHits were made for {} rays, not these {}",
                out.ray_count, rays.count
            )));
        }
        if out.generation != self.generation {
            return Err(Error::Query(
                "these GpuHits were made before update_transforms: make new ones".into(),
            ));
        }
        let walk = match query.backend {
            Backend::Compute => self.resolve_traversal(query.traversal, rays)?,
            _ => Traversal::Auto,
        };
        let (traversal, probe, sort) = self.passes(query, walk)?;
        // Zero the tile counters and the traversal guard's count (one
        // barrier for both) before the passes use them.
        let (mut push, mut probe_push) = (out.push, out.push);
        if let (Traversal::Wide, Some(b)) = (walk, &self.own_bvh) {
            push.bvh_nodes = b.wide_nodes.address();
            push.bvh_instances = b.wide_instances.as_ref().map_or(0, Buffer::address);
        }
        if let Some(c) = &out.tiles {
            // The two counters only: a list of live tiles may follow.
            c.record_zero_prefix(cmd, 8);
            push.tiles = c.address();
            probe_push.tiles = c.address() + 4;
            probe_push.flags &= !FLAG_LIVE_TILES;
        }
        if let Some(s) = &out.bvh_status {
            // The guard's count and the spill pool's.
            s.record_zero_prefix(cmd, 8);
        }
        if out.tiles.is_some() || out.bvh_status.is_some() {
            shader_barrier(&self.ctx, cmd);
        }
        let (width, height) = (rays.launch_width, rays.count.div_ceil(rays.launch_width));
        let set = out.wgsl.as_ref().map(|w| &w.1);
        let stamp = |i| {
            if let Some(t) = ts {
                t.record(cmd, i)
            }
        };
        if let Some(t) = ts {
            t.record_reset(cmd);
        }
        stamp(0);
        traversal.record(cmd, &push, set, width, height);
        shader_barrier(&self.ctx, cmd);
        stamp(1);
        if let Some(p) = &probe {
            p.record(cmd, &probe_push, set, width, height);
            shader_barrier(&self.ctx, cmd);
        }
        stamp(2);
        if let Some(p) = &sort {
            p.record(cmd, &push);
            shader_barrier(&self.ctx, cmd);
        }
        stamp(3);
        Ok(())
    }

    /// The pipelines of `query`'s passes with the compute kernel `walk`
    /// (`Traversal::Auto` for the driver's backends): the traversal,
    /// culling's tie probe, the post-pass sort.
    #[allow(clippy::type_complexity)]
    fn passes(
        &self,
        query: &Query,
        walk: Traversal,
    ) -> Result<(Arc<Launch>, Option<Arc<Launch>>, Option<Arc<SortPass>>)> {
        let mode = match query.method {
            Method::Cull => GatherMode::Cull,
            _ => GatherMode::Keep,
        };
        let traversal = self.traversal(query, mode, walk)?;
        // After culling, the tie probe revisits the rays it flagged; the
        // compute backend's culling keeps the probe's interval in its own
        // traversal (gather.comp) and flags none.
        let probe = (mode == GatherMode::Cull && query.backend != Backend::Compute)
            .then(|| self.traversal(query, GatherMode::Probe, walk))
            .transpose()?;
        let gathers = matches!(query.method, Method::Gather | Method::Cull);
        let sort = (gathers && query.sort == SortMode::PostPass)
            .then(|| self.sort_pass(query.layout, query.barycentrics))
            .transpose()?;
        Ok((traversal, probe, sort))
    }

    /// Creates the pipelines a trace of `query` uses now, not at its first
    /// trace: to keep driver compilation out of a timed loop, or, through
    /// [`Tracer::with_pipelines`], to hide it behind the own BVH's build.
    /// The compute backend's kernel is the query's traversal; `Auto` picks
    /// by the rays, so resolve it first ([`Tracer::traversal_for`]), or it
    /// is taken as coherent rays' (packets on CPU devices).
    pub fn prepare(&self, query: &Query) -> Result<()> {
        self.check_backend(query.backend)?;
        self.prepare_passes(query)
    }

    /// `prepare` before the own BVH is on the device (no kernel reads it
    /// at creation).
    pub(super) fn prepare_passes(&self, query: &Query) -> Result<()> {
        query.validate()?;
        let walk = match query.backend {
            Backend::Compute => query.traversal.resolve(self.ctx.info(), true)?,
            _ => Traversal::Auto,
        };
        self.passes(query, walk).map(|_| ())
    }

    /// The backend for traces that name none (the X-ray and inside
    /// applications): the pipeline, or the compute backend where the
    /// tracer was built `compute_only` and has no driver BVH.
    pub fn default_backend(&self) -> Backend {
        if self.tlas.is_some() {
            Backend::Pipeline
        } else {
            Backend::Compute
        }
    }

    /// Whether this tracer has the BVH `backend` traverses.
    pub(super) fn check_backend(&self, backend: Backend) -> Result<()> {
        if backend == Backend::Compute && self.own_bvh.is_none() {
            return Err(Error::Query(
                "the compute backend traverses the library's own BVH: build the tracer with \
                 BuildOptions { own_bvh: true, .. }"
                    .into(),
            ));
        }
        if backend != Backend::Compute && self.tlas.is_none() {
            return Err(Error::Query(format!(
                "the {} backend traverses the driver's BVH, which a tracer built with \
                 BuildOptions {{ compute_only: true, .. }} does not have",
                backend.name()
            )));
        }
        Ok(())
    }

    /// The traversal pass for a query, built once and cached.
    pub(super) fn traversal(
        &self,
        q: &Query,
        mode: GatherMode,
        walk: Traversal,
    ) -> Result<Arc<Launch>> {
        let key = (
            q.method,
            mode,
            q.backend,
            q.layout,
            q.sort == SortMode::Progressive,
            q.barycentrics,
            walk,
        );
        let mut m = self.traversals.lock().expect("pipeline cache poisoned");
        if let Some(p) = m.get(&key) {
            return Ok(p.clone());
        }
        let stages = traversal_stages(q, mode, walk, Ballots::of(self.ctx.info()))?;
        let started = std::time::Instant::now();
        let p = Arc::new(Launch::build(&self.ctx, self.tlas.as_ref(), &stages)?);
        self.timed_pipeline(started);
        m.insert(key, p.clone());
        Ok(p)
    }

    /// The compute backend's kernel for these rays on this device (see
    /// [`Traversal::resolve`]): rays the library did not see count as
    /// incoherent.
    pub fn resolve_traversal(&self, t: Traversal, rays: &GpuRays) -> Result<Traversal> {
        let coherent = rays.spread.is_some_and(|s| s.suits_packets(self.scale));
        t.resolve(self.ctx.info(), coherent)
    }

    pub(super) fn sort_pass(&self, layout: HitLayout, bary: bool) -> Result<Arc<SortPass>> {
        let mut m = self.sorts.lock().expect("pipeline cache poisoned");
        if let Some(p) = m.get(&(layout, bary)) {
            return Ok(p.clone());
        }
        let started = std::time::Instant::now();
        let p = Arc::new(SortPass::new(&self.ctx, layout, bary)?);
        self.timed_pipeline(started);
        m.insert((layout, bary), p.clone());
        Ok(p)
    }
}
