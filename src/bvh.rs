//! The compute backend's own BVH (issue: a hand-written multi-hit kernel
//! beside the driver's): binned-SAH BVH2s built on the host in f64 and
//! stored in f32 with boxes rounded outwards, so a box never misses a
//! triangle it holds. Two forms ([`Instancing`]): one level over every
//! instance's triangles in world space (instances flattened), or two
//! levels: a BVH per mesh in object space under a BVH of the instances,
//! whose leaves move the ray into the mesh's space. Traversed by
//! `shaders/include/bvh.glsl`.

use crate::scene::Scene;
use glam::DVec3;
use std::collections::HashMap;

/// One node, 32 bytes (`BvhNode` in bvh.glsl): inner nodes have `count` 0
/// and children `first`, `first + 1`; leaves hold triangles `first ..
/// first + count`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BvhNode {
    pub lo: [f32; 3],
    pub first: u32,
    pub hi: [f32; 3],
    pub count: u32,
}
const _: () = assert!(std::mem::size_of::<BvhNode>() == 32);

/// One triangle in world space with the caller's ids, 48 bytes (`BvhTri`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BvhTri {
    pub v0: [f32; 3],
    pub inst: u32,
    pub v1: [f32; 3],
    pub geom: u32,
    pub v2: [f32; 3],
    pub prim: u32,
}
const _: () = assert!(std::mem::size_of::<BvhTri>() == 48);

/// One instance of a two-level BVH, 64 bytes (`BvhInstance` in bvh.glsl):
/// world to object space (rows of a 3x4 affine) and the root node of its
/// mesh's BVH.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BvhInstance {
    pub to_object: [[f32; 4]; 3],
    pub root: u32,
    pub inst: u32,
    pub pad: [u32; 2],
}
const _: () = assert!(std::mem::size_of::<BvhInstance>() == 64);

/// A top-level leaf's `count`: one instance, `first` its [`BvhInstance`].
pub const INSTANCE_LEAF: u32 = 0x8000_0000;
/// `BvhTri::inst` of a two-level BVH's triangles: the instance the
/// traversal is in.
pub const CURRENT_INSTANCE: u32 = u32::MAX;

/// How the own BVH handles instances.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub enum Instancing {
    /// Two levels where flattening would more than double the triangles
    /// (a mesh used several times), else flattened: one level traces faster
    /// (no ray transforms, no overlapping instance boxes), two levels keep
    /// memory to the scene's unique triangles.
    #[default]
    Auto,
    /// Every instance's triangles in world space, one level.
    Flatten,
    /// A BVH per mesh under a BVH of the instances.
    TwoLevel,
}

impl Instancing {
    /// Whether `scene` gets two levels.
    pub fn two_level(self, scene: &Scene) -> bool {
        match self {
            Instancing::Flatten => false,
            Instancing::TwoLevel => true,
            Instancing::Auto => scene.instance_triangle_count() > 2 * scene.unique_triangle_count(),
        }
    }
}

/// How the builder splits a node's triangles.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub enum Splits {
    /// Object splits, and spatial splits (Stich, Friedrich, Dietrich 2009)
    /// where the two sides' boxes overlap: a triangle may then sit in
    /// several leaves, clipped to each one's box. Long thin triangles (CAD
    /// slivers) then stop widening every box above them: m35 and havoc
    /// take 30-40% fewer traversal steps, for up to 50% more triangle
    /// references. A ray may meet such a triangle twice, with the same t
    /// and ids: the gather drops the repeat (FLAG_REPEATS).
    #[default]
    Spatial,
    /// Object splits only (binned SAH): each triangle in one leaf.
    Object,
}

pub struct Bvh {
    pub nodes: Vec<BvhNode>,
    pub tris: Vec<BvhTri>,
    /// Two levels: the instances (empty when flattened).
    pub instances: Vec<BvhInstance>,
    /// Host ms of the build.
    pub build_ms: f64,
    /// Distinct triangles (`tris` holds more where spatial splits
    /// referenced one from several leaves).
    pub triangles: usize,
}

/// Largest leaf of triangles.
const LEAF: usize = 4;
/// SAH splits down to this depth, count halving below it: at most 32 +
/// log2(2^32 / 4) = 62 levels, within bvh.glsl's 64-entry stack.
const SAH_DEPTH: u32 = 32;
const BINS: usize = 16;

