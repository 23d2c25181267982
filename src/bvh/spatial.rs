//! Spatial splits (Stich, Friedrich, Dietrich 2009): where an object
//! split's two sides overlap, a plane may cut triangles, each side getting
//! the part of the triangle inside it.

use super::build::{down, flatten, up, Subtree, LEAF, PARALLEL_MIN, SAH_DEPTH};
use super::BvhNode;
use crate::geometry::{area, object_bins, sweep, BINS};
use glam::DVec3;

/// How many references spatial splits may add, as a fraction of the
/// triangles, shared out down the tree in proportion to the references;
/// the last split of each subtree may overspend it (SpatialBuild::build),
/// so the total stays below 2 x (1 + SPATIAL_BUDGET) x the triangles.
pub(super) const SPATIAL_BUDGET: f64 = 0.5;
/// Spatial splits are tried where the object split's children overlap by
/// more than this fraction of the root's area (Stich et al.'s alpha).
const SPATIAL_ALPHA: f64 = 1e-5;

/// A triangle reference of a spatial-split build: a triangle, or the part
/// of it inside `lo..hi` (spatial splits clip references; a triangle may
/// be referenced by several leaves).
#[derive(Clone, Copy)]
struct Ref {
    tri: u32,
    lo: DVec3,
    hi: DVec3,
}

impl Ref {
    fn centroid(&self) -> DVec3 {
        (self.lo + self.hi) * 0.5
    }
}

/// The box of the part of triangle `v` between `a` and `b` on `axis`,
/// within `lo..hi`, or None where it has no such part. In f64, widened by
/// far more than its rounding, so the f32 boxes still hold the triangle.
fn clip_box(
    v: &[DVec3; 3],
    axis: usize,
    a: f64,
    b: f64,
    lo: DVec3,
    hi: DVec3,
) -> Option<(DVec3, DVec3)> {
    let (mut blo, mut bhi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    let mut add = |p: DVec3| {
        blo = blo.min(p);
        bhi = bhi.max(p);
    };
    for i in 0..3 {
        let (p, q) = (v[i], v[(i + 1) % 3]);
        if p[axis] >= a && p[axis] <= b {
            add(p);
        }
        // Where edge p-q crosses the slab's planes.
        for plane in [a, b] {
            if (p[axis] < plane) != (q[axis] < plane) && p[axis] != q[axis] {
                let s = (plane - p[axis]) / (q[axis] - p[axis]);
                let mut x = p + (q - p) * s;
                x[axis] = plane;
                add(x);
            }
        }
    }
    if blo.x > bhi.x {
        return None;
    }
    let slack = (blo.abs().max(bhi.abs())) * 1e-12;
    let (blo, bhi) = ((blo - slack).max(lo), (bhi + slack).min(hi));
    let mut blo = blo;
    let mut bhi = bhi;
    blo[axis] = blo[axis].max(a);
    bhi[axis] = bhi[axis].min(b);
    (blo.cmple(bhi).all()).then_some((blo, bhi))
}

struct SpatialBuild<'a> {
    verts: &'a [[DVec3; 3]],
    root_area: f64,
}

/// A split of a spatial-split build.
enum Split {
    Object { axis: usize, pos: f64 },
    Spatial { axis: usize, plane: f64 },
}

