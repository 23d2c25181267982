//! Spatial splits (Stich, Friedrich, Dietrich 2009): where an object
//! split's two sides overlap, a plane may cut triangles, each side getting
//! the part of the triangle inside it. References and binning are SIMD f32
//! (boxes rounded outwards, so they still hold their parts); the clipping
//! that makes a reference's box is f64.

use super::build::{down, flatten, up, Subtree, PARALLEL_MIN, SAH_DEPTH};
use super::BvhNode;
use crate::geometry::{sweep, BinBox, ObjectBins, ObjectSplit, BINS};
use glam::{DVec3, Vec3A};
use rayon::prelude::*;

/// How many references spatial splits may add, as a fraction of the
/// triangles, shared out down the tree in proportion to the references;
/// the last split of each subtree may overspend it (SpatialBuild::build),
/// so the total stays below 2 x (1 + SPATIAL_BUDGET) x the triangles.
pub(super) const SPATIAL_BUDGET: f64 = 0.5;
/// Spatial splits are tried where the object split's children overlap by
/// more than this fraction of the root's area (Stich et al.'s alpha). 1e-5
/// (their choice) gave 0.2-2 % fewer steps and tests on the built-in
/// models than 1e-4, for 30 % more build time and 5-15 % more references.
const SPATIAL_ALPHA: f64 = 1e-4;

/// A triangle reference of a spatial-split build: a triangle, or the part
/// of it inside `lo..hi` (spatial splits clip references; a triangle may
/// be referenced by several leaves).
#[derive(Clone, Copy)]
struct Ref {
    lo: Vec3A,
    hi: Vec3A,
    tri: u32,
}

impl Ref {
    fn centroid(&self) -> Vec3A {
        (self.lo + self.hi) * 0.5
    }
}

/// The smallest f32 box holding the f64 box `lo..hi`.
fn outward(lo: DVec3, hi: DVec3) -> (Vec3A, Vec3A) {
    (
        Vec3A::new(down(lo.x), down(lo.y), down(lo.z)),
        Vec3A::new(up(hi.x), up(hi.y), up(hi.z)),
    )
}

/// The box of the part of triangle `v` between `a` and `b` on `axis`,
/// within `lo..hi`, or None where it has no such part. In f64, widened by
/// far more than its rounding and rounded outwards to f32, so the box
/// still holds the triangle's part.
fn clip_box(
    v: &[DVec3; 3],
    axis: usize,
    a: f32,
    b: f32,
    lo: Vec3A,
    hi: Vec3A,
) -> Option<(Vec3A, Vec3A)> {
    let (a64, b64) = (a as f64, b as f64);
    let mut part = DVec3::EMPTY;
    let mut add = |p: DVec3| part = DVec3::union(part, p, p);
    for i in 0..3 {
        let (p, q) = (v[i], v[(i + 1) % 3]);
        if p[axis] >= a64 && p[axis] <= b64 {
            add(p);
        }
        // Where edge p-q crosses the slab's planes.
        for plane in [a64, b64] {
            if (p[axis] < plane) != (q[axis] < plane) && p[axis] != q[axis] {
                let s = (plane - p[axis]) / (q[axis] - p[axis]);
                let mut x = p + (q - p) * s;
                x[axis] = plane;
                add(x);
            }
        }
    }
    if DVec3::is_empty(part) {
        return None;
    }
    let slack = (part.0.abs().max(part.1.abs())) * 1e-12;
    let (blo, bhi) = outward(part.0 - slack, part.1 + slack);
    let (mut blo, mut bhi) = (blo.max(lo), bhi.min(hi));
    blo[axis] = blo[axis].max(a);
    bhi[axis] = bhi[axis].min(b);
    (blo.cmple(bhi).all()).then_some((blo, bhi))
}

/// Puts the references `left` takes first (not stable, but deterministic);
/// returns how many.
fn partition_in_place(v: &mut [Ref], left: impl Fn(&Ref) -> bool) -> usize {
    let (mut i, mut j) = (0, v.len());
    while i < j {
        if left(&v[i]) {
            i += 1;
        } else {
            j -= 1;
            v.swap(i, j);
        }
    }
    i
}

/// Nodes of at least this many references bin them on all cores (in
/// chunks of BIN_CHUNK, merged exactly: the same tree on any thread count).
const PARALLEL_BINS: usize = 16384;
const BIN_CHUNK: usize = 4096;

/// A spatial split's bins on its axis: references entering and leaving
/// each bin, and the box of their parts in it.
struct SpatialBins {
    enter: [usize; BINS],
    exit: [usize; BINS],
    bins: [(Vec3A, Vec3A); BINS],
}

