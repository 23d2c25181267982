//! How a trace is run: rays in tiles that fit the memory budget, timed
//! frames, and exact-size output (count, scan, then gather into the
//! scanned slots).

use super::host_sort::HostMerge;
use super::*;

impl Tracer {
    /// Traces `rays` and reads every ray's hits back.
    pub fn trace(&self, rays: &Rays, query: &Query) -> Result<HitList> {
        Ok(self.trace_frames(rays, query, 0, 1)?.0)
    }

    /// Every hit of every ray, however many a ray has (`query.max_hits` must
    /// be `All`): one trace at the query's capacity, then the rays that
    /// overflowed it traced again with room for all of theirs (their
    /// `RayStats::found`, which never undercounts), spliced back in ray
    /// order. One traversal serves every ray that fits; the others take
    /// two. Returns the hits and how many rays needed the second trace.
    pub fn trace_complete(&self, rays: &Rays, query: &Query) -> Result<(HitList, usize)> {
        if query.max_hits != MaxHits::All {
            return Err(Error::Query(
                "trace_complete is for all hits (MaxHits::All); N-limited queries never overflow"
                    .into(),
            ));
        }
        let query = &Query {
            traversal: self.traversal_for(rays, query)?,
            ..query.clone()
        };
        let hits = self.trace(rays, query)?;
        let (hits, redone, _) = self.complete(&rays.rays, hits, query)?;
        Ok((hits, redone))
    }

    /// `hits` (of `rays`, traced at `query`'s capacity) with the rays that
    /// overflowed it traced again with room for all of theirs, spliced
    /// back in ray order; how many those were, and the second trace's
    /// times.
    fn complete(
        &self,
        rays: &[crate::Ray],
        mut hits: HitList,
        query: &Query,
    ) -> Result<(HitList, usize, PassTimes)> {
        // As the readback found them, else a pass over every ray's
        // 40-byte statistics (on all cores).
        let over = match hits.overflow_list.take() {
            Some(over) => over,
            None => hits.overflowed_indices(),
        };
        debug_assert_eq!(over, hits.overflowed_indices());
        if over.is_empty() {
            let capacity = hits.capacity;
            let mut out = HitList::spliced(hits, &HitList::default(), &[], capacity);
            out.overflow_list = Some(Vec::new());
            return Ok((out, 0, PassTimes::default()));
        }
        let most = over.iter().map(|&i| hits.stats[i].found).max().unwrap_or(0);
        let again = Query {
            capacity: most.max(query.capacity).next_power_of_two(),
            ..query.clone()
        };
        // Eight of them (neighbours in ray order) to a row, so a packet's
        // 4x2 block is eight of them: as one row (a ray list's launch)
        // every packet had a row without rays (m35 512x512, 759 rays:
        // 7.0 -> 6.4 ms). Past 2^22 rays a list's rows (grid limits).
        let n = over.len() as u32;
        let subset = Rays {
            rays: over.iter().map(|&i| rays[i]).collect(),
            image: (n <= 1 << 22).then(|| (8, n.div_ceil(8))),
        };
        let (redo, times) = self.trace_frames(&subset, &again, 0, 1)?;
        let mut redo_times = PassTimes::default();
        for t in &times {
            redo_times.add(t);
        }
        // Host sorting counts candidates, and how many a ray meets depends
        // on the rays it shares a packet with (a packet tests the leaves
        // any of its rays enters, so a split triangle's other references
        // too): a ray can overflow even the second trace's slots. Those
        // go again, each time with more slots than they found.
        let (redo, capacity) = if query.sort == SortMode::Host {
            let (r, _, t) = self.complete(&subset.rays, redo, &again)?;
            redo_times.add(&t);
            let capacity = r.capacity;
            (r, capacity)
        } else {
            (redo, again.capacity)
        };
        // Rays kept whole in a spill pool may have found more than the
        // rays traced again (the list's capacity already covers them).
        let capacity = capacity.max(hits.capacity);
        let mut out = HitList::spliced(hits, &redo, &over, capacity);
        // The others fit the first trace's slots, so fit these too.
        out.overflow_list = redo
            .overflow_list
            .as_ref()
            .map(|l| l.iter().map(|&k| over[k]).collect());
        Ok((out, over.len(), redo_times))
    }

    /// The compute kernel a trace of `rays` runs (packets for camera rays
    /// on a CPU device; `query.traversal` where it is not `Auto` or the
    /// backend is not compute). Traces of a subset of them (a sample, the
    /// overflowed rays, a warm-up) given it use the same kernel, so one
    /// pipeline, not two.
    pub fn traversal_for(&self, rays: &Rays, query: &Query) -> Result<Traversal> {
        pick_traversal(self.ctx.info(), self.scale, rays, query)
    }

    /// `traversal_for` before the tracer of `scene` exists: to name the
    /// kernel whose pipeline [`Tracer::with_pipelines`] makes during the
    /// build.
    pub fn traversal_for_scene(
        ctx: &Context,
        scene: &Scene,
        rays: &Rays,
        query: &Query,
    ) -> Result<Traversal> {
        pick_traversal(ctx.info(), scene.scale(), rays, query)
    }