impl SpatialBuild<'_> {
    fn build(&self, refs: Vec<Ref>, depth: u32, budget: usize) -> Subtree {
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        let (mut clo, mut chi) = (lo, hi);
        for r in &refs {
            lo = lo.min(r.lo);
            hi = hi.max(r.hi);
            clo = clo.min(r.centroid());
            chi = chi.max(r.centroid());
        }
        let bounds = (
            [down(lo.x), down(lo.y), down(lo.z)],
            [up(hi.x), up(hi.y), up(hi.z)],
        );
        let n = refs.len();
        let leaf = || Subtree::Leaf {
            bounds,
            prims: refs.iter().map(|r| r.tri).collect(),
        };
        if n <= LEAF {
            return leaf();
        }
        let (left, right) = if depth >= SAH_DEPTH {
            let axis = (chi - clo).max_position();
            let mut refs = refs;
            refs.sort_by(|a, b| {
                a.centroid()[axis]
                    .total_cmp(&b.centroid()[axis])
                    .then(a.tri.cmp(&b.tri))
            });
            let right = refs.split_off(n / 2);
            (refs, right)
        } else {
            let leaf_cost = area(lo, hi) * n as f64;
            let object = self.object_split(&refs, clo, chi);
            let mut best = object.map(|(cost, axis, pos, _)| (cost, Split::Object { axis, pos }));
            let overlap = object.map_or(0.0, |o| o.3);
            if budget > 0 && overlap > SPATIAL_ALPHA * self.root_area {
                if let Some((cost, axis, plane)) = self.spatial_split(&refs, lo, hi) {
                    if best.as_ref().map_or(true, |b| cost < b.0) {
                        best = Some((cost, Split::Spatial { axis, plane }));
                    }
                }
            }
            let by_object = |axis: usize, pos: f64| -> (Vec<Ref>, Vec<Ref>) {
                refs.iter().partition(|r| r.centroid()[axis] < pos)
            };
            let sides = match best.filter(|b| b.0 < leaf_cost) {
                Some((_, Split::Object { axis, pos })) => by_object(axis, pos),
                Some((_, Split::Spatial { axis, plane })) => {
                    self.spatial_partition(&refs, axis, plane)
                }
                None => (Vec::new(), Vec::new()),
            };
            if sides.0.is_empty() || sides.1.is_empty() {
                return self.halve_or_leaf(refs, bounds, depth, budget);
            }
            sides
        };
        // A node with budget left may spend more than it has (up to all of
        // its references; its subtrees then get none): capping each split at
        // the budget starves the deep nodes where bundles of slivers
        // straddle every plane (havoc: a third more triangle tests).
        let budget = (n + budget).saturating_sub(left.len() + right.len());
        let lb = budget * left.len() / (left.len() + right.len());
        let (bl, br) = (lb, budget - lb);
        let (a, b) = if n >= PARALLEL_MIN {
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
        Subtree::Inner {
            bounds,
            children: Box::new([a, b]),
        }
    }

    /// No split pays: a leaf, or halves by count where it would be too big.
    fn halve_or_leaf(
        &self,
        mut refs: Vec<Ref>,
        bounds: ([f32; 3], [f32; 3]),
        depth: u32,
        budget: usize,
    ) -> Subtree {
        let n = refs.len();
        if n <= 2 * LEAF {
            return Subtree::Leaf {
                bounds,
                prims: refs.iter().map(|r| r.tri).collect(),
            };
        }
        let right = refs.split_off(n / 2);
        let (a, b) = (
            self.build(refs, depth + 1, budget / 2),
            self.build(right, depth + 1, budget - budget / 2),
        );
        Subtree::Inner {
            bounds,
            children: Box::new([a, b]),
        }
    }

    /// Binned SAH over the references' centroids: (cost, axis, position,
    /// overlap area of the two sides' boxes).
    fn object_split(&self, refs: &[Ref], clo: DVec3, chi: DVec3) -> Option<(f64, usize, f64, f64)> {
        object_bins(refs.iter().map(|r| (r.lo, r.hi, r.centroid())), clo, chi)
    }

    /// Binned spatial split (Stich et al. 2009): (cost, axis, plane).
    fn spatial_split(&self, refs: &[Ref], lo: DVec3, hi: DVec3) -> Option<(f64, usize, f64)> {
        let mut best: Option<(f64, usize, f64)> = None;
        for axis in 0..3 {
            let ext = hi[axis] - lo[axis];
            if ext <= 0.0 {
                continue;
            }
            // Planes at f32 values, so partitions and boxes agree on them;
            // the outer two unbounded.
            let planes: [f64; BINS + 1] = std::array::from_fn(|i| match i {
                0 => f64::NEG_INFINITY,
                BINS => f64::INFINITY,
                _ => (lo[axis] + ext * i as f64 / BINS as f64) as f32 as f64,
            });
            let k = BINS as f64 / ext;
            let bin_of = |x: f64| {
                let mut b = (((x - lo[axis]) * k) as usize).min(BINS - 1);
                while x < planes[b] {
                    b -= 1;
                }
                while x >= planes[b + 1] {
                    b += 1;
                }
                b
            };
            let mut enter = [0usize; BINS];
            let mut exit = [0usize; BINS];
            let mut blo = [DVec3::splat(f64::INFINITY); BINS];
            let mut bhi = [DVec3::splat(f64::NEG_INFINITY); BINS];
            // One straddling reference's part in each bin, reset after use
            // over the bins it spans only.
            let mut plo = [DVec3::splat(f64::INFINITY); BINS];
            let mut phi = [DVec3::splat(f64::NEG_INFINITY); BINS];
            for r in refs {
                let (b0, b1) = (bin_of(r.lo[axis]), bin_of(r.hi[axis]));
                enter[b0] += 1;
                exit[b1] += 1;
                if b0 == b1 {
                    blo[b0] = blo[b0].min(r.lo);
                    bhi[b0] = bhi[b0].max(r.hi);
                    continue;
                }
                // The box of the triangle's part in each bin: its vertices
                // there and its edges' crossings of the bin's two planes
                // (each crossing found once for both bins), within the
                // reference's box. Only costs depend on these boxes: the
                // partition clips exactly (spatial_partition).
                let v = &self.verts[r.tri as usize];
                let vb = [0, 1, 2].map(|i| bin_of(v[i][axis]));
                let mut add = |b: usize, x: DVec3| {
                    if (b0..=b1).contains(&b) {
                        plo[b] = plo[b].min(x);
                        phi[b] = phi[b].max(x);
                    }
                };
                for i in 0..3 {
                    add(vb[i], v[i]);
                    let (j, p, q) = ((i + 1) % 3, v[i], v[(i + 1) % 3]);
                    let (lo_b, hi_b) = (vb[i].min(vb[j]), vb[i].max(vb[j]));
                    let first = (lo_b + 1).max(b0);
                    let last = hi_b.min(b1 + 1);
                    if first > last {
                        continue;
                    }
                    let inv = 1.0 / (q[axis] - p[axis]);
                    for (kk, &plane) in planes.iter().enumerate().take(last + 1).skip(first) {
                        let t = (plane - p[axis]) * inv;
                        let mut x = p + (q - p) * t;
                        x[axis] = plane;
                        add(kk - 1, x);
                        add(kk, x);
                    }
                }
                for b in b0..=b1 {
                    if plo[b].x <= phi[b].x {
                        blo[b] = blo[b].min(plo[b].max(r.lo));
                        bhi[b] = bhi[b].max(phi[b].min(r.hi));
                    }
                    plo[b] = DVec3::splat(f64::INFINITY);
                    phi[b] = DVec3::splat(f64::NEG_INFINITY);
                }
            }
            if let Some((cost, i, _, _)) = sweep(&enter, &exit, &blo, &bhi) {
                if best.map_or(true, |b| cost < b.0) {
                    best = Some((cost, axis, planes[i + 1]));
                }
            }
        }
        best
    }

    /// The references left and right of `plane`; one straddling it goes to
    /// both sides, clipped, unless one side alone costs less (reference
    /// unsplitting).
    fn spatial_partition(&self, refs: &[Ref], axis: usize, plane: f64) -> (Vec<Ref>, Vec<Ref>) {
        let (mut l, mut r) = (Vec::new(), Vec::new());
        let (mut llo, mut lhi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        let (mut rlo, mut rhi) = (llo, lhi);
        let mut straddle = Vec::new();
        for x in refs {
            if x.hi[axis] <= plane {
                llo = llo.min(x.lo);
                lhi = lhi.max(x.hi);
                l.push(*x);
            } else if x.lo[axis] >= plane {
                rlo = rlo.min(x.lo);
                rhi = rhi.max(x.hi);
                r.push(*x);
            } else {
                straddle.push(*x);
            }
        }
        let v = self.verts;
        let mut parts = Vec::with_capacity(straddle.len());
        for x in &straddle {
            let a = clip_box(
                &v[x.tri as usize],
                axis,
                f64::NEG_INFINITY,
                plane,
                x.lo,
                x.hi,
            );
            let b = clip_box(&v[x.tri as usize], axis, plane, f64::INFINITY, x.lo, x.hi);
            if let Some((a0, a1)) = a {
                llo = llo.min(a0);
                lhi = lhi.max(a1);
            }
            if let Some((b0, b1)) = b {
                rlo = rlo.min(b0);
                rhi = rhi.max(b1);
            }
            parts.push((a, b));
        }
        let (mut nl, mut nr) = (l.len() + straddle.len(), r.len() + straddle.len());
        for (x, (a, b)) in straddle.iter().zip(parts) {
            match (a, b) {
                (Some((a0, a1)), Some((b0, b1))) => {
                    let split = area(llo, lhi) * nl as f64 + area(rlo, rhi) * nr as f64;
                    let to_l = area(llo.min(x.lo), lhi.max(x.hi)) * nl as f64
                        + area(rlo, rhi) * (nr - 1) as f64;
                    let to_r = area(llo, lhi) * (nl - 1) as f64
                        + area(rlo.min(x.lo), rhi.max(x.hi)) * nr as f64;
                    if to_l < split && to_l <= to_r {
                        llo = llo.min(x.lo);
                        lhi = lhi.max(x.hi);
                        nr -= 1;
                        l.push(*x);
                    } else if to_r < split {
                        rlo = rlo.min(x.lo);
                        rhi = rhi.max(x.hi);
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
) -> (Vec<BvhNode>, Vec<u32>) {
    let refs: Vec<Ref> = boxes
        .iter()
        .enumerate()
        .map(|(i, &(lo, hi))| Ref {
            tri: i as u32,
            lo,
            hi,
        })
        .collect();
    let (lo, hi) = refs.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(l, h), r| (l.min(r.lo), h.max(r.hi)),
    );
    let b = SpatialBuild {
        verts,
        root_area: area(lo, hi),
    };
    let budget = (verts.len() as f64 * SPATIAL_BUDGET) as usize;
    flatten(&b.build(refs, 0, budget))
}