fn down(x: f64) -> f32 {
    let f = x as f32;
    if f as f64 > x {
        next_toward(f, f32::NEG_INFINITY)
    } else {
        f
    }
}

fn up(x: f64) -> f32 {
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

fn area(lo: DVec3, hi: DVec3) -> f64 {
    let e = (hi - lo).max(DVec3::ZERO);
    e.x * e.y + e.y * e.z + e.z * e.x
}

/// Below this many triangles a subtree is built on the current thread.
const PARALLEL_MIN: usize = 4096;

/// The tree as the recursive builds make it, before flattening: leaves
/// list their primitives (a triangle may be in several with spatial
/// splits).
enum Subtree {
    Leaf {
        bounds: ([f32; 3], [f32; 3]),
        prims: Vec<u32>,
    },
    Inner {
        bounds: ([f32; 3], [f32; 3]),
        children: Box<[Subtree; 2]>,
    },
}

/// What every subtree build reads.
struct Prims<'a> {
    boxes: &'a [(DVec3, DVec3)],
    centroid: &'a [DVec3],
    /// Largest leaf: LEAF for triangles, 1 for instances.
    leaf: usize,
}

impl Prims<'_> {
    /// Splits `order` in place: SAH to SAH_DEPTH, count halving below; the
    /// halves in parallel (rayon) while they are large. Deterministic: the
    /// same tree whatever the thread count.
    fn build(&self, order: &mut [u32], depth: u32) -> Subtree {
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
            return Subtree::Leaf {
                bounds,
                prims: order.to_vec(),
            };
        };
        let (l, r) = order.split_at_mut(mid);
        let (left, right) = if n >= PARALLEL_MIN {
            rayon::join(|| self.build(l, depth + 1), || self.build(r, depth + 1))
        } else {
            (self.build(l, depth + 1), self.build(r, depth + 1))
        };
        Subtree::Inner {
            bounds,
            children: Box::new([left, right]),
        }
    }
}

impl Subtree {
    fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        match self {
            Subtree::Leaf { bounds, .. } | Subtree::Inner { bounds, .. } => *bounds,
        }
    }
}

/// Depth-first layout with siblings side by side (the kernel loads a
/// node's two children from `first`, `first + 1`), and the leaves'
/// primitives in leaf order, each leaf's `first` its first among them.
fn flatten(root: &Subtree) -> (Vec<BvhNode>, Vec<u32>) {
    let mut nodes = vec![BvhNode::default()];
    let mut order = Vec::new();
    let mut stack = vec![(0usize, root)];
    while let Some((ni, t)) = stack.pop() {
        let (lo, hi) = t.bounds();
        nodes[ni].lo = lo;
        nodes[ni].hi = hi;
        match t {
            Subtree::Leaf { prims, .. } => {
                nodes[ni].first = order.len() as u32;
                nodes[ni].count = prims.len() as u32;
                order.extend_from_slice(prims);
            }
            Subtree::Inner { children, .. } => {
                let left = nodes.len();
                nodes[ni].first = left as u32;
                nodes[ni].count = 0;
                nodes.push(BvhNode::default());
                nodes.push(BvhNode::default());
                stack.push((left + 1, &children[1]));
                stack.push((left, &children[0]));
            }
        }
    }
    (nodes, order)
}

impl Bvh {
    /// Builds over every instance's triangles (degenerate ones too: the
    /// triangle test never hits them), on all cores (rayon's pool).
    pub fn new(scene: &Scene, splits: Splits) -> Self {
        use rayon::prelude::*;
        let start = std::time::Instant::now();
        // (instance, geometry, primitive) of every triangle, in scene order.
        let mut ids: Vec<[u32; 3]> = Vec::new();
        for (i, inst) in scene.instances.iter().enumerate() {
            for (g, geom) in scene.meshes[inst.mesh].geometries.iter().enumerate() {
                ids.extend((0..geom.triangles.len() as u32).map(|p| [i as u32, g as u32, p]));
            }
        }
        // World-space vertices as the kernel tests them (f32), in f64.
        let world: Vec<[DVec3; 3]> = ids
            .par_iter()
            .map(|&[i, g, p]| {
                let inst = &scene.instances[i as usize];
                let geom = &scene.meshes[inst.mesh].geometries[g as usize];
                geom.triangles[p as usize].map(|k| {
                    let v = inst
                        .transform
                        .transform_point3(DVec3::from(geom.positions[k as usize].map(f64::from)));
                    v.as_vec3().as_dvec3()
                })
            })
            .collect();
        let (nodes, tris) = triangle_bvh(&world, &ids, splits);
        Self {
            nodes,
            tris,
            instances: Vec::new(),
            build_ms: start.elapsed().as_secs_f64() * 1e3,
            triangles: world.len(),
        }
    }