impl SpatialBins {
    fn new() -> Self {
        Self {
            enter: [0; BINS],
            exit: [0; BINS],
            bins: [Vec3A::EMPTY; BINS],
        }
    }

    fn merge(mut self, o: Self) -> Self {
        for b in 0..BINS {
            self.enter[b] += o.enter[b];
            self.exit[b] += o.exit[b];
            self.bins[b] = Vec3A::union(self.bins[b], o.bins[b].0, o.bins[b].1);
        }
        self
    }
}

/// The box of `refs` and of their centroids.
fn ref_bounds(refs: &[Ref]) -> ((Vec3A, Vec3A), (Vec3A, Vec3A)) {
    let (mut b, mut cb) = (Vec3A::EMPTY, Vec3A::EMPTY);
    for r in refs {
        b = Vec3A::union(b, r.lo, r.hi);
        let c = r.centroid();
        cb = Vec3A::union(cb, c, c);
    }
    (b, cb)
}

struct SpatialBuild<'a> {
    /// The triangles in f64, for exact clipping.
    verts: &'a [[DVec3; 3]],
    /// The same f32 values, for the cost estimates of spatial binning.
    verts32: Vec<[Vec3A; 3]>,
    root_area: f64,
    /// Nodes of at most this many references are leaves.
    leaf: usize,
}

/// A split of a spatial-split build.
enum Split {
    Object(ObjectSplit),
    /// The first `m` of the references in `order` (nodes of up to SMALL
    /// references, in their centroid order on the split's axis).
    Sorted {
        order: [u8; SMALL],
        m: usize,
    },
    Spatial {
        axis: usize,
        plane: f32,
    },
}

/// Below this many references a node's object split is the exact SAH over
/// every centroid order, which costs less there than 16 bins per axis do.
const SMALL: usize = 16;

/// The references' order along `axis` by centroid, ties by triangle (an
/// insertion sort of one integer key each: at most SMALL of them).
fn centroid_order(refs: &[Ref], axis: usize) -> [u8; SMALL] {
    // total_cmp's order of the f32 sum as an unsigned integer, the
    // triangle below it.
    let key = |r: &Ref| {
        let x = (r.lo[axis] + r.hi[axis]).to_bits() as i32;
        let ordered = (x ^ (((x >> 31) as u32) >> 1) as i32) as u32 ^ 0x8000_0000;
        (ordered as u64) << 32 | r.tri as u64
    };
    let mut keys = [0u64; SMALL];
    let mut o = [0u8; SMALL];
    for (i, r) in refs.iter().enumerate() {
        let k = key(r);
        let mut j = i;
        while j > 0 && k < keys[j - 1] {
            keys[j] = keys[j - 1];
            o[j] = o[j - 1];
            j -= 1;
        }
        keys[j] = k;
        o[j] = i as u8;
    }
    o
}

/// Exact SAH object split of at most SMALL references: (cost, the
/// references' order on its axis, m, overlap area of the two sides).
fn sorted_split(refs: &[Ref]) -> Option<(f64, [u8; SMALL], usize, f64)> {
    let n = refs.len();
    let mut best: Option<(f64, [u8; SMALL], usize, f64)> = None;
    for axis in 0..3 {
        let o = centroid_order(refs, axis);
        let mut right = [(0f64, Vec3A::EMPTY); SMALL];
        let mut acc = Vec3A::EMPTY;
        for i in (1..n).rev() {
            let r = &refs[o[i] as usize];
            acc = Vec3A::union(acc, r.lo, r.hi);
            right[i] = (Vec3A::half_area(acc.0, acc.1) * (n - i) as f64, acc);
        }
        let mut acc = Vec3A::EMPTY;
        for m in 1..n {
            let r = &refs[o[m - 1] as usize];
            acc = Vec3A::union(acc, r.lo, r.hi);
            let cost = Vec3A::half_area(acc.0, acc.1) * m as f64 + right[m].0;
            if best.map_or(true, |b| cost < b.0) {
                let ov = Vec3A::intersect(acc, right[m].1);
                best = Some((cost, o, m, Vec3A::half_area(ov.0, ov.1)));
            }
        }
    }
    best
}

fn leaf(bounds: ([f32; 3], [f32; 3]), refs: &[Ref]) -> Subtree {
    Subtree::leaf(bounds, refs.iter().map(|r| r.tri))
}