    /// `trace_tiles` with `trace_complete`'s guarantee: every hit of every
    /// ray, tile by tile in ray order, each tile's overflowed rays traced
    /// again before `each` gets it (with the tile's first ray, its hits and
    /// how many of its rays took the second trace, and the GPU times of
    /// both traces).
    pub fn trace_tiles_complete(
        &self,
        rays: &Rays,
        query: &Query,
        each: impl FnMut(usize, HitList, usize, &PassTimes) -> Result<()>,
    ) -> Result<()> {
        self.trace_tiles_complete_sized(rays, query, usize::MAX, each)
    }

    /// `trace_tiles_complete` in launches of at most `tile_rays` rays (and
    /// within the memory budget): [`HitSample::tile_rays`] sizes them so
    /// that the hit slots on the device stay near the bytes of the hits.
    pub fn trace_tiles_complete_sized(
        &self,
        rays: &Rays,
        query: &Query,
        tile_rays: usize,
        mut each: impl FnMut(usize, HitList, usize, &PassTimes) -> Result<()>,
    ) -> Result<()> {
        query.validate()?;
        rays.validate()?;
        let query = &self.complete_query(rays, query)?;
        self.tiles_timed(rays, query, tile_rays, true, None, |start, hits, times| {
            let n = hits.len();
            let (hits, redone, again) = self.complete(&rays.rays[start..start + n], hits, query)?;
            let mut t = *times;
            t.add(&again);
            each(start, hits, redone, &t)
        })
    }

    /// `query` with its kernel chosen for `rays`, for the traces that
    /// complete every ray's hits (all hits only).
    fn complete_query(&self, rays: &Rays, query: &Query) -> Result<Query> {
        if query.max_hits != MaxHits::All {
            return Err(Error::Query(
                "trace_tiles_complete is for all hits (MaxHits::All)".into(),
            ));
        }
        Ok(Query {
            traversal: self.traversal_for(rays, query)?,
            ..query.clone()
        })
    }

    /// Every hit without a cap, as `multihit trace --max-hits all` does by
    /// default: per-ray slots from `sample_for_trace`, in launches
    /// that `HitSample::tile_rays` sizes to the hits, then
    /// `trace_tiles_complete`. Returns the hits, the query with the
    /// capacity the sample chose, how many rays were traced again, and the
    /// GPU times of the traces after the sample.
    pub fn trace_uncapped(
        &self,
        rays: &Rays,
        query: &Query,
    ) -> Result<(HitList, Query, usize, PassTimes)> {
        // Checked once, before the sample (whose error would name a ray by
        // its index in the sample).
        query.validate()?;
        rays.validate()?;
        // One kernel for the sample and the trace, chosen once.
        let query = &Query {
            traversal: self.traversal_for(rays, query)?,
            ..query.clone()
        };
        let sample = self.sample_for_trace(rays, query)?;
        let q = Query {
            capacity: sample.capacity,
            sort: match query.sort {
                SortMode::Host if !sample.host_sort_pays() => SortMode::Progressive,
                s => s,
            },
            ..query.clone()
        };
        // The hits the launches will keep, with a margin for the sample's
        // error, reserved once: growing the list tile by tile copied it
        // at each doubling (only a sampled set has a mean to go by).
        let expect = if rays.len() > UNSAMPLED_RAYS {
            (sample.mean * rays.len() as f64 * 1.05).ceil() as usize
        } else {
            0
        };
        let (all, redone, gpu) = self.joined(rays, &q, sample.tile_rays(rays.len()), expect)?;
        Ok((all, q, redone, gpu))
    }

    /// `trace_tiles_complete_sized` with the tiles joined into one list;
    /// how many rays were traced again, and the GPU times of every trace.
    /// The overflowed rays of all the tiles are traced again together at
    /// the end: one launch, not one per tile (on lavapipe each launch
    /// costs 0.3-0.4 ms however few its rays).
    pub fn trace_tiles_complete_joined(
        &self,
        rays: &Rays,
        query: &Query,
        tile_rays: usize,
    ) -> Result<(HitList, usize, PassTimes)> {
        query.validate()?;
        rays.validate()?;
        self.joined(rays, query, tile_rays, 0)
    }

    /// `trace_tiles_complete_joined` of rays and a query already validated
    /// (each check is a pass over the rays); `expect_hits`: room for the
    /// hits reserved up front (0: none).
    fn joined(
        &self,
        rays: &Rays,
        query: &Query,
        tile_rays: usize,
        expect_hits: usize,
    ) -> Result<(HitList, usize, PassTimes)> {
        let query = &self.complete_query(rays, query)?;
        // Every tile read straight into one list (no copy to join them),
        // its per-ray buffers sized once.
        let mut all = empty_list(query);
        all.offsets.reserve_exact(rays.len());
        all.stats.reserve_exact(rays.len());
        // An estimate: where it cannot be had, the tiles grow the list.
        let _ = all.hits.try_reserve_exact(expect_hits);
        let mut gpu = PassTimes::default();
        self.tiles_timed(rays, query, tile_rays, true, Some(&mut all), |_, _, t| {
            gpu.add(t);
            Ok(())
        })?;
        let (all, redone, again) = self.complete(&rays.rays, all, query)?;
        gpu.add(&again);
        Ok((all, redone, gpu))
    }

