//! Binned surface-area-heuristic helpers shared by the own BVH's builders
//! (`bvh`: f64 object splits, f32 spatial splits) and the build order
//! handed to the driver (`scene::order`): box areas, the binned sweep, the
//! best object split, a stable partition.

use glam::{DVec3, Vec3A};

pub(crate) const BINS: usize = 16;

pub(crate) fn area(lo: DVec3, hi: DVec3) -> f64 {
    let e = (hi - lo).max(DVec3::ZERO);
    e.x * e.y + e.y * e.z + e.z * e.x
}

/// The boxes the binned builds work on: f64 (`DVec3`) or SIMD f32
/// (`Vec3A`, the spatial-split build's references); costs are f64 either
/// way, so huge f32 extents do not overflow them.
pub(crate) trait BinBox: Copy {
    /// An empty box (lo above hi), the start of every union.
    const EMPTY: (Self, Self);
    fn union(a: (Self, Self), lo: Self, hi: Self) -> (Self, Self);
    fn intersect(a: (Self, Self), b: (Self, Self)) -> (Self, Self);
    fn half_area(lo: Self, hi: Self) -> f64;
    fn is_empty(b: (Self, Self)) -> bool;
    fn lane(self, axis: usize) -> f64;
    /// Each axis's bin of `c` for bins of `1 / k` from `lo` (k = 0 where an
    /// axis has no extent): what a partition by bin must recompute alike.
    fn bins(c: Self, lo: Self, k: Self) -> [usize; 3];
    /// `BINS / (hi - lo)` per axis, 0 where an axis has no extent.
    fn bin_scale(lo: Self, hi: Self) -> Self;
}

impl BinBox for DVec3 {
    const EMPTY: (Self, Self) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
    fn union(a: (Self, Self), lo: Self, hi: Self) -> (Self, Self) {
        (a.0.min(lo), a.1.max(hi))
    }
    fn intersect(a: (Self, Self), b: (Self, Self)) -> (Self, Self) {
        (a.0.max(b.0), a.1.min(b.1))
    }
    fn half_area(lo: Self, hi: Self) -> f64 {
        area(lo, hi)
    }
    fn is_empty(b: (Self, Self)) -> bool {
        b.0.x > b.1.x
    }
    fn lane(self, axis: usize) -> f64 {
        self[axis]
    }
    fn bins(c: Self, lo: Self, k: Self) -> [usize; 3] {
        let b = (c - lo) * k;
        [b.x, b.y, b.z].map(|x| (x as usize).min(BINS - 1))
    }
    fn bin_scale(lo: Self, hi: Self) -> Self {
        let e = hi - lo;
        DVec3::select(e.cmpgt(DVec3::ZERO), BINS as f64 / e, DVec3::ZERO)
    }
}

impl BinBox for Vec3A {
    const EMPTY: (Self, Self) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
    fn union(a: (Self, Self), lo: Self, hi: Self) -> (Self, Self) {
        (a.0.min(lo), a.1.max(hi))
    }
    fn intersect(a: (Self, Self), b: (Self, Self)) -> (Self, Self) {
        (a.0.max(b.0), a.1.min(b.1))
    }
    fn half_area(lo: Self, hi: Self) -> f64 {
        let e = (hi - lo).max(Vec3A::ZERO).as_dvec3();
        e.x * e.y + e.y * e.z + e.z * e.x
    }
    fn is_empty(b: (Self, Self)) -> bool {
        b.0.x > b.1.x
    }
    fn lane(self, axis: usize) -> f64 {
        self[axis] as f64
    }
    fn bins(c: Self, lo: Self, k: Self) -> [usize; 3] {
        // Saturating float-to-int: NaN (0 x inf) and negatives go to 0.
        let b = ((c - lo) * k)
            .as_uvec3()
            .min(glam::UVec3::splat(BINS as u32 - 1));
        [b.x as usize, b.y as usize, b.z as usize]
    }
    fn bin_scale(lo: Self, hi: Self) -> Self {
        let e = hi - lo;
        Vec3A::select(e.cmpgt(Vec3A::ZERO), BINS as f32 / e, Vec3A::ZERO)
    }
}

/// The best plane of a binned sweep: bins `0..=i` left (counted by
/// `enter`), the rest right (counted by `exit`): (cost, i, left box,
/// right box). Empty bins are skipped: a plane beside one costs what the
/// plane before it does, and the first of equal costs wins.
#[allow(clippy::type_complexity)]
pub(crate) fn sweep<B: BinBox>(
    enter: &[usize; BINS],
    exit: &[usize; BINS],
    bins: &[(B, B); BINS],
) -> Option<(f64, usize, (B, B), (B, B))> {
    let mut right = [(0f64, B::EMPTY); BINS];
    let (mut acc, mut c) = (B::EMPTY, 0);
    for b in (1..BINS).rev() {
        if B::is_empty(bins[b]) && exit[b] == 0 {
            right[b] = if b + 1 < BINS {
                right[b + 1]
            } else {
                (-1.0, acc)
            };
            continue;
        }
        acc = B::union(acc, bins[b].0, bins[b].1);
        c += exit[b];
        right[b] = (
            if c > 0 {
                B::half_area(acc.0, acc.1) * c as f64
            } else {
                -1.0
            },
            acc,
        );
    }
    let (mut acc, mut c) = (B::EMPTY, 0);
    let mut best: Option<(f64, usize, (B, B), (B, B))> = None;
    for b in 0..BINS - 1 {
        if B::is_empty(bins[b]) && enter[b] == 0 {
            continue;
        }
        acc = B::union(acc, bins[b].0, bins[b].1);
        c += enter[b];
        let (rc, r) = right[b + 1];
        if c == 0 || rc < 0.0 {
            continue;
        }
        let cost = B::half_area(acc.0, acc.1) * c as f64 + rc;
        if best.as_ref().map_or(true, |x| cost < x.0) {
            best = Some((cost, b, acc, r));
        }
    }
    best
}

