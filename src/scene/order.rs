//! Spatial orders for what the driver's BVH builder reads in input order.
//!
//! Lavapipe (Mesa 25.0) splits each node's primitive range at its midpoint
//! in the order given, with no spatial sort of its own, so a scene whose
//! triangles arrive in random order gets a BVH whose boxes all overlap
//! (126x slower on 100k random triangles). The tracer therefore hands the
//! builder triangles, BLAS geometries and TLAS instances in a spatial order
//! and maps the driver's indices back to the caller's (see `ids.glsl`).
//! These functions only compute permutations: `order[k]` = the caller's
//! index at build position k.

use glam::DVec3;

/// How the tracer orders primitives before the driver builds its BVH.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BuildOrder {
    /// The caller's order, unchanged (what the driver would get unaided).
    File,
    /// Morton (Z-order) code of each centroid, 21 bits per axis.
    Morton,
    /// Recursive median split on the longest centroid axis: the leaf order
    /// of a median kd-tree, which a midpoint-splitting builder reproduces
    /// node for node. Parts (instances, geometries) go in SAH leaf order:
    /// see [`BuildOrder::parts`].
    #[default]
    Median,
    /// Leaf order of a binned-SAH tree (16 bins, leaves of up to 4).
    Sah,
}

impl BuildOrder {
    pub fn name(self) -> &'static str {
        match self {
            Self::File => "file",
            Self::Morton => "morton",
            Self::Median => "median",
            Self::Sah => "sah",
        }
    }

    /// The order for parts: TLAS instances, the geometries of a BLAS and
    /// merged parts. Their boxes differ in size by orders of magnitude (a
    /// chassis and a bolt), which a median of centroids ignores and SAH
    /// weighs: with `Median`, parts go in SAH order (on m35 at 384x384 that
    /// took ray-query first-hit from 56.6 to 44.3 ms); triangles of one mesh,
    /// alike in size, keep the median order. The other orders use
    /// themselves.
    pub fn parts(self) -> Self {
        match self {
            Self::Median => Self::Sah,
            o => o,
        }
    }

    /// The permutation for primitives with these bounding boxes. Ties keep
    /// the caller's order, so every order is deterministic.
    pub fn permutation(self, boxes: &[(DVec3, DVec3)]) -> Vec<u32> {
        match self {
            Self::File => (0..boxes.len() as u32).collect(),
            Self::Morton => morton_order(boxes),
            Self::Median => median_order(boxes),
            Self::Sah => sah_order(boxes),
        }
    }
}

fn centroids(boxes: &[(DVec3, DVec3)]) -> Vec<DVec3> {
    boxes.iter().map(|(l, h)| (*l + *h) * 0.5).collect()
}

fn bounds(points: impl Iterator<Item = DVec3>) -> (DVec3, DVec3) {
    points.fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(l, h), p| (l.min(p), h.max(p)),
    )
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread3(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x1f00000000ffff;
    x = (x | x << 16) & 0x1f0000ff0000ff;
    x = (x | x << 8) & 0x100f00f00f00f00f;
    x = (x | x << 4) & 0x10c30c30c30c30c3;
    x = (x | x << 2) & 0x1249249249249249;
    x
}

