//! Keys of the stored hit records (src/layout/record.rs): the rank of a
//! triangle in (instance, geometry, primitive) order, and back.

use super::Scene;

/// Keys of the stored hit records (src/layout/record.rs): the rank of a
/// triangle in (instance, geometry, primitive) order, and back.
#[derive(Debug, Clone, Default)]
pub struct KeyTable {
    /// Per scene instance: its first key (a prefix sum of triangles).
    pub(super) instance_first: Vec<u32>,
    instance_mesh: Vec<u32>,
    /// Per mesh, per geometry: its first triangle within the mesh.
    pub(super) geometry_first: Vec<Vec<u32>>,
    /// Per block of `1 << block_shift` keys (and one past the last): the
    /// instance holding its first key, so `decode` searches only the
    /// instances between a key's block and the next (a binary search over
    /// all 885 of m35's took 40-50 ns a hit, a fifth of its readback).
    block_instance: Vec<u32>,
    block_shift: u32,
}

impl KeyTable {
    /// `None` when the scene has 2^32 instanced triangles or more.
    pub fn new(scene: &Scene) -> Option<Self> {
        let geometry_first: Vec<Vec<u32>> = scene
            .meshes
            .iter()
            .map(|m| {
                let mut at = 0u64;
                m.geometries
                    .iter()
                    .map(|g| {
                        let first = at as u32;
                        at += g.triangles.len() as u64;
                        first
                    })
                    .collect()
            })
            .collect();
        let mut instance_first = Vec::with_capacity(scene.instances.len());
        let mut at = 0u64;
        for i in &scene.instances {
            instance_first.push(u32::try_from(at).ok()?);
            at += scene.meshes[i.mesh]
                .geometries
                .iter()
                .map(|g| g.triangles.len() as u64)
                .sum::<u64>();
        }
        // Every key and one past the last fit 32 bits.
        u32::try_from(at).ok()?;
        // About two blocks per instance: most blocks lie within one.
        let blocks_wanted = 2 * instance_first.len().max(1) as u64;
        let mut block_shift = 0;
        while at >> block_shift > blocks_wanted {
            block_shift += 1;
        }
        let block_instance = (0..=(at >> block_shift) + 1)
            .map(|b| {
                last_at_or_before(
                    &instance_first,
                    (b << block_shift).min(u32::MAX as u64) as u32,
                ) as u32
            })
            .collect();
        Some(Self {
            instance_first,
            instance_mesh: scene.instances.iter().map(|i| i.mesh as u32).collect(),
            geometry_first,
            block_instance,
            block_shift,
        })
    }

    pub fn key(&self, inst: u32, geom: u32, prim: u32) -> u32 {
        let m = self.instance_mesh[inst as usize] as usize;
        self.instance_first[inst as usize] + self.geometry_first[m][geom as usize] + prim
    }

    /// (instance, geometry, primitive) of `key`.
    #[inline]
    pub fn decode(&self, key: u32) -> (u32, u32, u32) {
        // The last instance starting at or before the key (instances
        // without triangles share their successor's first key): at or
        // after the one holding the key's block's first key, at or before
        // the one holding the next block's.
        let b = (key >> self.block_shift) as usize;
        let (lo, hi) = (
            self.block_instance[b] as usize,
            self.block_instance[b + 1] as usize,
        );
        // Most blocks lie within one instance, most meshes have one
        // geometry: no search (a hit's decode was 11 ns on shells, one
        // instance of one geometry, a tenth of its Python call's host time).
        let i = if lo == hi {
            lo
        } else {
            lo + last_at_or_before(&self.instance_first[lo..=hi], key)
        };
        let rest = key - self.instance_first[i];
        let firsts = &self.geometry_first[self.instance_mesh[i] as usize];
        let g = if firsts.len() == 1 {
            0
        } else {
            last_at_or_before(firsts, rest)
        };
        (i as u32, g as u32, rest - firsts[g])
    }
}

/// The index of the last of the ascending `firsts` at or before `key` (0
/// when none is).
fn last_at_or_before(firsts: &[u32], key: u32) -> usize {
    firsts.partition_point(|&f| f <= key).max(1) - 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Geometry, Instance, Mesh};

    /// Every key of a scene with instances of every size (none, one
    /// triangle, many; one mesh shared) decodes to the ids it was made
    /// from, and keys are dense and in order.
    #[test]
    fn every_key_decodes_to_its_ids() {
        let tri = |n: usize| {
            let vertices: Vec<[f32; 3]> = (0..n + 2)
                .map(|i| [i as f32, (i % 2) as f32, 0.0])
                .collect();
            let triangles: Vec<[u32; 3]> = (0..n as u32).map(|i| [i, i + 1, i + 2]).collect();
            Geometry::new(&vertices, &triangles).unwrap()
        };
        let mesh = |name: &str, geometries| Mesh {
            name: name.into(),
            geometries,
        };
        let meshes = vec![
            mesh("big", vec![tri(300), tri(1), tri(40)]),
            mesh("one", vec![tri(1)]),
            mesh("none", vec![]),
            mesh("some", vec![tri(7), tri(600)]),
        ];
        let layout = [
            2, 0, 2, 1, 1, 2, 2, 3, 1, 0, 2, 3, 1, 1, 1, 1, 1, 1, 1, 0, 2,
        ];
        let instances = layout
            .iter()
            .map(|&m| Instance {
                name: format!("i{m}"),
                mesh: m,
                transform: glam::DAffine3::IDENTITY,
            })
            .collect();
        let scene = Scene::new("keys", meshes, instances).unwrap();
        let keys = KeyTable::new(&scene).unwrap();
        let mut next = 0u32;
        for (i, inst) in scene.instances.iter().enumerate() {
            for (g, geom) in scene.meshes[inst.mesh].geometries.iter().enumerate() {
                for p in 0..geom.triangles.len() as u32 {
                    let k = keys.key(i as u32, g as u32, p);
                    assert_eq!(k, next);
                    assert_eq!(keys.decode(k), (i as u32, g as u32, p), "key {k}");
                    next += 1;
                }
            }
        }
        assert!(keys.block_shift > 0 && keys.block_instance.len() > 4);
    }
}