/// Puts the primitives whose centroid on `axis` is below `pos` first,
/// keeping their order (stable); returns how many.
pub(crate) fn partition(order: &mut [u32], centroid: &[DVec3], axis: usize, pos: f64) -> usize {
    let (l, r): (Vec<u32>, Vec<u32>) = order
        .iter()
        .partition(|&&t| centroid[t as usize][axis] < pos);
    let m = l.len();
    order[..m].copy_from_slice(&l);
    order[m..].copy_from_slice(&r);
    m
}

/// The binned-SAH split (axis, centroid position) of `tris`, if any beats
/// `leaf_cost` (infinity: split whenever the centroids allow).
pub(crate) fn best_split(
    tris: &[u32],
    boxes: &[(DVec3, DVec3)],
    centroid: &[DVec3],
    clo: DVec3,
    chi: DVec3,
    leaf_cost: f64,
) -> Option<(usize, f64)> {
    let best = object_bins(
        tris.iter().map(|&t| {
            (
                boxes[t as usize].0,
                boxes[t as usize].1,
                centroid[t as usize],
            )
        }),
        clo,
        chi,
    );
    // Traversal step ~ one triangle test: split when it pays.
    best.filter(|b| b.cost < leaf_cost)
        .map(|b| (b.axis, clo[b.axis] + (b.bin + 1) as f64 / b.scale))
}

/// The cheapest object split of a binned SAH.
#[derive(Clone, Copy)]
pub(crate) struct ObjectSplit {
    pub(crate) cost: f64,
    pub(crate) axis: usize,
    /// Bins `0..=bin` go left (`BinBox::bins`).
    pub(crate) bin: usize,
    /// The axis's bins per unit length.
    pub(crate) scale: f64,
    /// The area of the two sides' boxes' overlap.
    pub(crate) overlap: f64,
}

/// Binned SAH over primitives (box lo, box hi, centroid) whose centroids
/// span `clo..chi`, the three axes binned in one pass: the cheapest split.
pub(crate) fn object_bins<B: BinBox, I>(prims: I, clo: B, chi: B) -> Option<ObjectSplit>
where
    I: Iterator<Item = (B, B, B)>,
{
    let k = B::bin_scale(clo, chi);
    let mut bins = ObjectBins::new();
    bins.add(prims, clo, k);
    bins.best(k)
}

/// The three axes' bins of an object split: counts and boxes, filled in
/// parts (on several threads) and merged exactly (min, max, sums).
pub(crate) struct ObjectBins<B: BinBox> {
    count: [[usize; BINS]; 3],
    bins: [[(B, B); BINS]; 3],
}

impl<B: BinBox> ObjectBins<B> {
    pub(crate) fn new() -> Self {
        Self {
            count: [[0; BINS]; 3],
            bins: [[B::EMPTY; BINS]; 3],
        }
    }

    /// Bins `prims` by centroid, bins of `1 / k` from `clo`.
    pub(crate) fn add<I: Iterator<Item = (B, B, B)>>(&mut self, prims: I, clo: B, k: B) {
        for (lo, hi, c) in prims {
            let b = B::bins(c, clo, k);
            for ((count, bins), b) in self.count.iter_mut().zip(&mut self.bins).zip(b) {
                count[b] += 1;
                bins[b] = B::union(bins[b], lo, hi);
            }
        }
    }

    pub(crate) fn merge(mut self, o: Self) -> Self {
        for axis in 0..3 {
            for b in 0..BINS {
                self.count[axis][b] += o.count[axis][b];
                let x = o.bins[axis][b];
                self.bins[axis][b] = B::union(self.bins[axis][b], x.0, x.1);
            }
        }
        self
    }

    /// The cheapest split over the axes with extent (`k`, as binned).
    pub(crate) fn best(&self, k: B) -> Option<ObjectSplit> {
        let mut best: Option<ObjectSplit> = None;
        for axis in 0..3 {
            if k.lane(axis) <= 0.0 {
                continue;
            }
            if let Some((cost, i, l, r)) =
                sweep(&self.count[axis], &self.count[axis], &self.bins[axis])
            {
                if best.map_or(true, |b| cost < b.cost) {
                    best = Some(ObjectSplit {
                        cost,
                        axis,
                        bin: i,
                        scale: k.lane(axis),
                        overlap: {
                            let o = B::intersect(l, r);
                            B::half_area(o.0, o.1)
                        },
                    });
                }
            }
        }
        best
    }
}
