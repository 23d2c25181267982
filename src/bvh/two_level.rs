//! Two levels: a BVH per used mesh in object space under a BVH of the
//! instances, whose leaves move the ray into the mesh's space.

use super::build::{flatten, triangle_bvh, Prims};
use super::{Bvh, BvhInstance, BvhNode, BvhTri, Splits, CURRENT_INSTANCE, INSTANCE_LEAF};
use crate::scene::Scene;
use glam::DVec3;

impl Bvh {
    /// Two levels: nodes are the instance BVH (from 0; its leaves hold one
    /// instance each, `count` = [`INSTANCE_LEAF`]; instances of meshes
    /// without triangles have none) and then each used mesh's BVH over its
    /// f32 vertices in object space; triangles carry [`CURRENT_INSTANCE`].
    pub fn two_level(scene: &Scene, splits: Splits) -> Self {
        Self::two_level_leaves(scene, splits, super::build::LEAF)
    }

    /// `two_level` with mesh leaves of at most `leaf` triangles.
    pub fn two_level_leaves(scene: &Scene, splits: Splits, leaf: usize) -> Self {
        use rayon::prelude::*;
        let start = std::time::Instant::now();
        // Meshes with triangles that an instance uses. A mesh without any
        // (`Scene::new` takes one; glTF loading drops such meshes) gets no tree and its
        // instances no leaf: an empty tree's one node would read as an
        // inner node with children past the end.
        let mut used = vec![false; scene.meshes.len()];
        let has_triangles = |m: usize| {
            scene.meshes[m]
                .geometries
                .iter()
                .any(|g| !g.triangles.is_empty())
        };
        for inst in &scene.instances {
            used[inst.mesh] = has_triangles(inst.mesh);
        }
        let live: Vec<u32> = (0..scene.instances.len() as u32)
            .filter(|&i| used[scene.instances[i as usize].mesh])
            .collect();
        // Each used mesh's BVH, built in parallel, laid out after the top.
        let meshes: Vec<Option<(Vec<BvhNode>, Vec<BvhTri>)>> = (0..scene.meshes.len())
            .into_par_iter()
            .map(|m| used[m].then(|| mesh_bvh(scene, m, splits, leaf)))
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
        let boxes: Vec<(DVec3, DVec3)> = live
            .iter()
            .map(|&i| {
                let inst = &scene.instances[i as usize];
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
        let (mut nodes, order) = flatten(prims.build(&mut order, 0));
        for n in nodes.iter_mut().filter(|n| n.count > 0) {
            // A leaf of one instance: `first` its record.
            n.first = live[order[n.first as usize] as usize];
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

/// Mesh `m`'s BVH in object space: nodes from 0, triangles from 0.
fn mesh_bvh(scene: &Scene, m: usize, splits: Splits, leaf: usize) -> (Vec<BvhNode>, Vec<BvhTri>) {
    let mut ids: Vec<[u32; 3]> = Vec::new();
    let mut verts: Vec<[DVec3; 3]> = Vec::new();
    for (g, geom) in scene.meshes[m].geometries.iter().enumerate() {
        for (p, t) in geom.triangles.iter().enumerate() {
            ids.push([CURRENT_INSTANCE, g as u32, p as u32]);
            verts.push(t.map(|k| DVec3::from(geom.positions[k as usize].map(f64::from))));
        }
    }
    triangle_bvh(&verts, &ids, splits, leaf)
}
