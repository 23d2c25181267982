//! A plain binary BVH over f64 triangles, for the reference only: median
//! split on the longest centroid axis, leaves of up to 4 triangles, boxes
//! padded by the candidate slack so near-misses are still visited.

use glam::DVec3;

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: DVec3,
    hi: DVec3,
    /// Leaf: first index into `order`; inner: index of the left child.
    first: u32,
    /// Leaf: triangle count (> 0); inner: 0 (right child = left + 1).
    count: u32,
}

pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

const LEAF: usize = 4;

impl Bvh {
    /// Builds over boxes `(lo, hi)` of each primitive, padded by `pad`.
    pub fn new(boxes: &[(DVec3, DVec3)], pad: f64) -> Self {
        let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
        let centroid: Vec<DVec3> = boxes.iter().map(|(l, h)| (*l + *h) * 0.5).collect();
        let mut nodes = Vec::with_capacity(2 * boxes.len() / LEAF + 1);
        nodes.push(Node {
            lo: DVec3::ZERO,
            hi: DVec3::ZERO,
            first: 0,
            count: 0,
        });
        // Explicit stack of (node, start, end).
        let mut stack = vec![(0usize, 0usize, boxes.len())];
        while let Some((ni, s, e)) = stack.pop() {
            let mut lo = DVec3::splat(f64::INFINITY);
            let mut hi = DVec3::splat(f64::NEG_INFINITY);
            let mut clo = lo;
            let mut chi = hi;
            for &i in &order[s..e] {
                lo = lo.min(boxes[i as usize].0);
                hi = hi.max(boxes[i as usize].1);
                clo = clo.min(centroid[i as usize]);
                chi = chi.max(centroid[i as usize]);
            }
            nodes[ni].lo = lo - DVec3::splat(pad);
            nodes[ni].hi = hi + DVec3::splat(pad);
            if e - s <= LEAF {
                nodes[ni].first = s as u32;
                nodes[ni].count = (e - s) as u32;
                continue;
            }
            let ext = chi - clo;
            let axis = if ext.x >= ext.y && ext.x >= ext.z {
                0
            } else if ext.y >= ext.z {
                1
            } else {
                2
            };
            let mid = (s + e) / 2;
            order[s..e].select_nth_unstable_by(mid - s, |&a, &b| {
                centroid[a as usize][axis].total_cmp(&centroid[b as usize][axis])
            });
            let left = nodes.len();
            nodes.push(nodes[ni]);
            nodes.push(nodes[ni]);
            nodes[ni].first = left as u32;
            nodes[ni].count = 0;
            stack.push((left, s, mid));
            stack.push((left + 1, mid, e));
        }
        Self { nodes, order }
    }

    /// Calls `f` for every primitive whose padded box the ray's line touches
    /// within [t0, t1].
    pub fn visit(&self, o: DVec3, d: DVec3, t0: f64, t1: f64, mut f: impl FnMut(u32)) {
        if self.order.is_empty() {
            return;
        }
        let inv = d.recip();
        let hit = |n: &Node| -> bool {
            let mut lo = t0;
            let mut hi = t1;
            for k in 0..3 {
                if d[k] == 0.0 {
                    if o[k] < n.lo[k] || o[k] > n.hi[k] {
                        return false;
                    }
                    continue;
                }
                let a = (n.lo[k] - o[k]) * inv[k];
                let b = (n.hi[k] - o[k]) * inv[k];
                lo = lo.max(a.min(b));
                hi = hi.min(a.max(b));
            }
            lo <= hi
        };
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let n = &self.nodes[ni];
            if !hit(n) {
                continue;
            }
            if n.count > 0 {
                for &i in &self.order[n.first as usize..(n.first + n.count) as usize] {
                    f(i);
                }
            } else {
                stack.push(n.first as usize);
                stack.push(n.first as usize + 1);
            }
        }
    }
}