    /// The capacity at which one traversal serves all but about `1 - share`
    /// of `rays`' all-hit query: the `share` quantile of the hits found by a
    /// sample of the rays (a sixteenth of them, at most 4096; at least 1
    /// slot), taken as evenly spaced blocks of neighbours (`sample_blocks`):
    /// 8x8 pixel tiles of an image, laid side by side, or runs of 64 rays,
    /// so the sample is as coherent as the whole set and its packets as
    /// cheap (single rays spread over an image made packets diverge: 24 ms
    /// of a 290 ms call on shells at 512x512). Memory follows the scene's
    /// depth, not a fixed guess. Up to 4096 rays no sample is taken (it
    /// would cost a trace of its own): the query's capacity is returned.
    pub fn sample_capacity(&self, rays: &Rays, query: &Query, share: f64) -> Result<u32> {
        Ok(self.sample_hits(rays, query, share)?.capacity)
    }

    /// `sample_capacity`'s sample, with the mean hits per ray it found (no
    /// sample up to 4096 rays: the query's capacity, and a mean of that).
    pub fn sample_hits(&self, rays: &Rays, query: &Query, share: f64) -> Result<HitSample> {
        self.sample_with(rays, query, |found, _| quantile(found, share))
    }

    /// The sample every-hit traces take (`trace_uncapped`, `multihit
    /// trace`): the 99.5 % quantile's capacity raised towards the most
    /// hits a sampled ray found, to at most twice the quantile
    /// (`headroom_capacity`). The rays past a launch's capacity are
    /// traced again, and they are the deepest, so each costs many times an
    /// average ray: on m35 at 512x512 the 759 rays past 22 slots took 7 ms
    /// of GPU again (of 55); the 38 slots this gives leave one.
    ///
    /// Where the trace will sort on the host (the query's sort, where
    /// `HitSample::host_sort_pays`) and so spill (`set_spill_pool`), the
    /// candidates past a ray's slots cost only their pool entries: the
    /// 99.5 % quantile alone, with no headroom (m35 at 512x512 30 slots
    /// instead of 45, 4 launches instead of 6: warm calls 0.9-1.0x the
    /// time, havoc 0.94x).
    pub fn sample_for_trace(&self, rays: &Rays, query: &Query) -> Result<HitSample> {
        self.sample_with(rays, query, |found, spills| {
            if spills {
                quantile(found, 0.995)
            } else {
                headroom_capacity(found, 0.995, 2.0)
            }
        })
    }

    /// A sample's `HitSample`, its capacity chosen by `pick` from the
    /// sorted hits its rays found and whether the trace will spill (host
    /// sorting that pays, with a spill pool: every candidate is kept).
    fn sample_with(
        &self,
        rays: &Rays,
        query: &Query,
        pick: impl FnOnce(&[u32], bool) -> u32,
    ) -> Result<HitSample> {
        if query.max_hits != MaxHits::All {
            return Err(Error::Query(
                "sample_capacity is for all hits (MaxHits::All)".into(),
            ));
        }
        if rays.len() <= UNSAMPLED_RAYS {
            return Ok(HitSample {
                capacity: query.capacity,
                mean: query.capacity as f64,
                min_tile: self.min_tile_rays(query.capacity, query),
                in_flight: self.in_flight(),
                disorder: None,
            });
        }
        let sample = sample_blocks(rays, (rays.len() / 16).min(4096));
        // Counts only, at the query's capacity: below it `found` is exact
        // (merged), past it an upper bound. A few MB for 4096 rays.
        let probe = Query {
            barycentrics: false,
            traversal: self.traversal_for(rays, query)?,
            ..query.clone()
        };
        let hits = self.trace(&sample, &probe)?;
        let moves: u64 = hits.stats.iter().map(|s| s.swaps as u64).sum();
        let mut found: Vec<u32> = hits.stats.iter().map(|s| s.found).collect();
        found.sort_unstable();
        let all: u64 = found.iter().map(|&f| f as u64).sum();
        let disorder = (query.sort == SortMode::Host).then(|| moves as f64 / all.max(1) as f64);
        let spills = disorder.is_some_and(|d| d >= HOST_SORT_DISORDER)
            && self.spill_entries(rays.len().min(u32::MAX as usize) as u32) > 0;
        let capacity = pick(&found, spills).clamp(1, crate::query::MAX_SLOTS_PER_RAY);
        // Past the capacity `found` overcounts; those rays are traced
        // again at their own size, so count them at the capacity (with a
        // spill pool, the slots and the pool keep every candidate).
        let kept: u64 = if spills {
            all
        } else {
            found.iter().map(|&f| f.min(capacity) as u64).sum()
        };
        Ok(HitSample {
            capacity,
            mean: kept as f64 / found.len().max(1) as f64,
            min_tile: self.min_tile_rays(capacity, query),
            in_flight: self.in_flight(),
            disorder,
        })
    }

    /// Fewest rays per launch `HitSample::tile_rays` gives, for rays of
    /// `capacity` slots under `query`: a GPU needs tens of thousands of
    /// rays in flight. A CPU device's cores are busy with far fewer, but
    /// each launch still costs its setup, submit, wait and readback: there
    /// launches hold up to 65536 rays while their slots stay within
    /// `LAUNCH_FLOOR_BYTES`, and never fewer than 8192 rays. A warm
    /// Python call on m35 at 512x512 (16 slots a ray): 14 launches of
    /// 18,880 rays 104 ms, 4 of 65,536 rays 95 ms.
    fn min_tile_rays(&self, capacity: u32, query: &Query) -> usize {
        if !self.ctx.info().is_cpu() {
            return 65536;
        }
        let per_ray = (capacity.max(1) as u64 * query.record_size()).max(1);
        ((LAUNCH_FLOOR_BYTES / per_ray) as usize).clamp(8192, 65536)
    }

