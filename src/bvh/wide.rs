//! The wide form of an own BVH for the wide traversal (one ray per
//! subgroup, lanes are children; `BVH_WIDE` in bvh.glsl): each inner node
//! of the BVH2 collapsed with its descendants into a group of up to
//! [`WIDE`] child records, the largest-area inner child opened first
//! (Wald et al. 2008's collapse), and a subtree of at most [`WIDE`]
//! triangles stored contiguously becomes one leaf (a lane per triangle).
//! The records are [`BvhNode`]s: an inner child's `first` is its group,
//! unused slots have count [`WIDE_EMPTY`]. Group 0 is the world tree's;
//! each mesh tree's root is a record (its group, count 0) after the
//! groups, which the wide instances point at.

use super::{Bvh, BvhInstance, BvhNode, INSTANCE_LEAF};
use crate::layout::BVH_WIDE_EMPTY as WIDE_EMPTY;
use std::collections::HashMap;

/// Children per group: the lanes of a subgroup that test them.
pub const WIDE: usize = 8;

/// The wide nodes and the instances pointing into them.
pub struct WideBvh {
    pub nodes: Vec<BvhNode>,
    pub instances: Vec<BvhInstance>,
}

fn area(n: &BvhNode) -> f32 {
    let d = (glam::Vec3::from(n.hi) - glam::Vec3::from(n.lo)).max(glam::Vec3::ZERO);
    d.x * d.y + d.y * d.z + d.z * d.x
}

struct Collapse<'a> {
    bvh: &'a Bvh,
    /// Per BVH2 node: its triangles as one contiguous run (first, count)
    /// when a single leaf may hold them.
    run: Vec<Option<(u32, u32)>>,
    out: Vec<BvhNode>,
}

impl Collapse<'_> {
    /// Contiguous triangle runs of at most WIDE triangles, bottom up.
    fn runs(bvh: &Bvh) -> Vec<Option<(u32, u32)>> {
        let mut run = vec![None; bvh.nodes.len()];
        // Children come after their parent in the flattened array.
        for i in (0..bvh.nodes.len()).rev() {
            let n = &bvh.nodes[i];
            run[i] = match n.count {
                0 => {
                    let (l, r) = (run[n.first as usize], run[n.first as usize + 1]);
                    match (l, r) {
                        (Some((a, na)), Some((b, nb)))
                            if a + na == b && (na + nb) as usize <= WIDE =>
                        {
                            Some((a, na + nb))
                        }
                        _ => None,
                    }
                }
                INSTANCE_LEAF => None,
                c if c as usize <= WIDE => Some((n.first, c)),
                _ => None,
            };
        }
        run
    }

    /// The record a group holds for BVH2 node `i`.
    fn record(&mut self, i: u32) -> BvhNode {
        let n = self.bvh.nodes[i as usize];
        if n.count != 0 {
            return n;
        }
        if let Some((first, count)) = self.run[i as usize] {
            return BvhNode { first, count, ..n };
        }
        BvhNode {
            first: self.group(i),
            count: 0,
            ..n
        }
    }

    /// Writes the group of inner BVH2 node `i` (or of a lone leaf) and
    /// returns its index.
    fn group(&mut self, i: u32) -> u32 {
        let g = (self.out.len() / WIDE) as u32;
        self.out.resize(self.out.len() + WIDE, empty());
        let root = self.bvh.nodes[i as usize];
        let mut kids: Vec<u32> = if root.count == 0 && self.run[i as usize].is_none() {
            vec![root.first, root.first + 1]
        } else {
            vec![i]
        };
        // Open the largest inner child while there is room for its two.
        while kids.len() < WIDE {
            let open = kids
                .iter()
                .enumerate()
                .filter(|(_, &k)| {
                    self.bvh.nodes[k as usize].count == 0 && self.run[k as usize].is_none()
                })
                .max_by(|a, b| {
                    area(&self.bvh.nodes[*a.1 as usize])
                        .total_cmp(&area(&self.bvh.nodes[*b.1 as usize]))
                })
                .map(|(at, _)| at);
            let Some(at) = open else { break };
            let k = self.bvh.nodes[kids[at] as usize].first;
            kids[at] = k;
            kids.insert(at + 1, k + 1);
        }
        for (slot, k) in kids.into_iter().enumerate() {
            let rec = self.record(k);
            self.out[g as usize * WIDE + slot] = rec;
        }
        g
    }
}

fn empty() -> BvhNode {
    BvhNode {
        lo: [0.0; 3],
        first: 0,
        hi: [0.0; 3],
        count: WIDE_EMPTY,
    }
}

impl WideBvh {
    pub fn new(bvh: &Bvh) -> Self {
        let mut c = Collapse {
            bvh,
            run: Collapse::runs(bvh),
            out: Vec::new(),
        };
        // The world tree: group 0 holds the root's children (or the root).
        c.group(0);
        // Each mesh tree once, its root record after the groups.
        let mut roots: HashMap<u32, u32> = HashMap::new();
        let mut pointers = Vec::new();
        for b in &bvh.instances {
            if let std::collections::hash_map::Entry::Vacant(v) = roots.entry(b.root) {
                v.insert(pointers.len() as u32);
                pointers.push(c.record_root(b.root));
            }
        }
        let base = c.out.len() as u32;
        let mut nodes = c.out;
        nodes.extend(pointers);
        let instances = bvh
            .instances
            .iter()
            .map(|b| BvhInstance {
                root: base + roots[&b.root],
                ..*b
            })
            .collect();
        Self { nodes, instances }
    }
}

impl Collapse<'_> {
    /// A mesh tree's root as a record: its group (count 0).
    fn record_root(&mut self, root: u32) -> BvhNode {
        let n = self.bvh.nodes[root as usize];
        BvhNode {
            first: self.group(root),
            count: 0,
            ..n
        }
    }
}
