//! The binned-SAH BVH2 builder over f64 triangles: recursive object
//! splits (spatial ones where asked, `spatial`), subtrees on all cores,
//! flattened depth first, boxes rounded outwards to f32.

use super::spatial::spatial_tree;
use super::{BvhNode, BvhTri, Splits};
use crate::geometry::{area, best_split, partition};
use glam::DVec3;

/// Largest leaf of triangles by default (`Leaves::Four`).
pub(super) const LEAF: usize = 4;
/// The most a leaf size may be (`Leaves::Eight`).
pub(super) const MOST_LEAF: usize = 8;
/// SAH splits down to this depth, count halving below it: at most 32 +
/// log2(2^32 / 4) = 62 levels, within bvh.glsl's 64-entry stack.
pub(super) const SAH_DEPTH: u32 = 32;

pub(super) fn down(x: f64) -> f32 {
    let f = x as f32;
    if f as f64 > x {
        next_toward(f, f32::NEG_INFINITY)
    } else {
        f
    }
}

pub(super) fn up(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) < x {
        next_toward(f, f32::INFINITY)
    } else {
        f
    }
}

/// The next f32 from `f` towards `to` (f32::next_up/down need Rust 1.86).
fn next_toward(f: f32, to: f32) -> f32 {
    if f.is_nan() || f == to {
        return f;
    }
    if f == 0.0 {
        let tiny = f32::from_bits(1);
        return if to > 0.0 { tiny } else { -tiny };
    }
    let b = f.to_bits();
    let away = (to > f) == (f > 0.0);
    f32::from_bits(if away { b + 1 } else { b - 1 })
}

/// Below this many triangles a subtree is built on the current thread.
pub(super) const PARALLEL_MIN: usize = 4096;

/// The most primitives a leaf holds: twice the leaf size, where centroids
/// coincide or no split pays on a node too big for one leaf.
pub(super) const MAX_LEAF: usize = 2 * MOST_LEAF;

/// The tree as the recursive builds make it, before flattening: leaves
/// list their primitives (a triangle may be in several with spatial
/// splits), inner nodes count their subtree's nodes and leaf entries, so
/// that flattening can hand each subtree its own slices on any thread.
pub(super) enum Subtree {
    Leaf {
        bounds: ([f32; 3], [f32; 3]),
        prims: [u32; MAX_LEAF],
        count: usize,
    },
    Inner {
        bounds: ([f32; 3], [f32; 3]),
        children: Box<[Subtree; 2]>,
        /// Nodes of this subtree, itself included.
        nodes: usize,
        /// Leaf entries under it.
        prims: usize,
    },
}

impl Subtree {
    /// A leaf of `prims` (at most MAX_LEAF: the builders' invariant).
    pub(super) fn leaf(
        bounds: ([f32; 3], [f32; 3]),
        prims: impl ExactSizeIterator<Item = u32>,
    ) -> Self {
        let count = prims.len();
        assert!(count <= MAX_LEAF, "a leaf of {count} primitives");
        let mut p = [0; MAX_LEAF];
        for (slot, t) in p.iter_mut().zip(prims) {
            *slot = t;
        }
        Subtree::Leaf {
            bounds,
            prims: p,
            count,
        }
    }

    pub(super) fn inner(bounds: ([f32; 3], [f32; 3]), a: Subtree, b: Subtree) -> Self {
        let (nodes, prims) = (1 + a.nodes() + b.nodes(), a.prims() + b.prims());
        Subtree::Inner {
            bounds,
            children: Box::new([a, b]),
            nodes,
            prims,
        }
    }

    fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        match self {
            Subtree::Leaf { bounds, .. } | Subtree::Inner { bounds, .. } => *bounds,
        }
    }

    fn nodes(&self) -> usize {
        match self {
            Subtree::Leaf { .. } => 1,
            Subtree::Inner { nodes, .. } => *nodes,
        }
    }

    fn prims(&self) -> usize {
        match self {
            Subtree::Leaf { count, .. } => *count,
            Subtree::Inner { prims, .. } => *prims,
        }
    }

    /// Writes this subtree as node `at` with its descendants in `below` (whose first is node `base`) and its leaf
    /// entries in `order` (the first is entry `first`); consumes the tree,
    /// so it is freed on the threads that flatten it.
    fn fill(
        self,
        at: &mut BvhNode,
        below: &mut [BvhNode],
        base: u32,
        order: &mut [u32],
        first: u32,
    ) {
        let (lo, hi) = self.bounds();
        at.lo = lo;
        at.hi = hi;
        match self {
            Subtree::Leaf { prims, count, .. } => {
                at.first = first;
                at.count = count as u32;
                order[..count].copy_from_slice(&prims[..count]);
            }
            Subtree::Inner { children, .. } => {
                let [a, b] = *children;
                at.first = base;
                at.count = 0;
                let parallel = below.len() >= PARALLEL_MIN;
                let (pair, rest) = below.split_at_mut(2);
                let (pa, pb) = pair.split_at_mut(1);
                let (ra, rb) = rest.split_at_mut(a.nodes() - 1);
                let (oa, ob) = order.split_at_mut(a.prims());
                let (base_a, first_a) = (base + 2, first);
                let (base_b, first_b) = (base_a + ra.len() as u32, first + oa.len() as u32);
                let run_a = || a.fill(&mut pa[0], ra, base_a, oa, first_a);
                let run_b = || b.fill(&mut pb[0], rb, base_b, ob, first_b);
                if parallel {
                    rayon::join(run_a, run_b);
                } else {
                    run_a();
                    run_b();
                }
            }
        }
    }
}