    /// Launches in flight at once in a trace of several (`set_overlap`).
    fn in_flight(&self) -> usize {
        if self.overlap {
            2
        } else {
            1
        }
    }

    /// Traces `warmup + frames` times, timing each of the last `frames` with
    /// GPU timestamps, and reads the last result back.
    pub fn trace_frames(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        query.validate()?;
        rays.validate()?;
        if query.backend.uses_ray_query() && !self.ctx.info().ray_query {
            return Err(Error::MissingFeature(format!(
                "ray queries (VK_KHR_ray_query) on {}: the ray query backend is unavailable \
                 here; use the pipeline backend",
                self.ctx.info().name
            )));
        }
        self.run(rays, query, warmup, frames)
    }

    /// The rays in tiles that fit the memory budget (one tile when they
    /// fit), traced one after the other and appended: the same hits as one
    /// launch, since every ray is traced on its own.
    pub(super) fn run(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        if self.tile_rays(rays, query)? >= rays.len() {
            return self.run_tile(rays.span(), query, warmup, frames);
        }
        let mut all = empty_list(query);
        let mut times: Vec<PassTimes> = Vec::new();
        let into = Some(&mut all);
        self.run_tiles(
            rays,
            query,
            warmup,
            frames,
            usize::MAX,
            false,
            into,
            |_, _, t| {
                if times.is_empty() {
                    times = t;
                } else {
                    for (a, b) in times.iter_mut().zip(&t) {
                        a.trace_ms += b.trace_ms;
                        a.probe_ms += b.probe_ms;
                        a.sort_ms += b.sort_ms;
                        a.readback_ms += b.readback_ms;
                        a.count_ms += b.count_ms;
                    }
                }
                Ok(())
            },
        )?;
        Ok((all, times))
    }

    /// Traces `rays` tile by tile (as many rays as fit the memory budget;
    /// one tile when all do) and hands each tile's hits to `each` with the
    /// index of its first ray, so a caller can stream results larger than
    /// host memory.
    pub fn trace_tiles(
        &self,
        rays: &Rays,
        query: &Query,
        mut each: impl FnMut(usize, HitList) -> Result<()>,
    ) -> Result<()> {
        query.validate()?;
        rays.validate()?;
        self.run_tiles(
            rays,
            query,
            0,
            1,
            usize::MAX,
            false,
            None,
            |start, hits, _| each(start, hits),
        )
    }

    /// `trace_tiles`, each tile with its GPU times (and readback).
    pub fn trace_tiles_timed(
        &self,
        rays: &Rays,
        query: &Query,
        each: impl FnMut(usize, HitList, &PassTimes) -> Result<()>,
    ) -> Result<()> {
        query.validate()?;
        rays.validate()?;
        self.tiles_timed(rays, query, usize::MAX, false, None, each)
    }

    /// `trace_tiles_timed` of rays and a query already validated, in
    /// launches of at most `most` rays; with `into`, each tile's hits are
    /// appended there and `each` gets an empty list.
    /// `spill`: the caller traces overflowed rays again (`run_tiles`).
    fn tiles_timed(
        &self,
        rays: &Rays,
        query: &Query,
        most: usize,
        spill: bool,
        into: Option<&mut HitList>,
        mut each: impl FnMut(usize, HitList, &PassTimes) -> Result<()>,
    ) -> Result<()> {
        self.run_tiles(rays, query, 0, 1, most, spill, into, |start, hits, t| {
            let mut sum = PassTimes::default();
            for x in &t {
                sum.add(x);
            }
            each(start, hits, &sum)
        })
    }