impl SpatialBuild<'_> {
    /// Splits `refs` (reordered in place; spatial splits make new lists for
    /// their two sides) down to leaves.
    fn build(&self, refs: &mut [Ref], depth: u32, budget: usize) -> Subtree {
        let ((lo, hi), (clo, chi)) = if refs.len() >= PARALLEL_BINS {
            let join = |a: (Vec3A, Vec3A), b: (Vec3A, Vec3A)| Vec3A::union(a, b.0, b.1);
            refs.par_chunks(BIN_CHUNK).map(ref_bounds).reduce(
                || (Vec3A::EMPTY, Vec3A::EMPTY),
                |a, b| (join(a.0, b.0), join(a.1, b.1)),
            )
        } else {
            ref_bounds(refs)
        };
        let bounds = (lo.to_array(), hi.to_array());
        let n = refs.len();
        if n <= self.leaf {
            return leaf(bounds, refs);
        }
        if depth >= SAH_DEPTH {
            let axis = (chi - clo).max_position();
            refs.sort_by(|a, b| {
                a.centroid()[axis]
                    .total_cmp(&b.centroid()[axis])
                    .then(a.tri.cmp(&b.tri))
            });
            let (l, r) = refs.split_at_mut(n / 2);
            return self.children(bounds, l, r, depth, 0);
        }
        let leaf_cost = Vec3A::half_area(lo, hi) * n as f64;
        let (mut best, overlap) = if n <= SMALL {
            let s = sorted_split(refs);
            (
                s.map(|(cost, order, m, _)| (cost, Split::Sorted { order, m })),
                s.map_or(0.0, |s| s.3),
            )
        } else {
            let prims = |refs: &[Ref]| {
                let k = Vec3A::bin_scale(clo, chi);
                let mut bins = ObjectBins::new();
                bins.add(refs.iter().map(|r| (r.lo, r.hi, r.centroid())), clo, k);
                bins
            };
            let bins = if n >= PARALLEL_BINS {
                refs.par_chunks(BIN_CHUNK)
                    .map(prims)
                    .reduce(ObjectBins::new, ObjectBins::merge)
            } else {
                prims(refs)
            };
            let o = bins.best(Vec3A::bin_scale(clo, chi));
            (
                o.map(|o| (o.cost, Split::Object(o))),
                o.map_or(0.0, |o| o.overlap),
            )
        };
        if budget > 0 && overlap > SPATIAL_ALPHA * self.root_area {
            if let Some((cost, axis, plane)) = self.spatial_split(refs, lo, hi) {
                if best.as_ref().map_or(true, |b| cost < b.0) {
                    best = Some((cost, Split::Spatial { axis, plane }));
                }
            }
        }
        let m = match best.filter(|b| b.0 < leaf_cost) {
            Some((_, Split::Object(o))) => {
                let k = Vec3A::bin_scale(clo, chi);
                partition_in_place(refs, |r| Vec3A::bins(r.centroid(), clo, k)[o.axis] <= o.bin)
            }
            Some((_, Split::Sorted { order, m })) => {
                let mut sorted = [refs[0]; SMALL];
                for (s, &i) in sorted.iter_mut().zip(&order[..n]) {
                    *s = refs[i as usize];
                }
                refs.copy_from_slice(&sorted[..n]);
                m
            }
            Some((_, Split::Spatial { axis, plane })) => {
                let (mut l, mut r) = self.spatial_partition(refs, axis, plane);
                if !l.is_empty() && !r.is_empty() {
                    return self.children(bounds, &mut l, &mut r, depth, n + budget);
                }
                0
            }
            None => 0,
        };
        if m == 0 || m >= n {
            return self.halve_or_leaf(refs, bounds, depth, budget);
        }
        let (l, r) = refs.split_at_mut(m);
        self.children(bounds, l, r, depth, n + budget)
    }

    /// An inner node over `left` and `right`, sharing out what is left of
    /// `allowance` (the parent's references plus its budget) in proportion
    /// to their references. A node with budget left may spend more than it
    /// has (up to all of its references; its subtrees then get none):
    /// capping each split at the budget starves the deep nodes where
    /// bundles of slivers straddle every plane (havoc: a third more
    /// triangle tests).
    fn children(
        &self,
        bounds: ([f32; 3], [f32; 3]),
        left: &mut [Ref],
        right: &mut [Ref],
        depth: u32,
        allowance: usize,
    ) -> Subtree {
        let budget = allowance.saturating_sub(left.len() + right.len());
        let lb = budget * left.len() / (left.len() + right.len());
        let (bl, br) = (lb, budget - lb);
        let (a, b) = if left.len() + right.len() >= PARALLEL_MIN {
            rayon::join(
                || self.build(left, depth + 1, bl),
                || self.build(right, depth + 1, br),
            )
        } else {
            (
                self.build(left, depth + 1, bl),
                self.build(right, depth + 1, br),
            )
        };
        Subtree::inner(bounds, a, b)
    }

    /// No split pays: a leaf, or halves by count where it would be too big.
    fn halve_or_leaf(
        &self,
        refs: &mut [Ref],
        bounds: ([f32; 3], [f32; 3]),
        depth: u32,
        budget: usize,
    ) -> Subtree {
        let n = refs.len();
        if n <= 2 * self.leaf {
            return leaf(bounds, refs);
        }
        let (l, r) = refs.split_at_mut(n / 2);
        let (a, b) = (
            self.build(l, depth + 1, budget / 2),
            self.build(r, depth + 1, budget - budget / 2),
        );
        Subtree::inner(bounds, a, b)
    }

    /// Binned spatial split (Stich et al. 2009): (cost, axis, plane).
    fn spatial_split(&self, refs: &[Ref], lo: Vec3A, hi: Vec3A) -> Option<(f64, usize, f32)> {
        // The node's longest axis only: on the five built-in models, trying
        // all three cost twice the time for 1-3 % fewer steps and tests.
        {
            let axis = (hi - lo).max_position();
            let (l, ext) = (lo[axis], hi[axis] - lo[axis]);
            if !(ext > 0.0 && ext.is_finite()) {
                return None;
            }
            // Planes at f32 values, so partitions and boxes agree on them;
            // the outer two unbounded.
            let planes: [f32; BINS + 1] = std::array::from_fn(|i| match i {
                0 => f32::NEG_INFINITY,
                BINS => f32::INFINITY,
                _ => (l as f64 + ext as f64 * i as f64 / BINS as f64) as f32,
            });
            let k = BINS as f32 / ext;
            let on_axis = glam::BVec3A::from_array(std::array::from_fn(|i| i == axis));
            let bin_of = |x: f32| {
                let mut b = (((x - l) * k) as usize).min(BINS - 1);
                while x < planes[b] {
                    b -= 1;
                }
                while x >= planes[b + 1] {
                    b += 1;
                }
                b
            };
            let bin_part = |refs: &[Ref]| {
                let mut sb = SpatialBins::new();
                let SpatialBins { enter, exit, bins } = &mut sb;
                // One straddling reference's part in each bin, reset after use
                // over the bins it spans only.
                let mut part = [Vec3A::EMPTY; BINS];
                for r in refs {
                    let (b0, b1) = (bin_of(r.lo[axis]), bin_of(r.hi[axis]));
                    enter[b0] += 1;
                    exit[b1] += 1;
                    if b0 == b1 {
                        bins[b0] = Vec3A::union(bins[b0], r.lo, r.hi);
                        continue;
                    }
                    // The box of the triangle's part in each bin: its vertices
                    // there and its edges' crossings of the bin's two planes
                    // (each crossing found once for both bins), within the
                    // reference's box. Only costs depend on these boxes: the
                    // partition clips exactly (spatial_partition).
                    let v = &self.verts32[r.tri as usize];
                    let vb = [0, 1, 2].map(|i| bin_of(v[i][axis]));
                    let mut add = |b: usize, x: Vec3A| {
                        if (b0..=b1).contains(&b) {
                            part[b] = Vec3A::union(part[b], x, x);
                        }
                    };
                    for i in 0..3 {
                        add(vb[i], v[i]);
                        let j = (i + 1) % 3;
                        let (lo_b, hi_b) = (vb[i].min(vb[j]), vb[i].max(vb[j]));
                        let first = (lo_b + 1).max(b0);
                        let last = hi_b.min(b1 + 1);
                        if first > last {
                            continue;
                        }
                        let (p, d) = (v[i], v[j] - v[i]);
                        let inv = 1.0 / d[axis];
                        for (kk, &plane) in planes.iter().enumerate().take(last + 1).skip(first) {
                            // A select, not `x[axis] = plane`: a lane store
                            // then a vector load stalls store forwarding.
                            let x = Vec3A::select(
                                on_axis,
                                Vec3A::splat(plane),
                                p + d * ((plane - p[axis]) * inv),
                            );
                            add(kk - 1, x);
                            add(kk, x);
                        }
                    }
                    for b in b0..=b1 {
                        if !Vec3A::is_empty(part[b]) {
                            bins[b] =
                                Vec3A::union(bins[b], part[b].0.max(r.lo), part[b].1.min(r.hi));
                        }
                        part[b] = Vec3A::EMPTY;
                    }
                }
                sb
            };
            let sb = if refs.len() >= PARALLEL_BINS {
                refs.par_chunks(BIN_CHUNK)
                    .map(bin_part)
                    .reduce(SpatialBins::new, SpatialBins::merge)
            } else {
                bin_part(refs)
            };
            sweep(&sb.enter, &sb.exit, &sb.bins).map(|(cost, i, _, _)| (cost, axis, planes[i + 1]))
        }
    }

    /// The references left and right of `plane`; one straddling it goes to
    /// both sides, clipped, unless one side alone costs less (reference
    /// unsplitting).
    fn spatial_partition(&self, refs: &[Ref], axis: usize, plane: f32) -> (Vec<Ref>, Vec<Ref>) {
        let area = Vec3A::half_area;
        let (mut l, mut r) = (
            Vec::with_capacity(refs.len()),
            Vec::with_capacity(refs.len()),
        );
        let (mut lb, mut rb) = (Vec3A::EMPTY, Vec3A::EMPTY);
        let mut straddle = Vec::new();
        for x in refs {
            if x.hi[axis] <= plane {
                lb = Vec3A::union(lb, x.lo, x.hi);
                l.push(*x);
            } else if x.lo[axis] >= plane {
                rb = Vec3A::union(rb, x.lo, x.hi);
                r.push(*x);
            } else {
                straddle.push(*x);
            }
        }
        let v = self.verts;
        let mut parts = Vec::with_capacity(straddle.len());
        for x in &straddle {
            let t = &v[x.tri as usize];
            let a = clip_box(t, axis, f32::NEG_INFINITY, plane, x.lo, x.hi);
            let b = clip_box(t, axis, plane, f32::INFINITY, x.lo, x.hi);
            if let Some((a0, a1)) = a {
                lb = Vec3A::union(lb, a0, a1);
            }
            if let Some((b0, b1)) = b {
                rb = Vec3A::union(rb, b0, b1);
            }
            parts.push((a, b));
        }
        let (mut nl, mut nr) = (l.len() + straddle.len(), r.len() + straddle.len());
        for (x, (a, b)) in straddle.iter().zip(parts) {
            match (a, b) {
                (Some((a0, a1)), Some((b0, b1))) => {
                    let split = area(lb.0, lb.1) * nl as f64 + area(rb.0, rb.1) * nr as f64;
                    let wl = Vec3A::union(lb, x.lo, x.hi);
                    let wr = Vec3A::union(rb, x.lo, x.hi);
                    let to_l = area(wl.0, wl.1) * nl as f64 + area(rb.0, rb.1) * (nr - 1) as f64;
                    let to_r = area(lb.0, lb.1) * (nl - 1) as f64 + area(wr.0, wr.1) * nr as f64;
                    if to_l < split && to_l <= to_r {
                        lb = wl;
                        nr -= 1;
                        l.push(*x);
                    } else if to_r < split {
                        rb = wr;
                        nl -= 1;
                        r.push(*x);
                    } else {
                        l.push(Ref {
                            tri: x.tri,
                            lo: a0,
                            hi: a1,
                        });
                        r.push(Ref {
                            tri: x.tri,
                            lo: b0,
                            hi: b1,
                        });
                    }
                }
                (Some(_), None) => {
                    nr -= 1;
                    l.push(*x)
                }
                _ => {
                    nl -= 1;
                    r.push(*x)
                }
            }
        }
        (l, r)
    }
}

/// triangle_bvh's tree with spatial splits, flattened: fewer overlapping
/// boxes around long thin triangles, at the price of triangles in several
/// leaves (a ray may report one twice, with the same t: the gather drops
/// exact repeats).
pub(super) fn spatial_tree(
    verts: &[[DVec3; 3]],
    boxes: &[(DVec3, DVec3)],
    leaf: usize,
) -> (Vec<BvhNode>, Vec<u32>) {
    let refs: Vec<Ref> = boxes
        .par_iter()
        .enumerate()
        .map(|(i, &(lo, hi))| {
            let (lo, hi) = outward(lo, hi);
            Ref {
                lo,
                hi,
                tri: i as u32,
            }
        })
        .collect();
    let (lo, hi) = refs
        .iter()
        .fold(Vec3A::EMPTY, |b, r| Vec3A::union(b, r.lo, r.hi));
    let b = SpatialBuild {
        verts,
        verts32: verts.par_iter().map(|v| v.map(|p| p.as_vec3a())).collect(),
        root_area: Vec3A::half_area(lo, hi),
        leaf,
    };
    let budget = (verts.len() as f64 * SPATIAL_BUDGET) as usize;
    let mut refs = refs;
    flatten(b.build(&mut refs, 0, budget))
}
