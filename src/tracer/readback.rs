//! Hits back to the host: the slots (AoS or SoA) into CSR, each record's
//! key decoded into the caller's ids.

use super::gpu_hits::spill_entry_bytes;
use super::host_sort::HostMerge;
use super::live_tiles::{LiveTiles, DEAD_STATS};
use super::*;
use crate::hits::RAY_OVERFLOWED;

/// One candidate from a launch's spill pool.
#[derive(Clone, Copy)]
struct SpillEntry {
    ray: u32,
    t: f32,
    key: u32,
    bary: [f32; 2],
}

/// A launch's spill pool entries (candidates past their ray's slots,
/// `Tracer::set_spill_pool`) by ray, each ray's in the library's order (t,
/// then key): the order the kernel's lanes claimed entries in varies from
/// run to run, this one does not, so neither do the host sort's moves.
#[derive(Default)]
struct Spill {
    entries: Vec<SpillEntry>,
}

impl Spill {
    fn new(raw: &[u8], q: &Query) -> Self {
        let size = spill_entry_bytes(q) as usize;
        let head = SPILL_HEADER_SIZE as usize;
        let mut entries: Vec<SpillEntry> = raw
            .chunks_exact(size)
            .map(|e| {
                let ray = u32::from_le_bytes([e[0], e[1], e[2], e[3]]);
                let rec = &e[head..];
                let (t, key, bary) = if q.barycentrics {
                    let r: HitRecordBary = bytemuck::pod_read_unaligned(rec);
                    (r.t, r.key, r.bary)
                } else {
                    let r: HitRecord = bytemuck::pod_read_unaligned(rec);
                    (r.t, r.key, [0.0; 2])
                };
                SpillEntry { ray, t, key, bary }
            })
            .collect();
        // Entries equal in all three are one triangle's repeat (the same
        // test of the same data: the same barycentrics too).
        entries.sort_unstable_by(|a, b| {
            (a.ray.cmp(&b.ray))
                .then(a.t.total_cmp(&b.t))
                .then(a.key.cmp(&b.key))
        });
        Self { entries }
    }

    /// Launch ray `ray`'s entries.
    fn of(&self, ray: usize) -> &[SpillEntry] {
        let ray = ray as u32;
        let lo = self.entries.partition_point(|e| e.ray < ray);
        let hi = lo + self.entries[lo..].partition_point(|e| e.ray == ray);
        &self.entries[lo..hi]
    }
}

impl GpuHits {
    /// Copies the hits and statistics back and unpacks them into CSR; call
    /// once the recorded work has finished.
    pub fn read(&self) -> Result<HitList> {
        let mut list = HitList {
            offsets: vec![0],
            ..HitList::default()
        };
        self.read_into(&mut list)?;
        Ok(list)
    }

    /// `read`, appending these rays to `list` (the rays before them, of
    /// launches of the same query): a trace in tiles decodes each straight
    /// into the call's one list, with no copy to join them (14 ms of a
    /// 245 ms Python call on shells at 512x512, in 10 tiles).
    pub fn read_into(&self, list: &mut HitList) -> Result<()> {
        if self.query.sort == SortMode::Host {
            return Err(Error::Query(
                "host sorting merges each ray's candidates with the host's copy of its ray and \
                 the scene: trace through Tracer::trace, or sort on the device"
                    .into(),
            ));
        }
        self.read_merged(list, None)
    }

