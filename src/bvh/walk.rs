//! The host walk: what an all-hit traversal of a tree costs, to compare
//! build variants without a device (`multihit info --own-bvh --walk`).

use super::{Bvh, BvhNode, INSTANCE_LEAF};

/// What an all-hit traversal of the tree costs camera rays, walked on the
/// host (no culling, so the work depends on the tree alone): the figure a
/// build variant should lower. Steps are nodes entered (leaves included),
/// tests triangles tested. The lane kernel's SIMD group is 8 neighbouring
/// rays of a row, which all run as long as the busiest; a packet is a 4x2
/// block whose lanes walk the union of their nodes.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BvhWalk {
    pub rays: u64,
    pub steps_per_ray: f64,
    pub tests_per_ray: f64,
    /// Per 8-ray group of a row: the most steps and tests of one ray.
    pub lane_group_steps: f64,
    pub lane_group_tests: f64,
    /// Per 4x2 packet: the steps and tests of the union of its rays' nodes.
    pub packet_steps: f64,
    pub packet_tests: f64,
}

impl Bvh {
    /// Walks `rays` (an image of camera rays: rows of `width`) through the
    /// tree as an all-hit traversal does, with the kernels' f32 slab test.
    pub fn walk(&self, rays: &[crate::Ray], width: usize) -> BvhWalk {
        use rayon::prelude::*;
        // Nodes entered by each ray, keyed by (node, instance entered).
        let visits: Vec<Vec<(u32, u32)>> = rays.par_iter().map(|r| self.walk_ray(r)).collect();
        let tests_of = |&(n, _): &(u32, u32)| match self.nodes[n as usize].count {
            0 | INSTANCE_LEAF => 0u64,
            c => c as u64,
        };
        let per: Vec<(u64, u64)> = visits
            .iter()
            .map(|v| (v.len() as u64, v.iter().map(tests_of).sum()))
            .collect();
        let n = rays.len().max(1) as f64;
        let mut w = BvhWalk {
            rays: rays.len() as u64,
            steps_per_ray: per.iter().map(|p| p.0).sum::<u64>() as f64 / n,
            tests_per_ray: per.iter().map(|p| p.1).sum::<u64>() as f64 / n,
            ..Default::default()
        };
        let (width, height) = (width.max(1), rays.len().div_ceil(width.max(1)));
        let ray =
            |x: usize, y: usize| (x < width && y * width + x < rays.len()).then_some(y * width + x);
        let (mut groups, mut packets) = (0u64, 0u64);
        for y in 0..height {
            for x0 in (0..width).step_by(8) {
                let lanes: Vec<usize> = (x0..x0 + 8).filter_map(|x| ray(x, y)).collect();
                w.lane_group_steps += lanes.iter().map(|&i| per[i].0).max().unwrap_or(0) as f64;
                w.lane_group_tests += lanes.iter().map(|&i| per[i].1).max().unwrap_or(0) as f64;
                groups += 1;
            }
        }
        for y0 in (0..height).step_by(2) {
            for x0 in (0..width).step_by(4) {
                let mut union = std::collections::HashSet::new();
                for i in (0..8).filter_map(|k| ray(x0 + k % 4, y0 + k / 4)) {
                    union.extend(visits[i].iter().copied());
                }
                w.packet_steps += union.len() as f64;
                w.packet_tests += union.iter().map(tests_of).sum::<u64>() as f64;
                packets += 1;
            }
        }
        w.lane_group_steps /= groups.max(1) as f64;
        w.lane_group_tests /= groups.max(1) as f64;
        w.packet_steps /= packets.max(1) as f64;
        w.packet_tests /= packets.max(1) as f64;
        w
    }

    /// The nodes one ray enters, (node, instance; u32::MAX outside one).
    pub(super) fn walk_ray(&self, r: &crate::Ray) -> Vec<(u32, u32)> {
        let inv = |d: [f32; 3]| {
            d.map(|d| {
                1.0 / if d.abs() < 1e-30 {
                    1e-30f32.copysign(d)
                } else {
                    d
                }
            })
        };
        let enters = |o: [f32; 3], inv: [f32; 3], n: &BvhNode| {
            let (mut tn, mut tf) = (r.tmin, r.tmax);
            for a in 0..3 {
                let (t0, t1) = ((n.lo[a] - o[a]) * inv[a], (n.hi[a] - o[a]) * inv[a]);
                tn = tn.max(t0.min(t1));
                tf = tf.min(t0.max(t1));
            }
            tn <= tf * 1.0000004
        };
        let mut out = Vec::new();
        let mut stack = vec![(0u32, u32::MAX)];
        while let Some((i, inst)) = stack.pop() {
            let (o, d) = if inst == u32::MAX {
                (r.origin, r.dir)
            } else {
                let m = &self.instances[inst as usize].to_object;
                let row = |k: usize, p: [f32; 3], w: f32| {
                    m[k][0] * p[0] + m[k][1] * p[1] + m[k][2] * p[2] + m[k][3] * w
                };
                (
                    [0, 1, 2].map(|k| row(k, r.origin, 1.0)),
                    [0, 1, 2].map(|k| row(k, r.dir, 0.0)),
                )
            };
            let node = &self.nodes[i as usize];
            if !enters(o, inv(d), node) {
                continue;
            }
            out.push((i, inst));
            match node.count {
                0 => stack.extend([(node.first + 1, inst), (node.first, inst)]),
                INSTANCE_LEAF => stack.push((self.instances[node.first as usize].root, node.first)),
                _ => {}
            }
        }
        out
    }
}
