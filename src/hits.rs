//! Hits returned to the host: CSR (per-ray offsets into one hit array), plus
//! the per-ray statistics the shaders counted.

use crate::query::MaxHits;
use bytemuck::Zeroable;

/// One hit, in the library's order (t, inst, geom, prim).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Hit {
    pub t: f32,
    /// Triangle index within its geometry, as in the caller's index buffer.
    pub prim: u32,
    /// Geometry index within the instance's mesh (glTF: triangle primitive index).
    pub geom: u32,
    /// The scene's instance index (glTF: node with a mesh, in document order).
    pub inst: u32,
    /// Barycentrics of vertices 1 and 2, when the query asked for them.
    pub bary: [f32; 2],
}

impl Hit {
    /// The library's total order: t, then instance, geometry, primitive.
    pub fn key(&self) -> (f32, u32, u32, u32) {
        (self.t, self.inst, self.geom, self.prim)
    }

    pub fn less(&self, o: &Hit) -> bool {
        let (a, b) = (self.key(), o.key());
        a.0 < b.0 || (a.0 == b.0 && (a.1, a.2, a.3) < (b.1, b.2, b.3))
    }
}

/// Per-ray counters from the shaders and the sort's SIMD counters, and
/// the bits of `RayStats::flags`: generated from src/layout/shared.rs with
/// the shaders' declarations.
pub use crate::layout::{RayStats, SortSimd, RAY_OVERFLOWED, RAY_TIED};

impl SortSimd {
    /// Active lanes / subgroup size over this ray's sort steps, when measured.
    pub fn utilisation(&self) -> Option<f64> {
        (self.groups > 0.0).then(|| self.full as f64 / self.groups as f64)
    }
}

/// The ray of each hit of CSR `offsets` (ray r owns hits `offsets[r]..
/// offsets[r + 1]`): r repeated by its hits, on all cores (numpy's `repeat`
/// of the same took 0.8-0.9 ms of a Python call on truck at 512x512, on
/// one). The offsets must start at 0 and never decrease; at most 2^32 rays.
pub fn ray_ids(offsets: &[u64]) -> crate::Result<Vec<u32>> {
    use crate::Error;
    if offsets.first().is_some_and(|&s| s != 0) {
        return Err(Error::Query(format!(
            "ray offsets must start at 0, not {}",
            offsets[0]
        )));
    }
    if let Some(w) = offsets.windows(2).position(|w| w[1] < w[0]) {
        return Err(Error::Query(format!(
            "ray offsets must not decrease: {} then {} at {w}",
            offsets[w],
            offsets[w + 1]
        )));
    }
    if offsets.len() > 1 << 32 {
        return Err(Error::Limit(format!(
            "{} rays: ray ids are 32-bit",
            offsets.len() - 1
        )));
    }
    let total = offsets.last().map_or(0, |&s| s);
    let no_room = || Error::Limit(format!("{total} hits: no room for their ray ids"));
    let n = usize::try_from(total).map_err(|_| no_room())?;
    let mut ids = Vec::new();
    ids.try_reserve_exact(n).map_err(|_| no_room())?;
    ids.resize(n, 0u32);
    use rayon::prelude::*;
    const RUN: usize = 1 << 14;
    ids.par_chunks_mut(RUN).enumerate().for_each(|(c, out)| {
        let first = (c * RUN) as u64;
        // The ray holding this run's first hit: the last that starts at
        // or before it (empty rays before it start there too).
        let mut r = offsets.partition_point(|&s| s <= first) - 1;
        for (k, id) in out.iter_mut().enumerate() {
            while offsets[r + 1] <= first + k as u64 {
                r += 1;
            }
            *id = r as u32;
        }
    });
    Ok(ids)
}

/// Rays' statistics per task in the passes over all of them.
const STATS_RUN: usize = 1 << 13;

/// Whether a ray with statistics `s` had more crossings than `capacity`
/// slots (an all-hit trace; N-limited ones never overflow).
pub(crate) fn stats_overflowed(s: &RayStats, capacity: u32) -> bool {
    s.found > capacity || s.flags & RAY_OVERFLOWED != 0
}

/// The hits of every ray, in CSR form.
#[derive(Debug, Clone, Default)]
pub struct HitList {
    /// `offsets[i]..offsets[i + 1]` are ray i's hits; `len() + 1` entries.
    pub offsets: Vec<u64>,
    pub hits: Vec<Hit>,
    pub stats: Vec<RayStats>,
    /// Slots per ray the trace had (with a spill pool, raised to the
    /// most candidates a ray kept past its slots there:
    /// `Tracer::set_spill_pool`), so a ray that found more overflowed.
    pub capacity: u32,
    pub max_hits: Option<MaxHits>,
    /// [`overflowed_indices`](Self::overflowed_indices) as a readback of
    /// an all-hit trace found them in its pass over the statistics, so the
    /// tracer's second trace of those rays needs no scan of every ray's 40
    /// bytes of statistics again (0.5-0.6 ms of a 60 ms call on m35 at
    /// 512x512); that trace takes it. None where not collected; appending,
    /// selecting and splicing drop it.
    pub overflow_list: Option<Vec<usize>>,
}

