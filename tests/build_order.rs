//! The tracer hands the driver triangles, geometries and instances in its
//! own spatial order and merges parts on request; every hit must still name
//! the caller's instance, geometry and primitive, in every backend and
//! method, and in `trace` output.

mod common;

use common::{assert_validation_silent, backends, ctx, options};
use glam::{DAffine3, DVec3};
use multihit::reference::{compare, Reference};
use multihit::scene::{Geometry, Instance, Mesh};
use multihit::{
    BlasMode, BuildOptions, BuildOrder, MaxHits, Method, Query, Rays, Scene, SortMode, Tracer,
};

/// splitmix64, for shuffles that are the same everywhere.
fn next(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `scene` with the triangles of every geometry in random order and the
/// instances reversed: an input order no builder should have to rely on.
fn shuffled(scene: &Scene, seed: u64) -> Scene {
    let mut s = scene.clone();
    let mut state = seed;
    for m in &mut s.meshes {
        for g in &mut m.geometries {
            for i in (1..g.triangles.len()).rev() {
                let j = (next(&mut state) % (i as u64 + 1)) as usize;
                g.triangles.swap(i, j);
            }
        }
    }
    s.instances.reverse();
    s
}

fn variants() -> Vec<BuildOptions> {
    vec![
        BuildOptions {
            order: BuildOrder::File,
            blas: BlasMode::PerMesh,
            ..Default::default()
        },
        BuildOptions::default(),
        BuildOptions {
            order: BuildOrder::Sah,
            blas: BlasMode::Merged,
            ..Default::default()
        },
        BuildOptions {
            order: BuildOrder::Morton,
            blas: BlasMode::Merged,
            ..Default::default()
        },
    ]
}

#[test]
fn shuffled_scenes_report_the_callers_ids_in_every_build() {
    let ctx = ctx();
    for name in ["shells", "m35"] {
        let scene = shuffled(&Scene::load(&format!("builtin:{name}")).unwrap(), 7);
        let rays = Rays::camera(&scene.camera, 20, 20).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        for build in variants() {
            let tracer = Tracer::with_options(&ctx, &scene, build).unwrap();
            let b = tracer.build_stats();
            if build.order != BuildOrder::File {
                // The driver really saw another order: ids need the map.
                assert!(
                    b.id_table_bytes as usize > 4 * scene.unique_triangle_count(),
                    "{name} {build:?}: {b:?}"
                );
            }
            for backend in backends(&ctx, true) {
                let mut queries = vec![
                    Query {
                        backend,
                        ..Query::default()
                    },
                    Query {
                        backend,
                        sort: SortMode::PostPass,
                        layout: multihit::HitLayout::Soa,
                        max_hits: MaxHits::N(4),
                        ..Query::default()
                    },
                    Query {
                        backend,
                        method: Method::Cull,
                        max_hits: MaxHits::N(2),
                        ..Query::default()
                    },
                ];
                if backend == multihit::Backend::Pipeline {
                    queries.push(Query::first_hit());
                }
                for q in queries {
                    let hits = tracer.trace(&rays, &q).unwrap();
                    let c = compare(&hits, &reference, options(&q));
                    assert!(
                        c.exact(),
                        "{name} {build:?} {}: {:.2}% exact\n{}",
                        q.label(),
                        c.exact_percent(),
                        c.examples.join("\n")
                    );
                }
            }
        }
    }
    assert_validation_silent(&ctx);
}

/// Single-use parts, one mesh used twice; merged parts carry their
/// instance's transform in the BLAS, so moving them rebuilds that BLAS.
fn parts() -> Scene {
    let quad = |x: f32| {
        Geometry::new(
            &[
                [x, 0.0, 0.0],
                [x + 1.0, 0.0, 0.0],
                [x, 1.0, 0.0],
                [x + 1.0, 1.0, 0.0],
            ],
            &[[0, 1, 2], [1, 3, 2]],
        )
        .unwrap()
    };
    let meshes: Vec<Mesh> = (0..6)
        .map(|k| Mesh {
            name: format!("part{k}"),
            geometries: vec![quad(0.0), quad(2.0)],
        })
        .collect();
    let mut instances: Vec<Instance> = (0..5)
        .map(|k| Instance {
            name: format!("part{k}"),
            mesh: k,
            transform: DAffine3::from_translation(DVec3::new(0.0, 0.0, 0.4 * k as f64)),
        })
        .collect();
    instances.push(Instance {
        name: "part5 again".into(),
        mesh: 4,
        transform: DAffine3::from_translation(DVec3::new(0.5, 0.5, 3.0)),
    });
    instances.push(Instance {
        name: "part5".into(),
        mesh: 5,
        transform: DAffine3::from_rotation_x(0.3),
    });
    Scene::new("parts", meshes, instances).unwrap()
}

#[test]
fn merged_parts_follow_moved_instances() {
    let ctx = ctx();
    let mut scene = parts();
    let merged = BuildOptions {
        order: BuildOrder::Median,
        blas: BlasMode::Merged,
        ..Default::default()
    };
    let mut tracer = Tracer::with_options(&ctx, &scene, merged).unwrap();
    assert_eq!(tracer.build_stats().blas_mode, "merged");
    // Parts 0..3, 5 merged into one BLAS; mesh 4 (used twice) on its own.
    assert_eq!(tracer.build_stats().blas_count, 2);
    assert_eq!(tracer.build_stats().tlas_instance_count, 3);
    let rays = Rays::camera(&scene.camera, 24, 24).unwrap();
    let q = Query::default();
    let check = |scene: &Scene, tracer: &Tracer, what: &str| {
        let hits = tracer.trace(&rays, &q).unwrap();
        let c = compare(&hits, &Reference::new(scene).trace(&rays), options(&q));
        assert!(c.exact(), "{what}: {}", c.examples.join("\n"));
        assert!(hits.hits.len() > 100, "{what}: {} hits", hits.hits.len());
    };
    check(&scene, &tracer, "built");
    let moved: Vec<DAffine3> = scene
        .instances
        .iter()
        .enumerate()
        .map(|(k, i)| {
            DAffine3::from_translation(DVec3::new(0.1 * k as f64, 0.0, 0.0)) * i.transform
        })
        .collect();
    tracer.update_transforms(&moved).unwrap();
    for (inst, t) in scene.instances.iter_mut().zip(&moved) {
        inst.transform = *t;
    }
    check(&scene, &tracer, "moved");
    assert_validation_silent(&ctx);
}
