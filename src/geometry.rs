//! Binned surface-area-heuristic helpers shared by the own BVH's builder
//! (`bvh`) and the build order handed to the driver (`scene::order`):
//! box areas, the binned sweep, the best object split, a stable partition.

use glam::DVec3;

pub(crate) const BINS: usize = 16;

pub(crate) fn area(lo: DVec3, hi: DVec3) -> f64 {
    let e = (hi - lo).max(DVec3::ZERO);
    e.x * e.y + e.y * e.z + e.z * e.x
}

/// The best plane of a binned sweep: bins `0..=i` left (counted by
/// `enter`), the rest right (counted by `exit`): (cost, i, left box,
/// right box).
#[allow(clippy::type_complexity)]
pub(crate) fn sweep(
    enter: &[usize; BINS],
    exit: &[usize; BINS],
    blo: &[DVec3; BINS],
    bhi: &[DVec3; BINS],
) -> Option<(f64, usize, (DVec3, DVec3), (DVec3, DVec3))> {
    let mut right = [(0f64, DVec3::ZERO, DVec3::ZERO); BINS];
    let (mut lo, mut hi, mut c) = (
        DVec3::splat(f64::INFINITY),
        DVec3::splat(f64::NEG_INFINITY),
        0,
    );
    for b in (1..BINS).rev() {
        lo = lo.min(blo[b]);
        hi = hi.max(bhi[b]);
        c += exit[b];
        right[b] = (if c > 0 { area(lo, hi) * c as f64 } else { -1.0 }, lo, hi);
    }
    let (mut lo, mut hi, mut c) = (
        DVec3::splat(f64::INFINITY),
        DVec3::splat(f64::NEG_INFINITY),
        0,
    );
    let mut best: Option<(f64, usize, (DVec3, DVec3), (DVec3, DVec3))> = None;
    for b in 0..BINS - 1 {
        lo = lo.min(blo[b]);
        hi = hi.max(bhi[b]);
        c += enter[b];
        let (rc, rlo, rhi) = right[b + 1];
        if c == 0 || rc < 0.0 {
            continue;
        }
        let cost = area(lo, hi) * c as f64 + rc;
        if best.as_ref().map_or(true, |x| cost < x.0) {
            best = Some((cost, b, (lo, hi), (rlo, rhi)));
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
    best.filter(|b| b.0 < leaf_cost).map(|b| (b.1, b.2))
}

/// Binned SAH over primitives (box lo, box hi, centroid) whose centroids
/// span `clo..chi`: the cheapest split plane over the three axes as (cost,
/// axis, centroid position, overlap area of the two sides' boxes).
pub(crate) fn object_bins<I>(prims: I, clo: DVec3, chi: DVec3) -> Option<(f64, usize, f64, f64)>
where
    I: Iterator<Item = (DVec3, DVec3, DVec3)> + Clone,
{
    let ext = chi - clo;
    let mut best: Option<(f64, usize, f64, f64)> = None;
    for axis in 0..3 {
        if ext[axis] <= 0.0 {
            continue;
        }
        let k = BINS as f64 / ext[axis];
        let mut count = [0usize; BINS];
        let mut blo = [DVec3::splat(f64::INFINITY); BINS];
        let mut bhi = [DVec3::splat(f64::NEG_INFINITY); BINS];
        for (lo, hi, c) in prims.clone() {
            let b = (((c[axis] - clo[axis]) * k) as usize).min(BINS - 1);
            count[b] += 1;
            blo[b] = blo[b].min(lo);
            bhi[b] = bhi[b].max(hi);
        }
        if let Some((cost, i, l, r)) = sweep(&count, &count, &blo, &bhi) {
            if best.map_or(true, |b| cost < b.0) {
                let overlap = area(l.0.max(r.0), l.1.min(r.1));
                best = Some((cost, axis, clo[axis] + (i + 1) as f64 / k, overlap));
            }
        }
    }
    best
}
