//! How a scene becomes acceleration structures: which BLASes hold which
//! geometries in which order, the TLAS entries in which order, and the id
//! table that maps the driver's indices back to the caller's
//! (`caller_ids` in shaders/include/multihit.glsl). CPU only and
//! deterministic; `Tracer::new` uploads and builds what it says.

use super::keys::KeyTable;
use super::options::{BlasMode, BuildOptions};
use super::Scene;
use glam::{DAffine3, DVec3};
use std::time::Instant;

/// One geometry of a planned BLAS: mesh geometry `geom` of `mesh`, with the
/// transform of scene instance `instance` applied by the builder (merged
/// BLASes) or none (per-mesh BLASes, placed by their TLAS instance).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlannedGeometry {
    pub mesh: usize,
    pub geom: usize,
    pub instance: Option<usize>,
}

/// One TLAS entry: `blas` placed by scene instance `instance`'s transform
/// (per-mesh), or at the identity (a merged BLAS). Its position in
/// [`BuildPlan::entries`] is its custom index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlannedEntry {
    pub blas: usize,
    pub instance: Option<usize>,
}

#[derive(Debug, Clone)]
pub struct BuildPlan {
    pub options: BuildOptions,
    /// The BLAS mode used (`Auto` resolved) and why.
    pub blas_mode: BlasMode,
    pub reason: String,
    /// Per mesh, per geometry: the build order (`order[k]` = the caller's
    /// triangle at build position k), or `None` for the caller's order.
    pub permutations: Vec<Vec<Option<Vec<u32>>>>,
    pub blases: Vec<Vec<PlannedGeometry>>,
    pub entries: Vec<PlannedEntry>,
    /// 32-bit words, laid out as `caller_ids` reads them.
    pub id_table: Vec<u32>,
    pub keys: KeyTable,
    /// Host time spent computing the orders.
    pub order_ms: f64,
}

/// Limits of one BLAS (VkPhysicalDeviceAccelerationStructurePropertiesKHR).
#[derive(Debug, Clone, Copy)]
pub struct BlasLimits {
    pub max_geometries: u64,
    pub max_primitives: u64,
    /// TLAS instances.
    pub max_instances: u64,
}

fn transform_box(t: &DAffine3, (lo, hi): (DVec3, DVec3)) -> (DVec3, DVec3) {
    let mut out = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for k in 0..8 {
        let c = DVec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        );
        let p = t.transform_point3(c);
        out = (out.0.min(p), out.1.max(p));
    }
    out
}

pub(super) fn triangle_boxes(g: &super::Geometry) -> Vec<(DVec3, DVec3)> {
    g.triangles
        .iter()
        .map(|t| {
            let p = t.map(|i| DVec3::from(g.positions[i as usize].map(f64::from)));
            (p[0].min(p[1]).min(p[2]), p[0].max(p[1]).max(p[2]))
        })
        .collect()
}

fn union(boxes: &[(DVec3, DVec3)]) -> (DVec3, DVec3) {
    boxes.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(l, h), b| (l.min(b.0), h.max(b.1)),
    )
}

const IDENTITY_MAP: u32 = u32::MAX;