    /// `read_into`, a host-sorted query's candidates merged by `merge` (the
    /// tracer's own launches, which hold the rays and the scene).
    pub(super) fn read_merged(&self, list: &mut HitList, merge: Option<&HostMerge>) -> Result<()> {
        debug_assert_eq!(merge.is_some(), self.query.sort == SortMode::Host);
        let mut spilled = 0;
        if let Some(s) = &self.bvh_status {
            let status: BvhStatus =
                bytemuck::pod_read_unaligned(&s.read(0, std::mem::size_of::<BvhStatus>() as u64)?);
            if status.aborted > 0 {
                return Err(Error::Traversal(format!(
                    "{} traversals took more than {} steps, the most a correct traversal of \
                     this BVH can take (a kernel or BVH bug); their rays' hits are incomplete",
                    status.aborted, status.max_steps
                )));
            }
            spilled = status.spilled.min(status.spill_entries);
        }
        // The spill pool's entries, by ray (its rays' candidates past
        // their slots).
        let spill = match &self.spill {
            Some(pool) if spilled > 0 => {
                pool.read_with(0, spilled as u64 * spill_entry_bytes(&self.query), |raw| {
                    Spill::new(raw, &self.query)
                })?
            }
            _ => Spill::default(),
        };
        let stats_bytes = self.ray_count as u64 * std::mem::size_of::<RayStats>() as u64;
        let offsets: Option<Vec<u32>> = match &self.csr {
            Some(b) => Some(b.offsets.read_with(
                0,
                4 * (self.ray_count as u64 + 1),
                bytemuck::pod_collect_to_vec,
            )?),
            None => None,
        };
        self.stats.read_with(0, stats_bytes, |stats| {
            self.hits.read_with(0, self.hit_bytes, |raw| {
                unpack_hits(
                    raw,
                    stats,
                    &self.query,
                    self.capacity,
                    self.slots,
                    offsets.as_deref(),
                    &self.keys,
                    merge,
                    self.live.as_ref(),
                    self.spill.is_some().then_some(&spill),
                    list,
                )
            })
        })?
    }
}

/// Rays whose slots the decode fetches ahead of the one it is on (at
/// least 2: the running sums it reads there, at `j + AHEAD - 1` and
/// `j + AHEAD`, are not yet moved by the chunk's base).
const AHEAD: usize = 8;
const _: () = assert!(AHEAD >= 2);

/// Asks the CPU to start loading the cache line of `bytes[at]` (nothing
/// past the end; a hint, never a fault).
#[inline]
fn prefetch(bytes: &[u8], at: usize) {
    if at >= bytes.len() {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the address lies within `bytes`; a prefetch reads nothing
    // into the program and cannot fault.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(bytes.as_ptr().add(at) as *const i8);
    }
}

