//! The compute backend's own BVH (issue: a hand-written multi-hit kernel
//! beside the driver's): binned-SAH BVH2s built on the host in f64 and
//! stored in f32 with boxes rounded outwards, so a box never misses a
//! triangle it holds. Two forms ([`Instancing`]): one level over every
//! instance's triangles in world space (instances flattened), or two
//! levels: a BVH per mesh in object space under a BVH of the instances,
//! whose leaves move the ray into the mesh's space. Traversed by
//! `shaders/include/bvh.glsl`.

//!
//! Files by job: this one the device records and the [`Bvh`] API; `build`
//! the binned-SAH builder shared by both forms; `spatial` spatial splits;
//! `two_level` the instance level; `walk` the host walk that measures a
//! tree; `wide` the groups of 8 the wide traversal walks. The SAH helpers the build order shares live in `crate::geometry`.

mod build;
pub mod cache;
mod spatial;
#[cfg(test)]
mod tests;
mod two_level;
mod walk;
mod wide;

pub use crate::scene::{Instancing, Leaves, Splits};
pub use walk::BvhWalk;
pub use wide::{WideBvh, WIDE};

use crate::scene::Scene;
use build::triangle_bvh;
use glam::DVec3;
use std::collections::HashMap;

/// The device records of the own BVH (generated from src/layout/shared.rs
/// with bvh.glsl's): nodes, triangles, two-level instances, and the
/// markers a top-level leaf and a mesh tree's triangles carry.
pub use crate::layout::{
    BvhInstance, BvhNode, BvhTri, BVH_CURRENT_INSTANCE as CURRENT_INSTANCE,
    BVH_INSTANCE_LEAF as INSTANCE_LEAF,
};

#[derive(Clone)]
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

impl Bvh {
    /// Builds over every instance's triangles (degenerate ones too: the
    /// triangle test never hits them), on all cores (rayon's pool).
    pub fn new(scene: &Scene, splits: Splits) -> Self {
        Self::new_leaves(scene, splits, build::LEAF)
    }

    /// `new` with leaves of at most `leaf` triangles (1 to 8).
    pub fn new_leaves(scene: &Scene, splits: Splits, leaf: usize) -> Self {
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
        let (nodes, tris) = triangle_bvh(&world, &ids, splits, leaf);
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
    /// for each instance, its mesh BVH's (the flattened node count), plus
    /// one per tree: the wide kernel enters a tree through a group of its
    /// own, a step beside the leaf when the root is one. The kernels end a
    /// traversal past it as a bug (`BvhStatus` in bvh.glsl).
    pub fn max_visits(&self) -> u64 {
        // Nodes of the tree under `root`, stopping at instance leaves, and
        // the step into it.
        let subtree = |root: u32| {
            let (mut n, mut stack) = (1u64, vec![root]);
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
            return self.nodes.len() as u64 + 1;
        }
        let mut mesh_nodes = HashMap::new();
        let meshes: u64 = self
            .instances
            .iter()
            .map(|b| *mesh_nodes.entry(b.root).or_insert_with(|| subtree(b.root)))
            .sum();
        subtree(0) + meshes
    }

    /// The BVH `instancing` asks for, with leaves of at most 4 triangles.
    pub fn build(scene: &Scene, instancing: Instancing, splits: Splits) -> Self {
        Self::build_leaves(scene, instancing, splits, build::LEAF)
    }

    /// `build` with leaves of at most `leaf` triangles (1 to 8;
    /// [`Leaves::triangles`]).
    pub fn build_leaves(
        scene: &Scene,
        instancing: Instancing,
        splits: Splits,
        leaf: usize,
    ) -> Self {
        if instancing.two_level(scene) {
            Self::two_level_leaves(scene, splits, leaf)
        } else {
            Self::new_leaves(scene, splits, leaf)
        }
    }

    /// Whether a ray may meet one triangle in two leaves (spatial splits).
    pub fn repeats(&self) -> bool {
        self.tris.len() > self.triangles
    }
}