impl BuildPlan {
    /// The rule `BlasMode::Auto` follows.
    /// Measured on lavapipe 25.0.7 (bench's build table, and
    /// `cargo run --release --example merge_parts`): with the parts in a
    /// spatial order, one BLAS per mesh traced faster than merging on every
    /// scene tried (the five BRL-CAD models, synthetic scenes of 100 to 3000
    /// parts of 8 to 800 triangles), by 1.1-1.8x.
    pub const AUTO_RULE: &'static str = "one BLAS per mesh, unless the scene has more instances \
        than the device's maxInstanceCount: then the meshes used by one instance each are merged \
        (BLASes cut at the device's geometry and primitive limits)";

    pub fn new(scene: &Scene, options: BuildOptions, limits: BlasLimits) -> Self {
        let start = Instant::now();
        let order = options.order;
        // Parts (BLAS geometries, merged parts, TLAS entries) by their own
        // order: see BuildOrder::parts.
        let parts_order = order.parts();
        // Per mesh geometry: triangle boxes (mesh space), build order, box.
        let mut permutations = Vec::with_capacity(scene.meshes.len());
        let mut geom_boxes = Vec::with_capacity(scene.meshes.len());
        for m in &scene.meshes {
            let mut perms = Vec::with_capacity(m.geometries.len());
            let mut gb = Vec::with_capacity(m.geometries.len());
            for g in &m.geometries {
                let boxes = triangle_boxes(g);
                let p = order.permutation(&boxes);
                let identity = p.iter().enumerate().all(|(k, &i)| k as u32 == i);
                perms.push((!identity).then_some(p));
                gb.push(union(&boxes));
            }
            permutations.push(perms);
            geom_boxes.push(gb);
        }
        let mut uses = vec![0usize; scene.meshes.len()];
        for inst in &scene.instances {
            uses[inst.mesh] += 1;
        }
        let has_tris =
            |mesh: usize, geom: usize| !scene.meshes[mesh].geometries[geom].triangles.is_empty();
        let single_use: Vec<usize> = (0..scene.instances.len())
            .filter(|&i| {
                let m = scene.instances[i].mesh;
                uses[m] == 1 && (0..scene.meshes[m].geometries.len()).any(|g| has_tris(m, g))
            })
            .collect();
        let (blas_mode, reason) = match options.blas {
            BlasMode::Auto if scene.instances.len() as u64 > limits.max_instances => (
                BlasMode::Merged,
                format!(
                    "auto: {} instances, over maxInstanceCount {}",
                    scene.instances.len(),
                    limits.max_instances
                ),
            ),
            BlasMode::Auto => (
                BlasMode::PerMesh,
                "auto: per mesh traces faster here".to_string(),
            ),
            m => (m, "requested".to_string()),
        };

        let mut blases: Vec<Vec<PlannedGeometry>> = Vec::new();
        // (entry, world box) before the TLAS order.
        let mut entries: Vec<(PlannedEntry, (DVec3, DVec3))> = Vec::new();
        let merged: Vec<usize> = if blas_mode == BlasMode::Merged {
            single_use
        } else {
            Vec::new()
        };
        let mut is_merged = vec![false; scene.instances.len()];
        for &i in &merged {
            is_merged[i] = true;
        }
        // Per-mesh BLASes, made once per mesh that a non-merged instance uses.
        let mut blas_of_mesh: Vec<Option<usize>> = vec![None; scene.meshes.len()];
        let mut mesh_box: Vec<(DVec3, DVec3)> =
            vec![(DVec3::ZERO, DVec3::ZERO); scene.meshes.len()];
        for (i, inst) in scene.instances.iter().enumerate() {
            if is_merged[i] {
                continue;
            }
            let m = inst.mesh;
            if blas_of_mesh[m].is_none() {
                let geoms: Vec<usize> = (0..scene.meshes[m].geometries.len())
                    .filter(|&g| has_tris(m, g))
                    .collect();
                if geoms.is_empty() {
                    continue;
                }
                let boxes: Vec<_> = geoms.iter().map(|&g| geom_boxes[m][g]).collect();
                let perm = parts_order.permutation(&boxes);
                blases.push(
                    perm.iter()
                        .map(|&k| PlannedGeometry {
                            mesh: m,
                            geom: geoms[k as usize],
                            instance: None,
                        })
                        .collect(),
                );
                blas_of_mesh[m] = Some(blases.len() - 1);
                mesh_box[m] = union(&boxes);
            }
            let b = blas_of_mesh[m].expect("set above");
            entries.push((
                PlannedEntry {
                    blas: b,
                    instance: Some(i),
                },
                transform_box(&inst.transform, mesh_box[m]),
            ));
        }
        // Merged BLASes: every (instance, geometry) part in spatial order,
        // cut where a BLAS would pass the device's limits.
        if !merged.is_empty() {
            let mut parts: Vec<(PlannedGeometry, (DVec3, DVec3), u64)> = Vec::new();
            for &i in &merged {
                let inst = &scene.instances[i];
                let m = inst.mesh;
                for (g, (geom, b)) in scene.meshes[m]
                    .geometries
                    .iter()
                    .zip(&geom_boxes[m])
                    .enumerate()
                {
                    if !geom.triangles.is_empty() {
                        parts.push((
                            PlannedGeometry {
                                mesh: m,
                                geom: g,
                                instance: Some(i),
                            },
                            transform_box(&inst.transform, *b),
                            geom.triangles.len() as u64,
                        ));
                    }
                }
            }
            let boxes: Vec<_> = parts.iter().map(|p| p.1).collect();
            let perm = parts_order.permutation(&boxes);
            let mut current: Vec<PlannedGeometry> = Vec::new();
            let mut current_box: Vec<(DVec3, DVec3)> = Vec::new();
            let mut prims = 0u64;
            let mut flush = |current: &mut Vec<PlannedGeometry>,
                             current_box: &mut Vec<(DVec3, DVec3)>,
                             blases: &mut Vec<Vec<PlannedGeometry>>| {
                if current.is_empty() {
                    return;
                }
                blases.push(std::mem::take(current));
                entries.push((
                    PlannedEntry {
                        blas: blases.len() - 1,
                        instance: None,
                    },
                    union(current_box),
                ));
                current_box.clear();
            };
            for &k in &perm {
                let (g, b, n) = parts[k as usize];
                if !current.is_empty()
                    && (current.len() as u64 >= limits.max_geometries
                        || prims + n > limits.max_primitives)
                {
                    flush(&mut current, &mut current_box, &mut blases);
                    prims = 0;
                }
                current.push(g);
                current_box.push(b);
                prims += n;
            }
            flush(&mut current, &mut current_box, &mut blases);
        }
        let boxes: Vec<_> = entries.iter().map(|e| e.1).collect();
        let entries: Vec<PlannedEntry> = parts_order
            .permutation(&boxes)
            .iter()
            .map(|&k| entries[k as usize].0)
            .collect();

        let keys = KeyTable::new(scene).unwrap_or_default();
        let id_table = id_table(scene, &keys, &permutations, &blases, &entries);
        Self {
            keys,
            options,
            blas_mode,
            reason,
            permutations,
            blases,
            entries,
            id_table,
            order_ms: start.elapsed().as_secs_f64() * 1e3,
        }
    }

    /// The caller's (instance, geometry, primitive) of a driver hit, as
    /// `caller_ids` computes it on the device (for tests).
    pub fn caller_ids(&self, custom: u32, geometry: u32, primitive: u32) -> (u32, u32, u32) {
        let w = &self.id_table;
        let e_inst = w[4 + 2 * custom as usize];
        let e_src = w[5 + 2 * custom as usize];
        let s = w[0] as usize + 4 * (e_src + geometry) as usize;
        let map = w[s + 2];
        let prim = if map == IDENTITY_MAP {
            primitive
        } else {
            w[w[1] as usize + map as usize + primitive as usize]
        };
        (e_inst + w[s], w[s + 1], prim)
    }

    /// The key `caller_ids` computes on the device for the caller's ids.
    pub fn device_key(&self, scene: &Scene, inst: u32, geom: u32, prim: u32) -> u32 {
        let w = &self.id_table;
        let mut entry = 0usize;
        for m in &scene.meshes[..scene.instances[inst as usize].mesh] {
            entry += m.geometries.len();
        }
        entry += geom as usize;
        w[w[2] as usize + inst as usize] + w[w[3] as usize + 2 * entry] + prim
    }
}

fn id_table(
    scene: &Scene,
    keys: &KeyTable,
    permutations: &[Vec<Option<Vec<u32>>>],
    blases: &[Vec<PlannedGeometry>],
    entries: &[PlannedEntry],
) -> Vec<u32> {
    // Map offsets per mesh geometry.
    let mut maps: Vec<u32> = Vec::new();
    let mut map_of: Vec<Vec<u32>> = Vec::with_capacity(permutations.len());
    for perms in permutations {
        map_of.push(
            perms
                .iter()
                .map(|p| match p {
                    Some(p) => {
                        let at = maps.len() as u32;
                        maps.extend_from_slice(p);
                        at
                    }
                    None => IDENTITY_MAP,
                })
                .collect(),
        );
    }
    let mut sources: Vec<u32> = Vec::new();
    let mut first_source = Vec::with_capacity(blases.len());
    for b in blases {
        first_source.push((sources.len() / 4) as u32);
        for g in b {
            sources.extend_from_slice(&[
                g.instance.map_or(0, |i| i as u32),
                g.geom as u32,
                map_of[g.mesh][g.geom],
                0,
            ]);
        }
    }
    // Per geometry-table entry (meshes in order, their geometries in
    // order): first triangle within the mesh, triangle count.
    let mut geometries: Vec<u32> = Vec::new();
    for (m, mesh) in scene.meshes.iter().enumerate() {
        for (g, geom) in mesh.geometries.iter().enumerate() {
            geometries.push(keys.geometry_first.get(m).map_or(0, |f| f[g]));
            geometries.push(geom.triangles.len() as u32);
        }
    }
    let header = 4 + 2 * entries.len();
    // Sources start on a 4-word boundary.
    let s0 = header.next_multiple_of(4);
    let m0 = s0 + sources.len();
    let k0 = m0 + maps.len();
    let g0 = k0 + keys.instance_first.len();
    let mut w = Vec::with_capacity(g0 + geometries.len());
    w.extend_from_slice(&[s0 as u32, m0 as u32, k0 as u32, g0 as u32]);
    for e in entries {
        w.push(e.instance.map_or(0, |i| i as u32));
        w.push(first_source[e.blas]);
    }
    w.resize(s0, 0);
    w.extend_from_slice(&sources);
    w.extend_from_slice(&maps);
    w.extend_from_slice(&keys.instance_first);
    w.extend_from_slice(&geometries);
    w
}

#[cfg(test)]
mod tests {
    use super::super::order::BuildOrder;
    use super::*;
    use crate::scene::{builtin_scene, Geometry, Instance, Mesh};