/// Reads the hit slots (AoS or SoA) into CSR after the rays already in
/// `out`, decoding each record's key into the caller's ids; `csr`: each
/// ray's first slot and slot count in an exact-size buffer, else `cap`
/// slots per ray.
#[allow(clippy::too_many_arguments)]
fn unpack_hits(
    raw: &[u8],
    stats_raw: &[u8],
    q: &Query,
    cap: u32,
    slots: u64,
    csr: Option<&[u32]>,
    keys: &KeyTable,
    merge: Option<&HostMerge>,
    live: Option<&LiveTiles>,
    spill: Option<&Spill>,
    out: &mut HitList,
) {
    let word = |i: u64| {
        let i = i as usize * 4;
        u32::from_le_bytes([raw[i], raw[i + 1], raw[i + 2], raw[i + 3]])
    };
    let size = q.record_size() as usize;
    let room = |ray: usize| match csr {
        Some(o) => (o[ray] as u64, o[ray + 1] - o[ray]),
        None => (ray as u64 * cap as u64, cap),
    };
    // Each ray's hits into its own slice of `out`, in slot order (then,
    // past its slots, its spill pool entries).
    let decode_ray = |ray: usize, out: &mut [std::mem::MaybeUninit<Hit>]| {
        let (first, slots_of_ray) = room(ray);
        let (out, past) = out.split_at_mut(out.len().min(slots_of_ray as usize));
        if let (Some(sp), false) = (spill, past.is_empty()) {
            for (hit, e) in past.iter_mut().zip(sp.of(ray)) {
                let (inst, geom, prim) = keys.decode(e.key);
                hit.write(Hit {
                    t: e.t,
                    prim,
                    geom,
                    inst,
                    bary: e.bary,
                });
            }
        }
        for (k, hit) in out.iter_mut().enumerate() {
            let slot = first + k as u64;
            let at = slot as usize * size;
            let (t, key, bary) = match (q.layout, q.barycentrics) {
                (HitLayout::Aos, false) => {
                    let r: HitRecord = bytemuck::pod_read_unaligned(&raw[at..at + size]);
                    (r.t, r.key, [0.0; 2])
                }
                (HitLayout::Aos, true) => {
                    let r: HitRecordBary = bytemuck::pod_read_unaligned(&raw[at..at + size]);
                    (r.t, r.key, r.bary)
                }
                // One array per field, in src/layout/record.rs order.
                (HitLayout::Soa, bary) => (
                    f32::from_bits(word(slot)),
                    word(slots + slot),
                    if bary {
                        [
                            f32::from_bits(word(2 * slots + 2 * slot)),
                            f32::from_bits(word(2 * slots + 2 * slot + 1)),
                        ]
                    } else {
                        [0.0; 2]
                    },
                ),
            };
            let (inst, geom, prim) = keys.decode(key);
            hit.write(Hit {
                t,
                prim,
                geom,
                inst,
                bary,
            });
        }
    };
    const STATS: usize = std::mem::size_of::<RayStats>();
    let counts_only = q.counts_only();
    let retraced = q.max_hits == MaxHits::All && csr.is_none();
    // Runs of rays per task: small enough that the cores share out a
    // launch whose hits crowd into a few rows (an image's model in its
    // middle): 32,768-ray runs left one core with most of them.
    // Host sorting's merge of a deep ray is about as costly as decoding
    // a hundred shallow ones, so its runs are shorter still: at 8,192 rays
    // one core merged most of m35's heaviest launch at 512x512 alone.
    let chunk: usize = if merge.is_some() { 1 << 10 } else { 1 << 13 };
    use rayon::prelude::*;
    let n_rays = stats_raw.len() / STATS;
    // Chunks of rays on all cores, written straight into their parts of
    // `out`'s buffers (no zeroing, no join copy, page faults shared out):
    // first each chunk's statistics and the running sums of its rays'
    // hits, then (once the chunks' bases are known) its hits, and its sums
    // moved by its base.
    let (ray0, hit0) = (out.stats.len(), out.hits.len() as u64);
    debug_assert_eq!(out.offsets.len(), ray0 + 1);
    out.offsets.resize(ray0 + 1 + n_rays, 0);
    out.stats.reserve(n_rays);
    // The statistics are read once: at 40 bytes a ray they outweigh the
    // hits on scenes with few hits per ray.
    // The rays past their slots too, for the trace again (the list's
    // `overflow_list`), where the rays before them were collected so at
    // the same capacity.
    // With a spill pool a ray may keep more than its slots (the list's
    // capacity is raised to the most any such ray found, below), and only
    // the rays that found the pool full overflow (the kernel's flag).
    let collect = retraced
        && (ray0 == 0
            || (out.overflow_list.is_some()
                && (out.capacity == cap || (spill.is_some() && out.capacity > cap))
                && out.max_hits == Some(q.max_hits)));
    let chunks: Vec<(u64, u64, Vec<usize>, u32)> = out.stats.spare_capacity_mut()[..n_rays]
        .par_chunks_mut(chunk)
        .zip(out.offsets[ray0 + 1..].par_chunks_mut(chunk))
        .enumerate()
        .map(|(k, (ray_stats, sums))| {
            let (mut at, mut past, mut over, mut most) = (0, 0, Vec::new(), 0);
            let mut walk = live.map(|l| l.walk(k * chunk));
            for (j, (s, sum)) in ray_stats.iter_mut().zip(sums.iter_mut()).enumerate() {
                let ray = k * chunk + j;
                // A skipped tile's ray: what the kernel would have written,
                // and nothing read (its words were not written).
                if walk.as_mut().is_some_and(|w| !w.next_traced()) {
                    s.write(DEAD_STATS);
                    *sum = at;
                    continue;
                }
                let mut st: RayStats =
                    bytemuck::pod_read_unaligned(&stats_raw[ray * STATS..(ray + 1) * STATS]);
                if counts_only {
                    // The words the kernel left unwritten (FLAG_COUNTS_ONLY).
                    st = RayStats {
                        count: st.count,
                        found: st.found,
                        flags: st.flags,
                        passes: 1,
                        committed: f32::INFINITY,
                        ..bytemuck::Zeroable::zeroed()
                    };
                }
                let slots_of_ray = room(ray).1;
                // Past its slots a ray's count is its spill entries, and
                // never more than the pool holds for it (so every hit the
                // decode is given room for is written).
                let kept = match spill {
                    Some(sp) if st.count > slots_of_ray => {
                        slots_of_ray + (st.count - slots_of_ray).min(sp.of(ray).len() as u32)
                    }
                    Some(_) => st.count,
                    None => st.count.min(slots_of_ray),
                };
                at += kept as u64;
                // Past its slots `found` bounds what the ray's trace again
                // will add (Tracer::complete): all hits in fixed slots.
                if retraced {
                    past += st.found.saturating_sub(kept) as u64;
                }
                let overflowed = if spill.is_some() {
                    st.flags & RAY_OVERFLOWED != 0
                } else {
                    crate::hits::stats_overflowed(&st, cap)
                };
                if overflowed {
                    if collect {
                        over.push(ray0 + ray);
                    }
                } else if kept > slots_of_ray {
                    most = most.max(st.found);
                }
                s.write(st);
                *sum = at;
            }
            (at, past, over, most)
        })
        .collect();
    let most_spilled = chunks.iter().map(|c| c.3).max().unwrap_or(0);
    let totals: Vec<u64> = chunks.iter().map(|c| c.0).collect();
    let past: u64 = chunks.iter().map(|c| c.1).sum();
    let mut hint = match (collect, ray0) {
        (false, _) => None,
        (true, 0) => Some(Vec::new()),
        (true, _) => out.overflow_list.take(),
    };
    if let Some(h) = hint.as_mut() {
        for (_, _, over, _) in &chunks {
            h.extend_from_slice(over);
        }
    }
    out.overflow_list = hint;
    let total: u64 = totals.iter().sum();
    out.hits.reserve(total as usize);
    // Room for the overflowed rays' hits when they are traced again, so
    // splicing them in moves the hits after them but copies nothing else
    // (the list grown then was a copy of every hit: 0.8 ms of 1.4 on truck
    // at 512x512). A bound, not a need: where it cannot be had, the
    // splice grows the list.
    let _ = out.hits.try_reserve((total + past) as usize);
    let mut parts = Vec::with_capacity(totals.len());
    let mut hits_left = &mut out.hits.spare_capacity_mut()[..total as usize];
    let mut base = hit0;
    for (k, sums) in out.offsets[ray0 + 1..].chunks_mut(chunk).enumerate() {
        let (part, rest) = hits_left.split_at_mut(totals[k] as usize);
        hits_left = rest;
        parts.push((k * chunk, part, sums, base));
        base += totals[k];
    }
    // Host sorting: each chunk's rays merged in its part (the candidates'
    // room), their hits moved down to `kept`; the chunks are then moved
    // together below.
    let stats_parts: Vec<&mut [std::mem::MaybeUninit<RayStats>]> = out.stats.spare_capacity_mut()
        [..n_rays]
        .chunks_mut(chunk)
        .collect();
    let kept: Vec<u64> = parts
        .into_par_iter()
        .zip(stats_parts)
        .map(|((first, part, sums, base), ray_stats)| {
            let mut start = 0;
            let mut kept = 0;
            for j in 0..sums.len() {
                // The slots of a ray AHEAD rays on, fetched while this one is
                // decoded: each ray's slots lie `capacity` records apart, past
                // what the hardware prefetcher follows, so each ray was a wait
                // for memory.
                let next = j + AHEAD;
                if next < sums.len() && sums[next] > sums[next - 1] {
                    let slot = room(first + next).0 as usize;
                    match q.layout {
                        HitLayout::Aos => {
                            let hits = (sums[next] - sums[next - 1]) as usize;
                            prefetch(raw, slot * size);
                            if hits * size > 64 {
                                prefetch(raw, slot * size + 64);
                            }
                        }
                        // t and key, one array each.
                        HitLayout::Soa => {
                            prefetch(raw, 4 * slot);
                            prefetch(raw, 4 * (slots as usize + slot));
                        }
                    }
                }
                let sum = sums[j];
                decode_ray(first + j, &mut part[start as usize..sum as usize]);
                start = sum;
                if merge.is_none() {
                    sums[j] = sum + base;
                }
            }
            let Some(m) = merge else {
                return 0;
            };
            // Merged once the chunk is decoded, not ray by ray as it is: the
            // merge's compares wait on the records' loads, which then could
            // not overlap (2x the host time of a call on m35 at 512x512).
            // SAFETY: decode_ray wrote every element of the chunk's part up to
            // its last sum; Hit is Pod.
            let decoded = start as usize;
            let cands = unsafe {
                &mut *(&mut part[..decoded] as *mut [std::mem::MaybeUninit<Hit>] as *mut [Hit])
            };
            let mut from = 0;
            for j in 0..sums.len() {
                let to = sums[j] as usize;
                // No candidate or one (most rays): nothing to sort or
                // merge, and its statistics stand as the kernel wrote them
                // (host sorting counts no swaps there). A call per ray
                // and a write to its statistics cost 1.6 ms of a 13 ms
                // call of 512x512 rays that all miss m35.
                if to - from <= 1 {
                    if to > from && from != kept as usize {
                        cands[kept as usize] = cands[from];
                    }
                    kept += (to - from) as u64;
                    from = to;
                    sums[j] = kept;
                    continue;
                }
                let (n, moves) = m.merge_ray(&m.rays[first + j], &mut cands[from..to]);
                if from != kept as usize {
                    cands.copy_within(from..from + n, kept as usize);
                }
                let merged = n != to - from || moves != 0;
                from = to;
                kept += n as u64;
                sums[j] = kept;
                if merged {
                    // SAFETY: the statistics pass wrote every ray's.
                    let st = unsafe { ray_stats[j].assume_init_mut() };
                    st.count = n as u32;
                    st.swaps = moves;
                }
            }
            kept
        })
        .collect();
    let total = match merge {
        None => total,
        Some(_) => {
            // Each chunk's hits from its room (its candidates') to just
            // after the chunk before's (down, so in order), its sums moved
            // by where they now start.
            let spare = out.hits.spare_capacity_mut();
            let (mut room, mut to) = (0, 0);
            for (k, sums) in out.offsets[ray0 + 1..].chunks_mut(chunk).enumerate() {
                spare.copy_within(room..room + kept[k] as usize, to);
                for s in sums.iter_mut() {
                    *s += hit0 + to as u64;
                }
                room += totals[k] as usize;
                to += kept[k] as usize;
            }
            to as u64
        }
    };
    // SAFETY: the chunks cover the `n_rays` statistics and the parts the
    // `total` hits after the old lengths exactly, and every element of
    // each was written above (decode_ray writes each slot of the slice it
    // is given).
    unsafe {
        out.hits.set_len(hit0 as usize + total as usize);
        out.stats.set_len(ray0 + n_rays);
    }
    // Exact-size rays overflow only by the RAY_OVERFLOWED flag; rays that
    // kept candidates in the spill pool found at most `most_spilled`.
    out.capacity = if csr.is_some() {
        u32::MAX
    } else if spill.is_some() && ray0 > 0 && out.capacity > cap {
        out.capacity.max(most_spilled)
    } else {
        cap.max(most_spilled)
    };
    out.max_hits = Some(q.max_hits);
}