fn morton_order(boxes: &[(DVec3, DVec3)]) -> Vec<u32> {
    let c = centroids(boxes);
    let (lo, hi) = bounds(c.iter().copied());
    let scale = (hi - lo).max(DVec3::splat(f64::MIN_POSITIVE));
    let cells = ((1u64 << 21) - 1) as f64;
    let mut keyed: Vec<(u64, u32)> = c
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = ((*p - lo) / scale * cells).clamp(DVec3::ZERO, DVec3::splat(cells));
            let code = spread3(q.x as u64) | spread3(q.y as u64) << 1 | spread3(q.z as u64) << 2;
            (code, i as u32)
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

fn longest_axis(lo: DVec3, hi: DVec3) -> usize {
    let e = hi - lo;
    if e.x >= e.y && e.x >= e.z {
        0
    } else if e.y >= e.z {
        1
    } else {
        2
    }
}

/// The builder splits [s, e) at s + (e - s) / 2; partition so that the
/// lower half holds the smaller centroids on the longest axis, recursively.
fn median_order(boxes: &[(DVec3, DVec3)]) -> Vec<u32> {
    let c = centroids(boxes);
    let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
    let mut stack = vec![(0usize, order.len())];
    while let Some((s, e)) = stack.pop() {
        if e - s <= 2 {
            continue;
        }
        let (lo, hi) = bounds(order[s..e].iter().map(|&i| c[i as usize]));
        let axis = longest_axis(lo, hi);
        let mid = (e - s) / 2;
        order[s..e].select_nth_unstable_by(mid, |&a, &b| {
            c[a as usize][axis]
                .total_cmp(&c[b as usize][axis])
                .then(a.cmp(&b))
        });
        stack.push((s, s + mid));
        stack.push((s + mid, e));
    }
    order
}

/// Leaf order of a binned-SAH BVH2 over the boxes (the split search of
/// the compute backend's builder, src/bvh.rs, splitting while it can).
fn sah_order(boxes: &[(DVec3, DVec3)]) -> Vec<u32> {
    const LEAF: usize = 4;
    let c = centroids(boxes);
    let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
    // Ranges are pushed right first, so the left child comes first in the
    // output: the order is the tree's leaves from left to right.
    let mut stack = vec![(0usize, order.len())];
    while let Some((s, e)) = stack.pop() {
        if e - s <= LEAF {
            continue;
        }
        let (clo, chi) = bounds(order[s..e].iter().map(|&i| c[i as usize]));
        let mid = crate::geometry::best_split(&order[s..e], boxes, &c, clo, chi, f64::INFINITY)
            .map(|(axis, pos)| s + crate::geometry::partition(&mut order[s..e], &c, axis, pos))
            .filter(|&m| m > s && m < e)
            // All centroids equal: any split is as good.
            .unwrap_or(s + (e - s) / 2);
        stack.push((mid, e));
        stack.push((s, mid));
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_boxes(n: usize) -> Vec<(DVec3, DVec3)> {
        let mut rng = crate::scene::builtin::Rng::new(7);
        (0..n)
            .map(|_| {
                let p = DVec3::new(rng.unit(), rng.unit(), rng.unit());
                (p, p + 0.01)
            })
            .collect()
    }

    #[test]
    fn every_order_is_a_permutation() {
        for n in [0, 1, 2, 3, 5, 17, 1000] {
            let boxes = random_boxes(n);
            for o in [
                BuildOrder::File,
                BuildOrder::Morton,
                BuildOrder::Median,
                BuildOrder::Sah,
            ] {
                let mut p = o.permutation(&boxes);
                p.sort_unstable();
                assert_eq!(p, (0..n as u32).collect::<Vec<_>>(), "{o:?} n={n}");
            }
        }
        // Coincident boxes (no extent anywhere) still give a permutation.
        let same = vec![(DVec3::ONE, DVec3::ONE); 50];
        for o in [BuildOrder::Morton, BuildOrder::Median, BuildOrder::Sah] {
            let mut p = o.permutation(&same);
            p.sort_unstable();
            assert_eq!(p, (0..50).collect::<Vec<_>>());
        }
    }

    #[test]
    fn spatial_orders_are_coherent() {
        // Mean distance between consecutive centroids: a spatial order is
        // far below the random file order's (~0.66 for the unit cube).
        let boxes = random_boxes(4096);
        let c = centroids(&boxes);
        let step = |p: &[u32]| {
            p.windows(2)
                .map(|w| c[w[0] as usize].distance(c[w[1] as usize]))
                .sum::<f64>()
                / (p.len() - 1) as f64
        };
        let file = step(&BuildOrder::File.permutation(&boxes));
        assert!(file > 0.5, "{file}");
        for o in [BuildOrder::Morton, BuildOrder::Median, BuildOrder::Sah] {
            let s = step(&o.permutation(&boxes));
            assert!(s < file / 5.0, "{o:?}: {s} against {file}");
        }
    }

    #[test]
    fn median_halves_are_split_on_the_longest_axis() {
        let boxes = random_boxes(1000);
        let c = centroids(&boxes);
        let p = BuildOrder::Median.permutation(&boxes);
        // At the root, every centroid of the first half is <= every one of
        // the second on the longest axis.
        let (lo, hi) = bounds(c.iter().copied());
        let axis = longest_axis(lo, hi);
        let max_left = p[..500]
            .iter()
            .map(|&i| c[i as usize][axis])
            .fold(f64::MIN, f64::max);
        let min_right = p[500..]
            .iter()
            .map(|&i| c[i as usize][axis])
            .fold(f64::MAX, f64::min);
        assert!(max_left <= min_right);
    }
}