    const LIMITS: BlasLimits = BlasLimits {
        max_geometries: 1 << 24,
        max_primitives: 1 << 29,
        max_instances: 1 << 24,
    };

    /// Every driver index (entry, BLAS geometry, build position) maps to a
    /// distinct caller triangle, and every caller triangle is reached.
    fn check_bijection(scene: &Scene, plan: &BuildPlan) {
        let mut seen = std::collections::HashSet::new();
        for (c, e) in plan.entries.iter().enumerate() {
            for (g, pg) in plan.blases[e.blas].iter().enumerate() {
                let n = scene.meshes[pg.mesh].geometries[pg.geom].triangles.len();
                for p in 0..n as u32 {
                    let (i, geom, prim) = plan.caller_ids(c as u32, g as u32, p);
                    assert_eq!(scene.instances[i as usize].mesh, pg.mesh);
                    assert_eq!(geom as usize, pg.geom);
                    assert!((prim as usize) < n);
                    assert!(seen.insert((i, geom, prim)), "{:?} twice", (i, geom, prim));
                    // The device's key decodes back to the same ids.
                    let key = plan.device_key(scene, i, geom, prim);
                    assert_eq!(key, plan.keys.key(i, geom, prim));
                    assert_eq!(plan.keys.decode(key), (i, geom, prim));
                }
            }
        }
        assert_eq!(seen.len(), scene.instance_triangle_count());
    }