/// What every subtree build reads.
pub(super) struct Prims<'a> {
    pub(super) boxes: &'a [(DVec3, DVec3)],
    pub(super) centroid: &'a [DVec3],
    /// Largest leaf: the leaf size for triangles, 1 for instances.
    pub(super) leaf: usize,
}

impl Prims<'_> {
    /// Splits `order` in place: SAH to SAH_DEPTH, count halving below; the
    /// halves in parallel (rayon) while they are large. Deterministic: the
    /// same tree whatever the thread count.
    pub(super) fn build(&self, order: &mut [u32], depth: u32) -> Subtree {
        let (boxes, centroid) = (self.boxes, self.centroid);
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        let (mut clo, mut chi) = (lo, hi);
        for &t in order.iter() {
            lo = lo.min(boxes[t as usize].0);
            hi = hi.max(boxes[t as usize].1);
            clo = clo.min(centroid[t as usize]);
            chi = chi.max(centroid[t as usize]);
        }
        let bounds = (
            [down(lo.x), down(lo.y), down(lo.z)],
            [up(hi.x), up(hi.y), up(hi.z)],
        );
        let n = order.len();
        let leaf = self.leaf;
        let mid = if n <= leaf {
            None
        } else if depth >= SAH_DEPTH {
            // Deep enough: halve by count from here (median on the longest
            // centroid axis), so the tree stays within the kernel's
            // 64-entry traversal stack whatever the scene.
            let axis = (chi - clo).max_position();
            order.select_nth_unstable_by(n / 2, |&a, &b| {
                centroid[a as usize][axis]
                    .total_cmp(&centroid[b as usize][axis])
                    .then(a.cmp(&b))
            });
            Some(n / 2)
        } else {
            best_split(order, boxes, centroid, clo, chi, area(lo, hi) * n as f64)
                .map(|(axis, pos)| partition(order, centroid, axis, pos))
                .filter(|&m| m > 0 && m < n)
                // Coincident centroids: leaves of up to 2 x leaf triangles,
                // but one instance per instance leaf.
                .or_else(|| (n > if leaf == 1 { 1 } else { 2 * leaf }).then_some(n / 2))
        };
        let Some(mid) = mid else {
            return Subtree::leaf(bounds, order.iter().copied());
        };
        let (l, r) = order.split_at_mut(mid);
        let (left, right) = if n >= PARALLEL_MIN {
            rayon::join(|| self.build(l, depth + 1), || self.build(r, depth + 1))
        } else {
            (self.build(l, depth + 1), self.build(r, depth + 1))
        };
        Subtree::inner(bounds, left, right)
    }
}

/// Depth-first layout with siblings side by side (the kernel loads a
/// node's two children from `first`, `first + 1`), and the leaves'
/// primitives in leaf order, each leaf's `first` its first among them;
/// large subtrees on all cores.
pub(super) fn flatten(root: Subtree) -> (Vec<BvhNode>, Vec<u32>) {
    let mut nodes = vec![BvhNode::default(); root.nodes()];
    let mut order = vec![0u32; root.prims()];
    let (at, below) = nodes.split_at_mut(1);
    root.fill(&mut at[0], below, 1, &mut order, 0);
    (nodes, order)
}

/// A BVH over triangles `verts` (f32 values held in f64) with their
/// (instance, geometry, primitive) `ids`, given in that order (so a
/// triangle's index is its record key, or its rank within the mesh): nodes
/// from 0, the triangles in leaf order. No triangles: one empty leaf.
pub(super) fn triangle_bvh(
    verts: &[[DVec3; 3]],
    ids: &[[u32; 3]],
    splits: Splits,
    leaf: usize,
) -> (Vec<BvhNode>, Vec<BvhTri>) {
    let leaf = leaf.clamp(1, MOST_LEAF);
    use rayon::prelude::*;
    let boxes: Vec<(DVec3, DVec3)> = verts
        .par_iter()
        .map(|p| (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2])))
        .collect();
    let (nodes, order) = if verts.is_empty() {
        let empty = BvhNode {
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
            ..Default::default()
        };
        (vec![empty], Vec::new())
    } else if splits == Splits::Spatial {
        spatial_tree(verts, &boxes, leaf)
    } else {
        let centroid: Vec<DVec3> = boxes.par_iter().map(|(l, h)| (*l + *h) * 0.5).collect();
        let mut order: Vec<u32> = (0..verts.len() as u32).collect();
        let prims = Prims {
            boxes: &boxes,
            centroid: &centroid,
            leaf,
        };
        flatten(prims.build(&mut order, 0))
    };
    let tris = order
        .par_iter()
        .map(|&t| {
            let (v, id) = (&verts[t as usize], ids[t as usize]);
            let f = |p: DVec3| p.as_vec3().to_array();
            BvhTri {
                v0: f(v[0]),
                inst: id[0],
                v1: f(v[1]),
                geom: id[1],
                v2: f(v[2]),
                prim: id[2],
                // Triangles come in (instance, geometry, primitive) order:
                // the rank, a record's key (within the mesh for a mesh tree).
                key: t,
                pad: [0; 3],
            }
        })
        .collect();
    (nodes, tris)
}