    /// `spill`: the caller traces the overflowed rays of an every-hit
    /// trace again, so its launches may spill (`Tracer::set_spill_pool`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run_tiles(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
        most: usize,
        spill: bool,
        mut into: Option<&mut HitList>,
        mut each: impl FnMut(usize, HitList, Vec<PassTimes>) -> Result<()>,
    ) -> Result<()> {
        let budget = self.tile_rays(rays, query)?.max(1);
        let tile = if most < budget {
            whole_rows(rays, most).min(budget)
        } else {
            budget
        };
        let part = |start: usize| rays.tile(start, (start + tile).min(rays.len()));
        if self.overlap
            && tile < rays.len()
            && warmup == 0
            && frames <= 1
            && query.output == Output::Fixed
        {
            // One launch runs while the host reads back, decodes and hands
            // on the one before (two in flight at most): the same launches
            // and hits in the same order, so the same output.
            let mut pending: Option<(usize, InFlight)> = None;
            for start in (0..rays.len()).step_by(tile) {
                let next = self.launch(part(start), query, spill)?;
                if let Some((s, f)) = pending.take() {
                    let (hits, t) = read_tile(&mut into, query, |l| self.finish_into(f, l))?;
                    each(s, hits, t)?;
                }
                pending = Some((start, next));
            }
            if let Some((s, f)) = pending {
                let (hits, t) = read_tile(&mut into, query, |l| self.finish_into(f, l))?;
                each(s, hits, t)?;
            }
            return Ok(());
        }
        for start in (0..rays.len()).step_by(tile) {
            let (hits, t) = read_tile(&mut into, query, |l| {
                self.run_tile_into(part(start), query, warmup, frames, spill, l)
            })?;
            each(start, hits, t)?;
        }
        Ok(())
    }

    /// Rays per launch: all of them if their hit slots fit the memory
    /// budget and the device's buffer limits, else as many as fit (whole
    /// image rows for camera rays).
    pub(super) fn tile_rays(&self, rays: &Rays, query: &Query) -> Result<usize> {
        let info = self.ctx.info();
        let per_ray = query.slots_per_ray() as u64 * query.record_size();
        let mut limit = max_buffer_bytes(info);
        if query.backend == Backend::Wgsl {
            limit = limit.min(info.max_storage_buffer_range as u64);
        }
        let budget = self.memory_budget.min(limit);
        if per_ray > budget {
            return Err(Error::Limit(format!(
                "one ray's {} hit slots take {per_ray} bytes, over the memory budget of {budget} \
                 bytes per launch; lower the query's max hits or capacity, or raise it \
                 (Tracer::set_memory_budget)",
                query.slots_per_ray()
            )));
        }
        let fit = (budget / per_ray) as usize;
        let fit = fit
            .min(info.max_ray_dispatch_invocation_count as usize)
            .max(1);
        Ok(whole_rows(rays, fit))
    }

    /// Hit-slot bytes one launch may use; larger traces are split into ray
    /// tiles (default 1 GiB, never more than the device's buffer limits).
    pub fn set_memory_budget(&mut self, bytes: u64) {
        self.memory_budget = bytes.max(1);
    }

    /// One launch: the GPU work and the readback.
    pub(super) fn run_tile(
        &self,
        rays: RaySpan,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        let mut list = empty_list(query);
        let times = self.run_tile_into(rays, query, warmup, frames, false, &mut list)?;
        Ok((list, times))
    }

    /// `run_tile`, its hits appended to `list`.
    fn run_tile_into(
        &self,
        rays: RaySpan,
        query: &Query,
        warmup: u32,
        frames: u32,
        spill: bool,
        list: &mut HitList,
    ) -> Result<Vec<PassTimes>> {
        if rays.is_empty() {
            return Ok(vec![]);
        }
        // Validated by the public entry points; the spread only where the
        // kernel is still to be chosen by it.
        let gpu_rays = GpuRays::upload_validated(&self.ctx, rays, needs_spread(query))?;
        if query.output == Output::Exact {
            return self.run_exact(&gpu_rays, query, warmup, frames, list);
        }
        let out = GpuHits::for_tracer(self, &gpu_rays, query, Some(rays.rays), spill)?;
        let timestamps = Timestamps::new(&self.ctx, 4)?;
        let mut times = Vec::new();
        for frame in 0..warmup + frames.max(1) {
            let timed = frame >= warmup;
            times.extend(self.timed_frame(&gpu_rays, &out, query, &timestamps, timed, 0.0)?);
        }
        let started = std::time::Instant::now();
        self.read_launch(&out, rays, list)?;
        if let Some(last) = times.last_mut() {
            last.readback_ms = started.elapsed().as_secs_f64() * 1e3;
        }
        Ok(times)
    }

    /// Exact-size output: a count pass (the gather with one slot per ray,
    /// counting candidates), the GPU scan of min(count, N) into offsets,
    /// one allocation of their total, then the gather straight into each
    /// ray's slice (and the post-pass sort in place). Counting and scanning
    /// are timed as `count_ms`.
    pub(super) fn run_exact(
        &self,
        rays: &GpuRays,
        query: &Query,
        warmup: u32,
        frames: u32,
        list: &mut HitList,
    ) -> Result<Vec<PassTimes>> {
        let count_q = Query {
            method: Method::Gather,
            sort: SortMode::None,
            max_hits: MaxHits::All,
            capacity: 1,
            output: Output::Fixed,
            ..query.clone()
        };
        let counts = GpuHits::new(self, rays, &count_q)?;
        let scan = self.scan_pass()?;
        let bufs = ScanPass::buffers(&self.ctx, rays.count)?;
        let clamp = match query.max_hits {
            MaxHits::N(n) => n,
            MaxHits::All => u32::MAX,
        };
        let count_ts = Timestamps::new(&self.ctx, 2)?;
        let count_frame = |bufs: &ScanBuffers| -> Result<f64> {
            self.ctx.submit_and_wait("counting hits", |cmd| {
                count_ts.record_reset(cmd);
                count_ts.record(cmd, 0);
                self.record_passes(cmd, rays, &counts, &count_q, None)?;
                scan.record(
                    cmd,
                    &self.ctx,
                    counts.stats_address(),
                    rays.count,
                    clamp,
                    bufs,
                );
                count_ts.record(cmd, 1);
                Ok(())
            })?;
            Ok(if self.ctx.info().timestamps {
                let t = count_ts.read_ns()?;
                (t[1] - t[0]) * 1e-6
            } else {
                0.0
            })
        };
        let first_count = count_frame(&bufs)?;
        let total = u32::from_le_bytes(
            bufs.offsets.read(4 * rays.count as u64, 4)?[..4]
                .try_into()
                .expect("4 bytes"),
        ) as u64;
        let out = GpuHits::exact(self, rays, query, bufs, total)?;
        let timestamps = Timestamps::new(&self.ctx, 4)?;
        let mut times = Vec::new();
        for frame in 0..warmup + frames.max(1) {
            // Later frames count again (into the same offsets: the same
            // rays give the same counts), so each frame pays for both passes.
            let count_ms = if frame == 0 {
                first_count
            } else {
                count_frame(out.csr.as_ref().expect("exact output has offsets"))?
            };
            let timed = frame >= warmup;
            times.extend(self.timed_frame(rays, &out, query, &timestamps, timed, count_ms)?);
        }
        let started = std::time::Instant::now();
        out.read_into(list)?;
        if let Some(last) = times.last_mut() {
            last.readback_ms = started.elapsed().as_secs_f64() * 1e3;
        }
        Ok(times)
    }

    /// Uploads `rays` and submits their fixed-capacity trace without
    /// waiting for it.
    fn launch<'a>(&'a self, rays: RaySpan<'a>, query: &Query, spill: bool) -> Result<InFlight<'a>> {
        // Validated by the public entry points; the spread only where the
        // kernel is still to be chosen by it.
        let gpu_rays = GpuRays::upload_validated(&self.ctx, rays, needs_spread(query))?;
        let out = GpuHits::for_tracer(self, &gpu_rays, query, Some(rays.rays), spill)?;
        let timestamps = Timestamps::new(&self.ctx, 4)?;
        let ((), submitted) = self.ctx.submit("tracing", |cmd| {
            self.record_passes(cmd, &gpu_rays, &out, query, Some(&timestamps))
        })?;
        Ok(InFlight {
            submitted,
            _rays: gpu_rays,
            rays,
            out,
            timestamps,
        })
    }

    /// Reads launch `out` of `rays` into `list`; a host-sorted query's
    /// candidates merged with the rays and the scene.
    fn read_launch(&self, out: &GpuHits, rays: RaySpan, list: &mut HitList) -> Result<()> {
        if out.query.sort != SortMode::Host {
            return out.read_merged(list, None);
        }
        let scene = &self
            .own_bvh
            .as_ref()
            .ok_or_else(|| Error::Internal("host sorting without the own BVH".into()))?
            .scene;
        let merge = HostMerge {
            rays: rays.rays,
            scene,
            merge: out.push.flags & FLAG_MERGE != 0,
            repeats: out.push.flags & FLAG_REPEATS != 0,
            eps: out.push.merge_eps,
        };
        out.read_merged(list, Some(&merge))
    }

    /// Waits for a launch and reads its hits (appended to `list`) and GPU
    /// times back.
    fn finish_into(&self, f: InFlight, list: &mut HitList) -> Result<Vec<PassTimes>> {
        let InFlight {
            submitted,
            _rays,
            rays,
            out,
            timestamps,
        } = f;
        submitted.wait()?;
        let mut times = Vec::new();
        if self.ctx.info().timestamps {
            times.push(pass_times(&timestamps.read_ns()?, 0.0));
        }
        let started = std::time::Instant::now();
        self.read_launch(&out, rays, list)?;
        if let Some(last) = times.last_mut() {
            last.readback_ms = started.elapsed().as_secs_f64() * 1e3;
        }
        Ok(times)
    }

    /// Traces one frame of `out`'s passes and, when `timed` (not a warm-up)
    /// and the device has timestamps, reads their GPU times; `count_ms` is
    /// the frame's exact-output count pass, timed apart.
    pub(super) fn timed_frame(
        &self,
        rays: &GpuRays,
        out: &GpuHits,
        query: &Query,
        timestamps: &Timestamps,
        timed: bool,
        count_ms: f64,
    ) -> Result<Option<PassTimes>> {
        self.ctx.submit_and_wait("tracing", |cmd| {
            self.record_passes(cmd, rays, out, query, Some(timestamps))
        })?;
        if !(timed && self.ctx.info().timestamps) {
            return Ok(None);
        }
        Ok(Some(pass_times(&timestamps.read_ns()?, count_ms)))
    }

    pub(super) fn scan_pass(&self) -> Result<Arc<ScanPass>> {
        let mut m = self.scan.lock().expect("pipeline cache poisoned");
        if let Some(p) = m.as_ref() {
            return Ok(p.clone());
        }
        let started = std::time::Instant::now();
        let p = Arc::new(ScanPass::new(&self.ctx)?);
        self.timed_pipeline(started);
        *m = Some(p.clone());
        Ok(p)
    }
}