    fn parts_scene() -> Scene {
        // Three single-use meshes (one with two geometries and one empty),
        // and one mesh used twice.
        let tri = |x: f32| {
            Geometry::new(
                &[
                    [x, 0.0, 0.0],
                    [x + 1.0, 0.0, 0.0],
                    [x, 1.0, 0.0],
                    [x + 1.0, 1.0, 0.5],
                ],
                &[[0, 1, 2], [1, 3, 2]],
            )
            .unwrap()
        };
        let meshes = vec![
            Mesh {
                name: "a".into(),
                geometries: vec![tri(5.0), Geometry::default(), tri(0.0)],
            },
            Mesh {
                name: "b".into(),
                geometries: vec![tri(2.0)],
            },
            Mesh {
                name: "c".into(),
                geometries: vec![tri(-3.0)],
            },
            Mesh {
                name: "shared".into(),
                geometries: vec![tri(1.0)],
            },
        ];
        let at = |m: usize, x: f64| Instance {
            name: format!("{m}@{x}"),
            mesh: m,
            transform: DAffine3::from_translation(DVec3::new(x, 0.0, 0.0)),
        };
        let instances = vec![at(3, 9.0), at(0, 0.0), at(3, -9.0), at(1, 0.0), at(2, 0.0)];
        Scene::new("parts", meshes, instances).unwrap()
    }

