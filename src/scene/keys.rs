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
    /// Every (instance, geometry) with triangles, in key order: its first
    /// key, and its ids.
    segment_first: Vec<u32>,
    segment_ids: Vec<(u32, u32)>,
    /// Per block of `1 << block_shift` keys (and one past the last): the
    /// segment holding its first key, so `decode` looks only at the
    /// segments between a key's block and the next. A binary search over
    /// all 885 of m35's instances took 40-50 ns a hit, a fifth of its
    /// readback; one over the instances of a block and then the
    /// geometries of its mesh (two blocks per instance) cost truck's
    /// Python call at 512x512 1.6 ms of its host work, on all cores.
    block_segment: Vec<u32>,
    block_shift: u32,
}

/// Blocks per segment, enough that most blocks lie within one (a million
/// random keys of m35's triangles, 885 instances, by a throwaway probe:
/// 10.3 ns a decode with two blocks per instance, 11.6 with one block per
/// segment, 3.7 with 16, 2.6 with 64), and at most MOST_BLOCKS blocks
/// (4 MiB of table) however many segments.
const BLOCKS_PER_SEGMENT: u64 = 64;
const MOST_BLOCKS: u64 = 1 << 20;

/// Segments in a block past which `decode` searches them by halves.
const SCAN_SEGMENTS: usize = 8;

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
        let (mut segment_first, mut segment_ids) = (Vec::new(), Vec::new());
        let mut at = 0u64;
        for (i, inst) in scene.instances.iter().enumerate() {
            instance_first.push(u32::try_from(at).ok()?);
            for (g, geom) in scene.meshes[inst.mesh].geometries.iter().enumerate() {
                if !geom.triangles.is_empty() {
                    segment_first.push(u32::try_from(at).ok()?);
                    segment_ids.push((i as u32, g as u32));
                }
                at += geom.triangles.len() as u64;
            }
        }
        // Every key and one past the last fit 32 bits.
        u32::try_from(at).ok()?;
        let blocks_wanted =
            (BLOCKS_PER_SEGMENT * segment_first.len().max(1) as u64).min(MOST_BLOCKS);
        let mut block_shift = 0;
        while at >> block_shift > blocks_wanted {
            block_shift += 1;
        }
        let block_segment = (0..=(at >> block_shift) + 1)
            .map(|b| {
                last_at_or_before(
                    &segment_first,
                    (b << block_shift).min(u32::MAX as u64) as u32,
                ) as u32
            })
            .collect();
        Some(Self {
            instance_first,
            instance_mesh: scene.instances.iter().map(|i| i.mesh as u32).collect(),
            geometry_first,
            segment_first,
            segment_ids,
            block_segment,
            block_shift,
        })
    }

    pub fn key(&self, inst: u32, geom: u32, prim: u32) -> u32 {
        let m = self.instance_mesh[inst as usize] as usize;
        self.instance_first[inst as usize] + self.geometry_first[m][geom as usize] + prim
    }

    /// (instance, geometry, primitive) of `key`, a key of this scene.
    #[inline]
    pub fn decode(&self, key: u32) -> (u32, u32, u32) {
        // The segment holding the key: at or after the one holding its
        // block's first key, at or before the one holding the next
        // block's; most blocks lie within one, and the rest span a few
        // (searched in turn) unless small segments crowd them.
        let b = (key >> self.block_shift) as usize;
        let (lo, hi) = (
            self.block_segment[b] as usize,
            self.block_segment[b + 1] as usize,
        );
        let s = if hi - lo <= SCAN_SEGMENTS {
            let mut s = lo;
            while s < hi && self.segment_first[s + 1] <= key {
                s += 1;
            }
            s
        } else {
            lo + last_at_or_before(&self.segment_first[lo..=hi], key)
        };
        let (i, g) = self.segment_ids[s];
        (i, g, key - self.segment_first[s])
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

    /// A strip of `n` triangles.
    fn tri(n: usize) -> Geometry {
        let vertices: Vec<[f32; 3]> = (0..n + 2)
            .map(|i| [i as f32, (i % 2) as f32, 0.0])
            .collect();
        let triangles: Vec<[u32; 3]> = (0..n as u32).map(|i| [i, i + 1, i + 2]).collect();
        Geometry::new(&vertices, &triangles).unwrap()
    }

    /// Every key of a scene with instances of every size (none, one
    /// triangle, many; one mesh shared) decodes to the ids it was made
    /// from, and keys are dense and in order.
    #[test]
    fn every_key_decodes_to_its_ids() {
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
        assert!(keys.block_shift > 0 && keys.block_segment.len() > 4);
    }

    /// Many one-triangle instances after a large one share a block (the
    /// search by halves), and every key still decodes.
    #[test]
    fn crowded_blocks_decode_by_search() {
        let meshes = vec![
            Mesh {
                name: "big".into(),
                geometries: vec![tri(100_000)],
            },
            Mesh {
                name: "one".into(),
                geometries: vec![tri(1)],
            },
        ];
        let instances = (0..51)
            .map(|k| Instance {
                name: format!("i{k}"),
                mesh: (k > 0) as usize,
                transform: glam::DAffine3::IDENTITY,
            })
            .collect();
        let scene = Scene::new("crowded", meshes, instances).unwrap();
        let keys = KeyTable::new(&scene).unwrap();
        let crowded = keys
            .block_segment
            .windows(2)
            .any(|w| (w[1] - w[0]) as usize > SCAN_SEGMENTS);
        assert!(crowded, "no block holds more than {SCAN_SEGMENTS} segments");
        for k in 0..100_050u32 {
            let want = if k < 100_000 {
                (0, 0, k)
            } else {
                (k - 99_999, 0, 0)
            };
            assert_eq!(keys.decode(k), want, "key {k}");
        }
    }
}