/// A tile's hits read by `read`: into `into` (then an empty list is
/// returned with the times), or into a list of its own.
fn read_tile(
    into: &mut Option<&mut HitList>,
    query: &Query,
    read: impl FnOnce(&mut HitList) -> Result<Vec<PassTimes>>,
) -> Result<(HitList, Vec<PassTimes>)> {
    match into.as_deref_mut() {
        Some(list) => Ok((HitList::default(), read(list)?)),
        None => {
            let mut list = empty_list(query);
            let times = read(&mut list)?;
            Ok((list, times))
        }
    }
}

/// Ray sets up to this size are traced at the query's capacity without a
/// capacity sample (which would cost a trace of its own).
const UNSAMPLED_RAYS: usize = 4096;

/// A list of no rays for `query`'s hits.
fn empty_list(query: &Query) -> HitList {
    HitList {
        offsets: vec![0],
        capacity: query.slots_per_ray(),
        max_hits: Some(query.max_hits),
        ..Default::default()
    }
}

/// `Tracer::traversal_for` on a device, for a scene of this scale.
fn pick_traversal(
    info: &crate::vk::DeviceInfo,
    scale: f64,
    rays: &Rays,
    query: &Query,
) -> Result<Traversal> {
    if query.backend != Backend::Compute || query.traversal != Traversal::Auto {
        return Ok(query.traversal);
    }
    let width = launch_width(rays.len(), rays.image.map(|i| i.0));
    let coherent = rays.packet_spread(width).suits_packets(scale);
    query.traversal.resolve(info, coherent)
}