    #[test]
    fn ids_map_back_in_every_mode() {
        let scenes = [
            parts_scene(),
            builtin_scene("soup").unwrap(),
            builtin_scene("grid").unwrap(),
        ];
        for scene in &scenes {
            for order in [
                BuildOrder::File,
                BuildOrder::Morton,
                BuildOrder::Median,
                BuildOrder::Sah,
            ] {
                for blas in [BlasMode::PerMesh, BlasMode::Merged, BlasMode::Auto] {
                    let plan = BuildPlan::new(
                        scene,
                        BuildOptions {
                            order,
                            blas,
                            ..Default::default()
                        },
                        LIMITS,
                    );
                    check_bijection(scene, &plan);
                }
            }
        }
    }

    #[test]
    fn merging_follows_uses_and_limits() {
        let scene = parts_scene();
        let options = BuildOptions {
            order: BuildOrder::Median,
            blas: BlasMode::Auto,
            ..Default::default()
        };
        let plan = BuildPlan::new(&scene, options, LIMITS);
        assert_eq!(plan.blas_mode, BlasMode::PerMesh);
        // Auto merges when the instances do not fit the TLAS.
        let few = BlasLimits {
            max_instances: 4,
            ..LIMITS
        };
        let plan = BuildPlan::new(&scene, options, few);
        assert_eq!(plan.blas_mode, BlasMode::Merged);
        // One merged BLAS of 4 parts + the shared mesh's BLAS; 1 + 2 entries.
        assert_eq!(plan.blases.len(), 2);
        assert_eq!(plan.entries.len(), 3);
        let merged = plan
            .blases
            .iter()
            .find(|b| b.len() == 4)
            .expect("merged BLAS");
        assert!(merged.iter().all(|g| g.instance.is_some()));
        // A geometry limit of 3 cuts the merged parts into two BLASes.
        let small = BlasLimits {
            max_geometries: 3,
            ..few
        };
        let plan = BuildPlan::new(&scene, options, small);
        assert_eq!(plan.blases.len(), 3);
        check_bijection(&scene, &plan);
        // So does a primitive limit of 5 (parts of 2 triangles each).
        let small = BlasLimits {
            max_geometries: 100,
            max_primitives: 5,
            ..few
        };
        let plan = BuildPlan::new(&scene, options, small);
        assert_eq!(plan.blases.len(), 3);
        check_bijection(&scene, &plan);
        let per_mesh = BuildPlan::new(
            &scene,
            BuildOptions {
                blas: BlasMode::PerMesh,
                ..options
            },
            LIMITS,
        );
        assert_eq!(per_mesh.blases.len(), 4);
        assert_eq!(per_mesh.entries.len(), 5);
    }

    #[test]
    fn file_order_needs_no_maps() {
        let scene = builtin_scene("soup").unwrap();
        let plan = BuildPlan::new(
            &scene,
            BuildOptions {
                order: BuildOrder::File,
                blas: BlasMode::PerMesh,
                ..Default::default()
            },
            LIMITS,
        );
        assert!(plan.permutations.iter().flatten().all(|p| p.is_none()));
        let sorted = BuildPlan::new(&scene, BuildOptions::default(), LIMITS);
        assert!(sorted.permutations[0][0].is_some());
        assert_eq!(sorted.id_table.len(), plan.id_table.len() + 100_000);
        // Keys are the triangles' ranks in (instance, geometry, primitive) order.
        let parts = parts_scene();
        let keys = KeyTable::new(&parts).unwrap();
        let mut all = Vec::new();
        for (i, inst) in parts.instances.iter().enumerate() {
            for (g, geom) in parts.meshes[inst.mesh].geometries.iter().enumerate() {
                for p in 0..geom.triangles.len() as u32 {
                    all.push(keys.key(i as u32, g as u32, p));
                }
            }
        }
        assert_eq!(all, (0..all.len() as u32).collect::<Vec<_>>());
    }
}