    /// The most loop steps one traversal can take: each node is visited at
    /// most once per entry of its tree, so the instance BVH's nodes plus,
    /// for each instance, its mesh BVH's (the flattened node count). The
    /// kernels end a traversal past it as a bug (`BvhStatus` in bvh.glsl).
    pub fn max_visits(&self) -> u64 {
        // Nodes of the tree under `root`, stopping at instance leaves.
        let subtree = |root: u32| {
            let (mut n, mut stack) = (0u64, vec![root]);
            while let Some(i) = stack.pop() {
                n += 1;
                let node = &self.nodes[i as usize];
                if node.count == 0 {
                    stack.extend([node.first, node.first + 1]);
                }
            }
            n
        };
        if self.instances.is_empty() {
            return self.nodes.len() as u64;
        }
        let mut mesh_nodes = HashMap::new();
        let meshes: u64 = self
            .instances
            .iter()
            .map(|b| *mesh_nodes.entry(b.root).or_insert_with(|| subtree(b.root)))
            .sum();
        subtree(0) + meshes
    }

    /// The BVH `instancing` asks for.
    pub fn build(scene: &Scene, instancing: Instancing, splits: Splits) -> Self {
        if instancing.two_level(scene) {
            Self::two_level(scene, splits)
        } else {
            Self::new(scene, splits)
        }
    }

    /// Whether a ray may meet one triangle in two leaves (spatial splits).
    pub fn repeats(&self) -> bool {
        self.tris.len() > self.triangles
    }