/// Whether recording `query` picks its kernel by the rays' packet spread.
fn needs_spread(query: &Query) -> bool {
    query.backend == Backend::Compute && query.traversal == Traversal::Auto
}

/// The passes' GPU times from a frame's four timestamps (ns).
fn pass_times(t: &[f64], count_ms: f64) -> PassTimes {
    PassTimes {
        trace_ms: (t[1] - t[0]) * 1e-6,
        probe_ms: (t[2] - t[1]) * 1e-6,
        sort_ms: (t[3] - t[2]) * 1e-6,
        readback_ms: 0.0,
        count_ms,
    }
}

/// The `share` quantile of the ascending `found` (at least 1; 1 when
/// empty).
fn quantile(found: &[u32], share: f64) -> u32 {
    if found.is_empty() {
        return 1;
    }
    let k =
        ((found.len() as f64 * share.clamp(0.0, 1.0)).ceil() as usize).clamp(1, found.len()) - 1;
    found[k].max(1)
}

/// The `share` quantile of the ascending `found`, raised to their largest
/// where that is at most `stretch` times the quantile, else to `stretch`
/// times it: slots for the deep rays a sample shows, within a bound on the
/// memory they add.
pub(crate) fn headroom_capacity(found: &[u32], share: f64, stretch: f64) -> u32 {
    let q = quantile(found, share);
    let most = found.last().copied().unwrap_or(1);
    let bound = (q as f64 * stretch.max(1.0)).floor() as u32;
    most.min(bound).max(q)
}

/// A launch submitted and not yet read back (`Tracer::launch`). The
/// submission is the first field, so an unfinished launch waits for the
/// device before its buffers go.
struct InFlight<'a> {
    submitted: Submitted<'a>,
    _rays: GpuRays,
    /// The host's copy, for host sorting.
    rays: RaySpan<'a>,
    out: GpuHits,
    timestamps: Timestamps,
}

/// What a capacity sample found (`Tracer::sample_hits`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HitSample {
    /// Slots per ray that serve the sample's share of rays in one trace.
    pub capacity: u32,
    /// Hits per ray the first trace keeps (each ray's found, at most the
    /// capacity): what its slots will hold on average.
    pub mean: f64,
    /// Fewest rays per launch on this device (`tile_rays`).
    pub min_tile: usize,
    /// Launches the tracer keeps in flight at once (`Tracer::set_overlap`).
    pub in_flight: usize,
    /// A host-sorted sample's records moved by the host's sort per
    /// candidate (`RayStats::swaps` over `found`): how far from near to
    /// far traversal met them. `None` for other sorts, or rays too few to
    /// sample.
    pub disorder: Option<f64>,
}

/// The least [`HitSample::disorder`] at which host sorting pays, from
/// the built-in scenes at 512x512 (lavapipe, 2 cores; Python's warm
/// `list_intersections`): shells 0.13 (host sorting 15 % slower: its
/// nested spheres are met near to far), soup 0.36 (5 % faster), the CAD
/// models 0.54-1.68 (faster), sheets and grid 0.
pub const HOST_SORT_DISORDER: f64 = 0.25;

impl HitSample {
    /// Whether host sorting is the faster for the sampled rays: where
    /// their candidates arrive near to far the device's insertion takes
    /// its cheap path and the host's merge is the cost.
    pub fn host_sort_pays(&self) -> bool {
        self.disorder.map_or(true, |d| d >= HOST_SORT_DISORDER)
    }
    /// Rays per launch so that the hit slots of the launches in flight
    /// (capacity each) take about the bytes of all `rays`' hits (the
    /// sample's mean each), and never fewer than `min_tile` rays. On m35
    /// at 1024x1024 on lavapipe (1.15 hits a ray, 22 slots, one launch at a
    /// time): 16 launches and 12 MiB of slots instead of one and 176 MiB.
    pub fn tile_rays(&self, rays: usize) -> usize {
        let slots = self.capacity.max(1) as f64 * self.in_flight.max(1) as f64;
        let fit = (self.mean * rays as f64 / slots).ceil() as usize;
        fit.max(self.min_tile).min(rays.max(1))
    }
}

/// Hit-slot bytes a launch on a CPU device may take before its rays are
/// fewer than 65536 (`Tracer::min_tile_rays`): beside the 72 bytes of ray
/// and statistics each of those rays already takes, 32 MiB of slots is
/// the scale of the call's own buffers, not a fixed worst-case guess.
const LAUNCH_FLOOR_BYTES: u64 = 32 << 20;

/// At most `fit` of `rays` per launch, rounded down to whole image rows
/// for camera rays (so launches keep the 2D shape); all of them if they fit.
fn whole_rows(rays: &Rays, fit: usize) -> usize {
    if fit >= rays.len() {
        return rays.len();
    }
    match rays.image {
        Some((w, _)) if (w as usize) <= fit && w <= LAUNCH_WIDTH => fit / w as usize * w as usize,
        _ => fit.max(1),
    }
}