impl HitList {
    /// Number of rays.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Ray i's hits, in ray order (unless traced unsorted).
    pub fn ray(&self, i: usize) -> &[Hit] {
        &self.hits[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }

    /// Whether ray i had more crossings than its capacity in an all-hit trace.
    pub fn overflowed(&self, i: usize) -> bool {
        self.max_hits == Some(MaxHits::All) && stats_overflowed(&self.stats[i], self.capacity)
    }

    pub fn overflowed_rays(&self) -> usize {
        self.overflowed_indices().len()
    }

    /// The rays that [`overflowed`](Self::overflowed), ascending: on all
    /// cores, in runs of statistics (a parallel filter over ray indices
    /// split the work ray by ray: 0.8 ms on truck's 262,144 rays at
    /// 512x512 where runs take 0.2).
    pub fn overflowed_indices(&self) -> Vec<usize> {
        if self.max_hits != Some(MaxHits::All) {
            return Vec::new();
        }
        use rayon::prelude::*;
        let cap = self.capacity;
        self.stats[..self.len()]
            .par_chunks(STATS_RUN)
            .enumerate()
            .flat_map_iter(|(k, run)| {
                run.iter()
                    .enumerate()
                    .filter(move |(_, s)| stats_overflowed(s, cap))
                    .map(move |(j, _)| k * STATS_RUN + j)
            })
            .collect()
    }

    /// [`overflowed`](Self::overflowed) for every ray, on all cores.
    pub fn overflowed_flags(&self) -> Vec<bool> {
        if self.max_hits != Some(MaxHits::All) {
            return vec![false; self.len()];
        }
        use rayon::prelude::*;
        let cap = self.capacity;
        self.stats[..self.len()]
            .par_iter()
            .with_min_len(STATS_RUN)
            .map(|s| stats_overflowed(s, cap))
            .collect()
    }

    /// The rays at `indices`, in that order (reference checks on a sample).
    pub fn select(&self, indices: &[usize]) -> Self {
        let mut offsets = Vec::with_capacity(indices.len() + 1);
        offsets.push(0u64);
        let mut hits = Vec::new();
        let mut stats = Vec::with_capacity(indices.len());
        for &i in indices {
            hits.extend_from_slice(self.ray(i));
            offsets.push(hits.len() as u64);
            stats.push(self.stats[i]);
        }
        Self {
            offsets,
            hits,
            stats,
            capacity: self.capacity,
            max_hits: self.max_hits,
            overflow_list: None,
        }
    }

    /// Appends the rays of `other` (a later tile of the same trace).
    pub fn append(&mut self, other: HitList) {
        self.overflow_list = None;
        let base = self.hits.len() as u64;
        self.offsets
            .extend(other.offsets.iter().skip(1).map(|o| o + base));
        self.hits.extend(other.hits);
        self.stats.extend(other.stats);
    }

    /// `self` (an all-hit list) with the rays at `over` (ascending indices)
    /// taking their hits and statistics from `redo` (its k-th ray for
    /// `over[k]`). The buffers are kept and the redone rays' hits moved in
    /// place where none has fewer than before; otherwise a new list.
    pub(crate) fn spliced(mut self, redo: &HitList, over: &[usize], capacity: u32) -> Self {
        debug_assert_eq!(redo.len(), over.len());
        self.overflow_list = None;
        self.capacity = capacity;
        self.max_hits = Some(MaxHits::All);
        let grows = over
            .iter()
            .enumerate()
            .all(|(k, &r)| redo.ray(k).len() >= self.ray(r).len());
        if grows {
            self.splice_in_place(redo, over);
            self
        } else {
            self.splice_copied(redo, over)
        }
    }

    /// `spliced`'s work where every redone ray has at least the hits it
    /// had: the hits after each redone ray move up (back to front), then
    /// the offsets shift.
    fn splice_in_place(&mut self, redo: &HitList, over: &[usize]) {
        let Some(&first) = over.first() else {
            return;
        };
        let old_len = self.hits.len();
        let extra: usize = over
            .iter()
            .enumerate()
            .map(|(k, &r)| redo.ray(k).len() - self.ray(r).len())
            .sum();
        self.hits.resize(old_len + extra, Hit::zeroed());
        let (mut src_end, mut dst_end) = (old_len, old_len + extra);
        for (k, &r) in over.iter().enumerate().rev() {
            // The rays after r (up to the next redone one) as they are.
            let after = self.offsets[r + 1] as usize;
            let n = src_end - after;
            self.hits.copy_within(after..src_end, dst_end - n);
            dst_end -= n;
            let new = redo.ray(k);
            dst_end -= new.len();
            self.hits[dst_end..dst_end + new.len()].copy_from_slice(new);
            src_end = self.offsets[r] as usize;
            self.stats[r] = redo.stats[k];
        }
        debug_assert_eq!(src_end, dst_end);
        let (mut delta, mut k) = (0u64, 0);
        let mut start = self.offsets[first];
        for i in first..self.len() {
            let end = self.offsets[i + 1];
            if over.get(k) == Some(&i) {
                delta += redo.ray(k).len() as u64 - (end - start);
                k += 1;
            }
            self.offsets[i + 1] = end + delta;
            start = end;
        }
    }

    /// `spliced`'s work in general: a new list, the runs of rays between
    /// redone ones copied whole.
    fn splice_copied(&self, redo: &HitList, over: &[usize]) -> Self {
        let mut out = HitList {
            offsets: Vec::with_capacity(self.offsets.len()),
            hits: Vec::with_capacity(self.hits.len() + redo.hits.len()),
            stats: self.stats.clone(),
            capacity: self.capacity,
            max_hits: self.max_hits,
            overflow_list: None,
        };
        out.offsets.push(0);
        let mut r = 0;
        for (k, stop) in over.iter().copied().chain([self.len()]).enumerate() {
            let (a, b) = (self.offsets[r], self.offsets[stop]);
            let at = out.hits.len() as u64;
            out.offsets
                .extend(self.offsets[r + 1..=stop].iter().map(|&o| o - a + at));
            out.hits
                .extend_from_slice(&self.hits[a as usize..b as usize]);
            if stop < self.len() {
                out.hits.extend_from_slice(redo.ray(k));
                out.stats[stop] = redo.stats[k];
                out.offsets.push(out.hits.len() as u64);
            }
            r = stop + 1;
        }
        out
    }

    /// Builds a list from per-ray hit vectors (tests and tools).
    pub fn from_rays(rays: Vec<Vec<Hit>>, capacity: u32, max_hits: Option<MaxHits>) -> Self {
        let mut offsets = vec![0u64];
        let mut hits = Vec::new();
        let mut stats = Vec::new();
        for r in rays {
            stats.push(RayStats {
                count: r.len() as u32,
                found: r.len() as u32,
                swaps: 0,
                candidates: r.len() as u32,
                flags: 0,
                passes: 1,
                committed: f32::INFINITY,
                simd: SortSimd::default(),
            });
            hits.extend(r);
            offsets.push(hits.len() as u64);
        }
        Self {
            offsets,
            hits,
            stats,
            capacity,
            max_hits,
            overflow_list: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hit(ray: usize, k: usize, redone: bool) -> Hit {
        Hit {
            t: k as f32,
            prim: ray as u32,
            geom: redone as u32,
            inst: 0,
            bary: [0.0; 2],
        }
    }

    /// Rays with `counts[r]` hits each, as one list.
    fn list(first: usize, counts: &[usize], redone: bool) -> HitList {
        HitList::from_rays(
            counts
                .iter()
                .enumerate()
                .map(|(i, &n)| (0..n).map(|k| hit(first + i, k, redone)).collect())
                .collect(),
            4,
            Some(MaxHits::All),
        )
    }

    /// Three parts of 3, 0 and 4 rays; rays 0, 2, 3 and 6 redone with
    /// `redo_counts` hits (the first, a part's last, the next part's first
    /// and the very last ray), checked ray by ray.
    fn check_splice(redo_counts: [usize; 4]) {
        let counts = [2, 0, 4, 1, 3, 0, 4];
        let parts = vec![
            list(0, &counts[0..3], false),
            list(3, &[], false),
            list(3, &counts[3..7], false),
        ];
        let over = [0, 2, 3, 6];
        let redo = HitList::from_rays(
            over.iter()
                .zip(redo_counts)
                .map(|(&r, n)| (0..n).map(|k| hit(r, k, true)).collect())
                .collect(),
            16,
            Some(MaxHits::All),
        );
        // Tiles arrive in one list (GpuHits::read_into), as appended here.
        let mut joined = HitList {
            offsets: vec![0],
            ..HitList::default()
        };
        for p in parts {
            joined.append(p);
        }
        let got = joined.spliced(&redo, &over, 16);
        assert_eq!(got.len(), counts.len());
        assert_eq!(got.capacity, 16);
        for (r, &n) in counts.iter().enumerate() {
            let want: Vec<Hit> = match over.iter().position(|&o| o == r) {
                Some(k) => (0..redo_counts[k]).map(|j| hit(r, j, true)).collect(),
                None => (0..n).map(|j| hit(r, j, false)).collect(),
            };
            assert_eq!(got.ray(r), &want[..], "ray {r}");
            assert_eq!(got.stats[r].count as usize, want.len(), "ray {r} stats");
        }
        assert_eq!(got.offsets.last().copied(), Some(got.hits.len() as u64));
    }

    #[test]
    fn splicing_into_reserved_room_keeps_the_list_s_buffer() {
        // The readback reserves the redone rays' room (their `found`), so
        // the splice moves hits within the list and copies it nowhere.
        let mut one = list(0, &[2, 1, 3], false);
        one.hits.reserve_exact(5);
        let at = one.hits.as_ptr();
        let redo = HitList::from_rays(vec![(0..6).map(|k| hit(1, k, true)).collect()], 16, None);
        let got = one.spliced(&redo, &[1], 16);
        assert_eq!(got.hits.as_ptr(), at, "the splice grew the list by a copy");
        assert_eq!(got.ray(0), &[hit(0, 0, false), hit(0, 1, false)][..]);
        assert_eq!(
            got.ray(1),
            &(0..6).map(|k| hit(1, k, true)).collect::<Vec<_>>()[..]
        );
        assert_eq!(
            got.ray(2),
            &(0..3).map(|k| hit(2, k, false)).collect::<Vec<_>>()[..]
        );
    }

    #[test]
    fn spliced_parts_equal_the_rays_joined_one_by_one() {
        // Every redone ray with at least its hits (moved in place), then
        // one with fewer (a new list).
        check_splice([5, 7, 1, 9]);
        check_splice([5, 2, 0, 9]);
    }

    #[test]
    fn one_part_with_nothing_redone_is_returned_as_it_is() {
        let one = list(0, &[3, 0, 2], false);
        let got = one.clone().spliced(&HitList::default(), &[], 8);
        assert_eq!(got.hits, one.hits);
        assert_eq!(got.offsets, one.offsets);
        assert_eq!(got.capacity, 8);
        let mut two = one.clone();
        two.append(one.clone());
        let two = two.spliced(&HitList::default(), &[], 8);
        assert_eq!(two.len(), 6);
        assert_eq!(two.ray(5), one.ray(2));
    }

    /// The parallel scans find the rays `overflowed` names, ray by ray, in
    /// a list of several runs: past the capacity by `found`, by the flag,
    /// and neither; none in an N-limited list.
    #[test]
    fn overflow_scans_agree_with_the_per_ray_test() {
        let n = 3 * STATS_RUN + 17;
        let mut l = list(0, &vec![1; n], false);
        let mut want = Vec::new();
        for i in (0..n).step_by(977) {
            if i % 2 == 0 {
                l.stats[i].found = l.capacity + 1;
            } else {
                l.stats[i].flags |= RAY_OVERFLOWED;
            }
            want.push(i);
        }
        // At the capacity is not past it.
        l.stats[5].found = l.capacity;
        let flags = l.overflowed_flags();
        assert_eq!(l.overflowed_indices(), want);
        assert_eq!(flags.len(), n);
        assert!((0..n).all(|i| flags[i] == l.overflowed(i)));
        assert_eq!(l.overflowed_rays(), want.len());
        l.max_hits = Some(MaxHits::N(4));
        assert!(l.overflowed_indices().is_empty());
        assert_eq!(l.overflowed_flags(), vec![false; n]);
    }

    /// Each hit's ray, with empty rays first, between and last, across
    /// the parallel runs' boundaries; bad offsets are refused.
    #[test]
    fn ray_ids_repeat_each_ray_by_its_hits() {
        let counts = [0u64, 3, 0, 0, 20_000, 1, 0, 17_000, 0];
        let mut offsets = vec![0u64];
        for c in counts {
            offsets.push(offsets.last().unwrap() + c);
        }
        let want: Vec<u32> = counts
            .iter()
            .enumerate()
            .flat_map(|(r, &c)| std::iter::repeat_n(r as u32, c as usize))
            .collect();
        assert_eq!(ray_ids(&offsets).unwrap(), want);
        assert_eq!(ray_ids(&[0]).unwrap(), Vec::<u32>::new());
        assert_eq!(ray_ids(&[]).unwrap(), Vec::<u32>::new());
        assert!(ray_ids(&[1, 2]).is_err());
        assert!(ray_ids(&[0, 2, 1]).is_err());
        assert!(ray_ids(&[0, u64::MAX]).is_err());
    }
}