    /// Two levels: nodes are the instance BVH (from 0; its leaves hold one
    /// instance each, `count` = [`INSTANCE_LEAF`]) and then each used
    /// mesh's BVH over its f32 vertices in object space; triangles carry
    /// [`CURRENT_INSTANCE`].
    pub fn two_level(scene: &Scene, splits: Splits) -> Self {
        use rayon::prelude::*;
        let start = std::time::Instant::now();
        let mut used = vec![false; scene.meshes.len()];
        for inst in &scene.instances {
            used[inst.mesh] = true;
        }
        // Each used mesh's BVH, built in parallel, laid out after the top.
        let meshes: Vec<Option<(Vec<BvhNode>, Vec<BvhTri>)>> = (0..scene.meshes.len())
            .into_par_iter()
            .map(|m| used[m].then(|| mesh_bvh(scene, m, splits)))
            .collect();
        // Instances: world boxes of their mesh's root box (8 corners,
        // transformed in f64, rounded outwards by the builder).
        let corners = |b: BvhNode| {
            (0..8).map(move |c: u32| {
                let pick = |axis: usize| {
                    f64::from(if c >> axis & 1 == 0 {
                        b.lo[axis]
                    } else {
                        b.hi[axis]
                    })
                };
                DVec3::new(pick(0), pick(1), pick(2))
            })
        };
        let boxes: Vec<(DVec3, DVec3)> = scene
            .instances
            .iter()
            .map(|inst| {
                let root = meshes[inst.mesh].as_ref().expect("used mesh").0[0];
                corners(root).fold(
                    (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                    |(lo, hi), p| {
                        let w = inst.transform.transform_point3(p);
                        (lo.min(w), hi.max(w))
                    },
                )
            })
            .collect();
        let centroid: Vec<DVec3> = boxes.iter().map(|(l, h)| (*l + *h) * 0.5).collect();
        let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
        let prims = Prims {
            boxes: &boxes,
            centroid: &centroid,
            leaf: 1,
        };
        let (mut nodes, order) = flatten(&prims.build(&mut order, 0));
        for n in nodes.iter_mut().filter(|n| n.count > 0) {
            // A leaf of one instance: `first` its record.
            n.first = order[n.first as usize];
            n.count = INSTANCE_LEAF;
        }
        let mut tris = Vec::new();
        let mut root_of = vec![0u32; scene.meshes.len()];
        for (m, bvh) in meshes.into_iter().enumerate() {
            let Some((mesh_nodes, mesh_tris)) = bvh else {
                continue;
            };
            let (node_base, tri_base) = (nodes.len() as u32, tris.len() as u32);
            root_of[m] = node_base;
            nodes.extend(mesh_nodes.into_iter().map(|mut n| {
                n.first += if n.count == 0 { node_base } else { tri_base };
                n
            }));
            tris.extend(mesh_tris);
        }
        let instances = scene
            .instances
            .iter()
            .enumerate()
            .map(|(i, inst)| {
                let m = inst.transform.inverse();
                let row = |r: usize| {
                    [
                        m.matrix3.row(r).x as f32,
                        m.matrix3.row(r).y as f32,
                        m.matrix3.row(r).z as f32,
                        m.translation[r] as f32,
                    ]
                };
                BvhInstance {
                    to_object: [row(0), row(1), row(2)],
                    root: root_of[inst.mesh],
                    inst: i as u32,
                    pad: [0; 2],
                }
            })
            .collect();
        Self {
            nodes,
            tris,
            instances,
            build_ms: start.elapsed().as_secs_f64() * 1e3,
            triangles: (0..scene.meshes.len())
                .filter(|&m| used[m])
                .flat_map(|m| &scene.meshes[m].geometries)
                .map(|g| g.triangles.len())
                .sum(),
        }
    }
}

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
    fn walk_ray(&self, r: &crate::Ray) -> Vec<(u32, u32)> {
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

/// Mesh `m`'s BVH in object space: nodes from 0, triangles from 0.
fn mesh_bvh(scene: &Scene, m: usize, splits: Splits) -> (Vec<BvhNode>, Vec<BvhTri>) {
    let mut ids: Vec<[u32; 3]> = Vec::new();
    let mut verts: Vec<[DVec3; 3]> = Vec::new();
    for (g, geom) in scene.meshes[m].geometries.iter().enumerate() {
        for (p, t) in geom.triangles.iter().enumerate() {
            ids.push([CURRENT_INSTANCE, g as u32, p as u32]);
            verts.push(t.map(|k| DVec3::from(geom.positions[k as usize].map(f64::from))));
        }
    }
    triangle_bvh(&verts, &ids, splits)
}

/// A BVH over triangles `verts` (f32 values held in f64) with their
/// (instance, geometry, primitive) `ids`: nodes from 0, the triangles in
/// leaf order. No triangles: one empty leaf.
fn triangle_bvh(
    verts: &[[DVec3; 3]],
    ids: &[[u32; 3]],
    splits: Splits,
) -> (Vec<BvhNode>, Vec<BvhTri>) {
    use rayon::prelude::*;
    let boxes: Vec<(DVec3, DVec3)> = verts
        .par_iter()
        .map(|p| (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2])))
        .collect();
    let centroid: Vec<DVec3> = boxes.par_iter().map(|(l, h)| (*l + *h) * 0.5).collect();
    let mut order: Vec<u32> = (0..verts.len() as u32).collect();
    let prims = Prims {
        boxes: &boxes,
        centroid: &centroid,
        leaf: LEAF,
    };
    let (nodes, order) = if verts.is_empty() {
        let empty = BvhNode {
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
            ..Default::default()
        };
        (vec![empty], Vec::new())
    } else if splits == Splits::Spatial {
        spatial_tree(verts, &boxes)
    } else {
        flatten(&prims.build(&mut order, 0))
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
            }
        })
        .collect();
    (nodes, tris)
}