/// About `want` rays of `rays` in evenly spaced blocks of 64 neighbours:
/// whole 8x8 tiles of a camera image (a `8k x 8` image of k tiles, so the
/// kernels' tiles and packets are the original ones), else runs of 64
/// consecutive rays (as coherent as the caller's order). At least one block.
pub(crate) fn sample_blocks(rays: &Rays, want: usize) -> Rays {
    let blocks = want.div_ceil(64).max(1);
    if let Some((w, h)) = rays.image {
        let (tx, ty) = ((w / 8) as usize, (h / 8) as usize);
        if tx * ty >= blocks {
            // A kx x ky grid of tiles over the image, each at its cell's centre.
            let kx = ((blocks as f64 * tx as f64 / ty as f64).sqrt().ceil() as usize).clamp(1, tx);
            let ky = blocks.div_ceil(kx).min(ty);
            let tiles: Vec<usize> = (0..ky)
                .flat_map(|j| (0..kx).map(move |i| (i, j)))
                .map(|(i, j)| ((2 * j + 1) * ty / (2 * ky)) * tx + (2 * i + 1) * tx / (2 * kx))
                .collect();
            let mut out = Vec::with_capacity(tiles.len() * 64);
            for y in 0..8 {
                for &t in &tiles {
                    let (x0, y0) = ((t % tx) * 8, (t / tx) * 8 + y);
                    let row = y0 * w as usize + x0;
                    out.extend_from_slice(&rays.rays[row..row + 8]);
                }
            }
            return Rays {
                rays: out,
                image: Some((8 * tiles.len() as u32, 8)),
            };
        }
    }
    let runs = rays.len().div_ceil(64);
    let step = (runs / blocks).max(1);
    let rays_out = (0..runs)
        .step_by(step)
        .take(blocks)
        .flat_map(|r| {
            rays.rays[r * 64..(r * 64 + 64).min(rays.len())]
                .iter()
                .copied()
        })
        .collect();
    Rays {
        rays: rays_out,
        image: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headroom_reaches_the_deepest_sampled_ray_within_its_bound() {
        // 200 rays: the 99.5 % quantile is the 199th.
        let mut found: Vec<u32> = (0..200).map(|i| i / 10).collect();
        assert_eq!(quantile(&found, 0.995), 19);
        assert_eq!(headroom_capacity(&found, 0.995, 2.0), 19);
        found[199] = 30;
        assert_eq!(headroom_capacity(&found, 0.995, 2.0), 30);
        found[199] = 500;
        assert_eq!(headroom_capacity(&found, 0.995, 2.0), 38);
        assert_eq!(headroom_capacity(&found, 0.995, 1.0), 19);
        assert_eq!(headroom_capacity(&[], 0.995, 2.0), 1);
        assert_eq!(headroom_capacity(&[0, 0], 0.995, 2.0), 1);
    }

    /// Rays numbered by their index (origin x), in a w x h image or none.
    fn numbered(w: u32, h: u32, image: bool) -> Rays {
        Rays {
            rays: (0..w * h)
                .map(|i| crate::rays::Ray::new([i as f32, 0.0, 0.0], [0.0, 0.0, 1.0]))
                .collect(),
            image: image.then_some((w, h)),
        }
    }

    #[test]
    fn samples_are_whole_tiles_spread_over_the_image() {
        let rays = numbered(64, 48, true);
        let s = sample_blocks(&rays, 6 * 64);
        let (w, h) = s.image.unwrap();
        assert_eq!(h, 8);
        let tiles = (w / 8) as usize;
        assert!(tiles >= 6, "{tiles} tiles");
        let mut seen = std::collections::HashSet::new();
        for t in 0..tiles {
            // Each sample tile is one 8x8 tile of the image, row by row.
            let first = s.rays[t * 8].origin[0] as u32;
            let (x0, y0) = (first % 64, first / 64);
            assert!(x0 % 8 == 0 && y0 % 8 == 0, "tile {t} starts at {x0},{y0}");
            assert!(seen.insert(first), "tile {t} twice");
            for y in 0..8 {
                for x in 0..8 {
                    let got = s.rays[y * w as usize + t * 8 + x].origin[0] as u32;
                    assert_eq!(got, (y0 + y as u32) * 64 + x0 + x as u32);
                }
            }
        }
        // Spread in both directions, not one column or row.
        let xs: std::collections::HashSet<u32> = seen.iter().map(|f| f % 64).collect();
        let ys: std::collections::HashSet<u32> = seen.iter().map(|f| f / 64).collect();
        assert!(xs.len() > 1 && ys.len() > 1, "{seen:?}");
    }

    #[test]
    fn samples_of_ray_lists_are_runs_of_neighbours() {
        let rays = numbered(1000, 1, false);
        let s = sample_blocks(&rays, 200);
        assert!(s.image.is_none() && s.rays.len() >= 192 && s.rays.len() <= 256);
        for run in s.rays.chunks(64) {
            let first = run[0].origin[0] as usize;
            assert_eq!(first % 64, 0);
            for (k, r) in run.iter().enumerate() {
                assert_eq!(r.origin[0] as usize, first + k);
            }
        }
        // An image too small for whole tiles falls back to runs.
        assert!(sample_blocks(&numbered(4, 4, true), 64).image.is_none());
    }
}
