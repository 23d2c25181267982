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
        Some(Self {
            instance_first,
            instance_mesh: scene.instances.iter().map(|i| i.mesh as u32).collect(),
            geometry_first,
        })
    }

    pub fn key(&self, inst: u32, geom: u32, prim: u32) -> u32 {
        let m = self.instance_mesh[inst as usize] as usize;
        self.instance_first[inst as usize] + self.geometry_first[m][geom as usize] + prim
    }

    /// (instance, geometry, primitive) of `key`.
    pub fn decode(&self, key: u32) -> (u32, u32, u32) {
        // The last instance starting at or before the key (instances
        // without triangles share their successor's first key).
        let i = self.instance_first.partition_point(|&f| f <= key).max(1) - 1;
        let rest = key - self.instance_first[i];
        let firsts = &self.geometry_first[self.instance_mesh[i] as usize];
        let g = firsts.partition_point(|&f| f <= rest).max(1) - 1;
        (i as u32, g as u32, rest - firsts[g])
    }
}