/// How many references spatial splits may add, as a fraction of the
/// triangles, shared out down the tree in proportion to the references;
/// the last split of each subtree may overspend it (SpatialBuild::build),
/// so the total stays below 2 x (1 + SPATIAL_BUDGET) x the triangles.
const SPATIAL_BUDGET: f64 = 0.5;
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
            let bin_of = |x: f64| {
                let mut b = (((x - lo[axis]) / ext * BINS as f64) as usize).min(BINS - 1);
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
                let mut plo = [DVec3::splat(f64::INFINITY); BINS];
                let mut phi = [DVec3::splat(f64::NEG_INFINITY); BINS];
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
                    for (k, &plane) in planes
                        .iter()
                        .enumerate()
                        .take(hi_b.min(b1 + 1) + 1)
                        .skip(first)
                    {
                        let t = (plane - p[axis]) / (q[axis] - p[axis]);
                        let mut x = p + (q - p) * t;
                        x[axis] = plane;
                        add(k - 1, x);
                        add(k, x);
                    }
                }
                for b in b0..=b1 {
                    if plo[b].x <= phi[b].x {
                        blo[b] = blo[b].min(plo[b].max(r.lo));
                        bhi[b] = bhi[b].max(phi[b].min(r.hi));
                    }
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

/// The best plane of a binned sweep: bins `0..=i` left (counted by
/// `enter`), the rest right (counted by `exit`): (cost, i, left box,
/// right box).
#[allow(clippy::type_complexity)]
fn sweep(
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

/// triangle_bvh's tree with spatial splits, flattened: fewer overlapping
/// boxes around long thin triangles, at the price of triangles in several
/// leaves (a ray may report one twice, with the same t: the gather drops
/// exact repeats).
fn spatial_tree(verts: &[[DVec3; 3]], boxes: &[(DVec3, DVec3)]) -> (Vec<BvhNode>, Vec<u32>) {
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
fn object_bins<I>(prims: I, clo: DVec3, chi: DVec3) -> Option<(f64, usize, f64, f64)>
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_triangle_is_in_one_leaf_inside_its_boxes() {
        for name in ["soup", "m35", "grid"] {
            let scene = crate::scene::builtin_scene(name).unwrap();
            let bvh = Bvh::new(&scene, Splits::Object);
            assert_eq!(bvh.tris.len(), scene.instance_triangle_count());
            let mut seen = vec![0u32; bvh.tris.len()];
            // Every vertex of a leaf's triangles lies inside every box above it.
            for (node, path) in leaves(&bvh, name) {
                for t in node.first..node.first + node.count {
                    seen[t as usize] += 1;
                    let tri = bvh.tris[t as usize];
                    for v in [tri.v0, tri.v1, tri.v2] {
                        for &a in &path {
                            let b = bvh.nodes[a];
                            for ((lo, hi), c) in b.lo.iter().zip(&b.hi).zip(&v) {
                                assert!(lo <= c && c <= hi, "{name}: node {a}");
                            }
                        }
                    }
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "{name}");
            assert!(depth(&bvh) <= 62, "{name}: depth {}", depth(&bvh));
        }
    }

    #[test]
    fn spatial_splits_cover_every_triangle_with_its_leaves_boxes() {
        for name in ["m35", "soup", "grid"] {
            let scene = crate::scene::builtin_scene(name).unwrap();
            let bvh = Bvh::new(&scene, Splits::Spatial);
            let n = scene.instance_triangle_count();
            assert_eq!(bvh.triangles, n);
            assert!(
                bvh.tris.len() as f64 <= 2.0 * n as f64 * (1.0 + SPATIAL_BUDGET),
                "{name}"
            );
            if name == "m35" {
                // CAD slivers: the case spatial splits are for.
                assert!(bvh.repeats(), "{name}: no spatial split");
            }
            // Every reference of each triangle, as the boxes on the path
            // from the root to its leaf.
            let mut paths: HashMap<[u32; 3], Vec<Vec<usize>>> = HashMap::new();
            for (node, path) in leaves(&bvh, name) {
                for t in &bvh.tris[node.first as usize..(node.first + node.count) as usize] {
                    paths
                        .entry([t.inst, t.geom, t.prim])
                        .or_default()
                        .push(path.clone());
                }
            }
            assert_eq!(paths.len(), n, "{name}: triangles in no leaf");
            // Points all over each triangle (vertices, edges, inside): each
            // lies in every box above one of the triangle's leaves, so any
            // ray that hits the triangle reaches a leaf that tests it.
            let inside = |p: DVec3, slack: DVec3, path: &[usize]| {
                path.iter().all(|&i| {
                    let b = bvh.nodes[i];
                    (0..3).all(|a| {
                        b.lo[a] as f64 - slack[a] <= p[a] && p[a] <= b.hi[a] as f64 + slack[a]
                    })
                })
            };
            for t in &bvh.tris {
                let v = [t.v0, t.v1, t.v2].map(|v| DVec3::from(v.map(f64::from)));
                let ps = &paths[&[t.inst, t.geom, t.prim]];
                for i in 0..=4 {
                    for j in 0..=4 - i {
                        let (a, b) = (i as f64 / 4.0, j as f64 / 4.0);
                        let p = v[0] + (v[1] - v[0]) * a + (v[2] - v[0]) * b;
                        // Interpolation in f64 may round outside an
                        // exact f32 bound: vertices exactly, others loosely.
                        let p = match (i, j) {
                            (0, 0) => v[0],
                            (4, 0) => v[1],
                            (0, 4) => v[2],
                            _ => p,
                        };
                        let slack = p.abs() * 1e-13;
                        let ok = ps.iter().any(|path| inside(p, slack, path));
                        assert!(ok, "{name}: a point of {t:?} outside its leaves");
                    }
                }
            }
        }
    }

    #[test]
    fn the_walk_tests_every_crossing_and_spatial_splits_lower_it() {
        // Independent of the walk: the CPU reference's crossings. An
        // all-hit traversal must test a triangle of each one it must find.
        for (name, instancing) in [
            ("m35", Instancing::Flatten),
            ("sheets", Instancing::TwoLevel),
        ] {
            let scene = crate::scene::builtin_scene(name).unwrap();
            let rays = crate::Rays::camera(&scene.camera, 48, 36).unwrap();
            let reference = crate::reference::Reference::new(&scene).trace(&rays);
            let mut work = Vec::new();
            for splits in [Splits::Object, Splits::Spatial] {
                let bvh = Bvh::build(&scene, instancing, splits);
                assert_eq!(bvh.instances.is_empty(), instancing == Instancing::Flatten);
                for (r, crossings) in rays.rays.iter().zip(&reference) {
                    let mut tested = std::collections::HashSet::new();
                    for (n, inst) in bvh.walk_ray(r) {
                        let node = bvh.nodes[n as usize];
                        if node.count == 0 || node.count == INSTANCE_LEAF {
                            continue;
                        }
                        for t in &bvh.tris[node.first as usize..(node.first + node.count) as usize]
                        {
                            let i = if t.inst == CURRENT_INSTANCE {
                                bvh.instances[inst as usize].inst
                            } else {
                                t.inst
                            };
                            tested.insert((i, t.geom, t.prim));
                        }
                    }
                    for c in crossings.iter().filter(|c| c.required) {
                        assert!(
                            c.members
                                .iter()
                                .any(|&p| tested.contains(&(c.inst, c.geom, p))),
                            "{name} {splits:?}: crossing {c:?} never tested"
                        );
                    }
                }
                let w = bvh.walk(&rays.rays, 48);
                assert_eq!(w.rays, 48 * 36);
                assert!(w.lane_group_steps >= w.steps_per_ray, "{name}: {w:?}");
                work.push(w);
            }
            if name == "m35" {
                // The slivers spatial splits are for: fewer steps and tests.
                let (o, s) = (work[0], work[1]);
                assert!(s.lane_group_steps < o.lane_group_steps, "{o:?} {s:?}");
                assert!(s.tests_per_ray < o.tests_per_ray, "{o:?} {s:?}");
            }
        }
    }

    /// Every leaf with the nodes from the root down to it; leaves hold at
    /// most 2 x LEAF triangles.
    fn leaves(bvh: &Bvh, name: &str) -> Vec<(BvhNode, Vec<usize>)> {
        let mut out = Vec::new();
        let mut stack = vec![(0usize, Vec::<usize>::new())];
        while let Some((i, mut path)) = stack.pop() {
            let node = bvh.nodes[i];
            path.push(i);
            if node.count == 0 {
                stack.push((node.first as usize, path.clone()));
                stack.push((node.first as usize + 1, path));
                continue;
            }
            assert!(
                node.count as usize <= 2 * LEAF,
                "{name}: leaf of {}",
                node.count
            );
            out.push((node, path));
        }
        out
    }

    fn depth(bvh: &Bvh) -> usize {
        let mut deepest = 0;
        let mut stack = vec![(0usize, 1usize)];
        while let Some((n, d)) = stack.pop() {
            deepest = deepest.max(d);
            let node = bvh.nodes[n];
            if node.count == 0 {
                stack.push((node.first as usize, d + 1));
                stack.push((node.first as usize + 1, d + 1));
            }
        }
        deepest
    }

    #[test]
    fn deep_scenes_stay_within_the_traversal_stack() {
        // 10,000 parallel layers (stress-deep): SAH alone would peel them
        // off one by one.
        let case = crate::scene::stress_case("stress-deep").unwrap();
        for splits in [Splits::Object, Splits::Spatial] {
            let bvh = Bvh::new(&case.scene, splits);
            assert!(depth(&bvh) <= 62, "{splits:?}: depth {}", depth(&bvh));
        }
    }

    #[test]
    fn two_levels_hold_each_instance_once_over_its_mesh_tree() {
        for name in ["sheets", "grid", "m35"] {
            let scene = crate::scene::builtin_scene(name).unwrap();
            let bvh = Bvh::two_level(&scene, Splits::Object);
            assert_eq!(bvh.instances.len(), scene.instances.len());
            assert_eq!(bvh.tris.len(), scene.unique_triangle_count(), "{name}");
            assert!(bvh.tris.iter().all(|t| t.inst == CURRENT_INSTANCE));
            // The top tree: instance leaves only, each instance once, and
            // its box holds the instance's world-space vertices.
            let mut seen = vec![0; scene.instances.len()];
            let mut stack = vec![0usize];
            while let Some(n) = stack.pop() {
                let node = bvh.nodes[n];
                if node.count == 0 {
                    stack.extend([node.first as usize, node.first as usize + 1]);
                    continue;
                }
                assert_eq!(node.count, INSTANCE_LEAF, "{name}: a triangle leaf on top");
                let rec = bvh.instances[node.first as usize];
                seen[rec.inst as usize] += 1;
                let inst = &scene.instances[rec.inst as usize];
                for g in &scene.meshes[inst.mesh].geometries {
                    for p in &g.positions {
                        let w = inst
                            .transform
                            .transform_point3(DVec3::from(p.map(f64::from)));
                        for a in 0..3 {
                            let (lo, hi) = (node.lo[a] as f64, node.hi[a] as f64);
                            assert!(
                                lo <= w[a] + 1e-9 * w[a].abs() && w[a] <= hi + 1e-9 * w[a].abs(),
                                "{name}"
                            );
                        }
                    }
                }
                // The mesh tree below holds triangles of that mesh only.
                let mut below = vec![rec.root as usize];
                while let Some(m) = below.pop() {
                    let mn = bvh.nodes[m];
                    if mn.count == 0 {
                        below.extend([mn.first as usize, mn.first as usize + 1]);
                    } else {
                        let geoms = &scene.meshes[inst.mesh].geometries;
                        for t in &bvh.tris[mn.first as usize..(mn.first + mn.count) as usize] {
                            assert!((t.prim as usize) < geoms[t.geom as usize].triangles.len());
                        }
                    }
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "{name}: {seen:?}");
        }
    }

    #[test]
    fn the_tree_does_not_depend_on_the_thread_count() {
        let scene = crate::scene::builtin_scene("soup").unwrap();
        let with = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            (
                pool.install(|| Bvh::new(&scene, Splits::Object)),
                pool.install(|| Bvh::new(&scene, Splits::Spatial)),
            )
        };
        let (one, four) = (with(1), with(4));
        for (a, b) in [(&one.0, &four.0), (&one.1, &four.1)] {
            assert!(a.tris.len() > 10_000);
            assert_eq!(
                bytemuck::cast_slice::<_, u8>(&a.nodes),
                bytemuck::cast_slice::<_, u8>(&b.nodes)
            );
            assert_eq!(
                bytemuck::cast_slice::<_, u8>(&a.tris),
                bytemuck::cast_slice::<_, u8>(&b.tris)
            );
        }
    }

    #[test]
    fn rounding_goes_outwards() {
        for x in [0.1f64, -0.1, 1e-40, 3.0, -7.25, 1e30] {
            assert!((down(x) as f64) <= x && (up(x) as f64) >= x, "{x}");
        }
    }
}
