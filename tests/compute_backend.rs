//! The compute backend: the gather body over the library's own BVH. Same
//! hits as the CPU reference, hit by hit, on the built-in and stress scenes,
//! for keep-N, all hits and culling in every layout and sort, with both
//! traversal kernels (per lane and subgroup packets).

mod common;

use common::{assert_exact_list, assert_validation_silent, ctx};
use multihit::bvh::{Instancing, Splits};
use multihit::reference::Reference;
use multihit::scene::{stress_case, stress_names};
use multihit::verify::stress::{run_case, stress_queries};
use multihit::verify::ReferenceSample;
use multihit::{
    with_traversals, Backend, BuildOptions, HitLayout, MaxHits, Method, Query, Rays, Scene,
    SortMode, Tracer, Traversal,
};

/// The kernels this device runs; a device without packet or wide support
/// must say so in the error, not run something else.
fn traversals() -> Vec<Traversal> {
    let mut out = vec![Traversal::Lane];
    for (t, name) in [
        (Traversal::Packet, "packet traversal"),
        (Traversal::Wide, "wide traversal"),
    ] {
        match t.resolve(ctx().info(), true) {
            Ok(_) => out.push(t),
            Err(e) => assert!(e.to_string().contains(name), "{e}"),
        }
    }
    out
}

/// Every hit, on the compute backend with `traversal`.
fn compute_all_hits(traversal: Traversal) -> Query {
    Query {
        backend: Backend::Compute,
        traversal,
        ..Query::default()
    }
}

fn tracer(scene: &Scene) -> Tracer {
    let options = BuildOptions {
        own_bvh: true,
        ..Default::default()
    };
    Tracer::with_options(&ctx(), scene, options).unwrap()
}

#[test]
fn compute_backend_matches_the_reference_on_the_builtin_scenes() {
    for name in ["shells", "sheets", "soup", "grid", "m35", "havoc"] {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        // sheets (one mesh, 16 instances) gets two levels, the rest one.
        let t = tracer(&scene);
        assert_eq!(
            t.build_stats().own_bvh_levels,
            if name == "sheets" { 2 } else { 1 }
        );
        assert!(t.build_stats().own_bvh_bytes > 0);
        // Not a multiple of the 8x8 tile: packets with lanes that have no ray.
        let rays = Rays::camera(&scene.camera, 23, 21).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        for layout in [HitLayout::Aos, HitLayout::Soa] {
            for (method, sort, max_hits) in [
                (Method::Gather, SortMode::Progressive, MaxHits::All),
                (Method::Gather, SortMode::PostPass, MaxHits::N(4)),
                (Method::Gather, SortMode::None, MaxHits::All),
                (Method::Gather, SortMode::Host, MaxHits::All),
                (Method::Cull, SortMode::Progressive, MaxHits::N(1)),
                (Method::Cull, SortMode::PostPass, MaxHits::N(4)),
            ] {
                for traversal in traversals() {
                    let q = Query {
                        backend: Backend::Compute,
                        method,
                        layout,
                        sort,
                        max_hits,
                        traversal,
                        ..Query::default()
                    };
                    let hits = t.trace(&rays, &q).unwrap();
                    assert_exact_list(&format!("{name} {}", q.label()), &hits, &reference, &q);
                }
            }
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn compute_backend_is_exact_on_the_stress_scenes() {
    for name in stress_names().iter().filter(|n| **n != "stress-deep") {
        let case = stress_case(name).unwrap();
        let t = tracer(&case.scene);
        let reference = ReferenceSample::new(&case.scene, &case.rays, usize::MAX);
        let queries: Vec<Query> = with_traversals(
            stress_queries(&[Backend::Compute], reference.max_crossings()),
            &traversals(),
        )
        .into_iter()
        .filter(|q| q.backend == Backend::Compute)
        .collect();
        assert!(queries.len() >= 8, "{name}: {}", queries.len());
        for r in run_case(&t, &case, &reference, &queries, |_| {}).unwrap() {
            assert!(
                r.ok(),
                "{name} {}: {:.2}% exact, parity {}/{}",
                r.config,
                r.accuracy.exact_percent,
                r.parity_errors,
                r.parity_checked
            );
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn two_level_bvh_is_exact_on_instanced_and_stress_scenes() {
    let options = BuildOptions {
        own_bvh: true,
        instancing: Instancing::TwoLevel,
        ..Default::default()
    };
    for name in ["grid", "m35"] {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let t = Tracer::with_options(&ctx(), &scene, options).unwrap();
        assert_eq!(t.build_stats().own_bvh_levels, 2);
        let rays = Rays::camera(&scene.camera, 23, 21).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        for traversal in traversals() {
            for (method, max_hits) in [
                (Method::Gather, MaxHits::All),
                (Method::Cull, MaxHits::N(2)),
                (Method::NextHit, MaxHits::N(3)),
            ] {
                let q = Query {
                    backend: Backend::Compute,
                    method,
                    max_hits,
                    traversal,
                    ..Query::default()
                };
                let hits = t.trace(&rays, &q).unwrap();
                assert_exact_list(
                    &format!("{name} two-level {}", q.label()),
                    &hits,
                    &reference,
                    &q,
                );
            }
        }
    }
    // Coincident and coplanar instances, mirrored ones, 10,000 layers.
    for name in [
        "stress-coplanar",
        "stress-degenerate",
        "stress-edges",
        "stress-deep",
    ] {
        let case = stress_case(name).unwrap();
        let t = Tracer::with_options(&ctx(), &case.scene, options).unwrap();
        let reference = ReferenceSample::new(&case.scene, &case.rays, usize::MAX);
        let queries: Vec<Query> = with_traversals(
            stress_queries(&[Backend::Compute], reference.max_crossings()),
            &traversals(),
        )
        .into_iter()
        .filter(|q| q.backend == Backend::Compute && q.method != Method::EpsRetrace)
        .collect();
        for r in run_case(&t, &case, &reference, &queries, |_| {}).unwrap() {
            assert!(
                r.ok(),
                "{name} two-level {}: {:.2}% exact",
                r.config,
                r.accuracy.exact_percent
            );
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn shared_tiles_give_the_hits_of_one_tile_per_workgroup() {
    // On a CPU device workgroups share out tiles; GPUs trace one each.
    let scene = Scene::load("builtin:m35").unwrap();
    let rays = Rays::camera(&scene.camera, 37, 19).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    let shared = tracer(&scene);
    let mut own = tracer(&scene);
    own.set_tile_sharing(false);
    let mut queries = Vec::new();
    for traversal in traversals() {
        for method in [Method::Gather, Method::Cull, Method::NextHit] {
            queries.push(Query {
                backend: Backend::Compute,
                method,
                max_hits: MaxHits::N(4),
                traversal,
                ..Query::default()
            });
        }
    }
    if ctx().info().ray_query {
        queries.push(Query {
            backend: Backend::RayQuery,
            ..Query::default()
        });
    }
    for q in &queries {
        let a = shared.trace(&rays, q).unwrap();
        let b = own.trace(&rays, q).unwrap();
        assert_exact_list(&format!("shared tiles {}", q.label()), &a, &reference, q);
        assert_eq!(a.hits, b.hits, "{}", q.label());
        assert_eq!(a.offsets, b.offsets, "{}", q.label());
    }
    assert_validation_silent(&ctx());
}

#[test]
fn spatial_splits_give_the_hits_of_object_splits_and_no_repeats() {
    // m35's slivers get split: rays meet many triangles in two leaves.
    let scene = Scene::load("builtin:m35").unwrap();
    let rays = Rays::camera(&scene.camera, 40, 32).unwrap();
    let reference = Reference::new(&scene).trace(&rays);
    let spatial = tracer(&scene);
    let stats = spatial.build_stats();
    assert!(stats.own_bvh_references > stats.own_bvh_triangles);
    let object = Tracer::with_options(
        &ctx(),
        &scene,
        BuildOptions {
            own_bvh: true,
            splits: Splits::Object,
            ..Default::default()
        },
    )
    .unwrap();
    let stats = object.build_stats();
    assert_eq!(stats.own_bvh_references, stats.own_bvh_triangles);
    for traversal in traversals() {
        // Unmerged, so only the repeat rule drops a triangle met twice.
        for merge in [false, true] {
            for (method, sort, max_hits) in [
                (Method::Gather, SortMode::Progressive, MaxHits::All),
                (Method::Gather, SortMode::None, MaxHits::All),
                (Method::Gather, SortMode::Host, MaxHits::All),
                (Method::Gather, SortMode::PostPass, MaxHits::N(3)),
                (Method::Cull, SortMode::Progressive, MaxHits::N(2)),
                (Method::Cull, SortMode::None, MaxHits::N(2)),
            ] {
                let q = Query {
                    backend: Backend::Compute,
                    method,
                    sort,
                    max_hits,
                    traversal,
                    merge,
                    ..Query::default()
                };
                let a = spatial.trace(&rays, &q).unwrap();
                assert_exact_list(&format!("spatial {}", q.label()), &a, &reference, &q);
                if sort != SortMode::None {
                    // The same triangles, t and order as object splits.
                    let b = object.trace(&rays, &q).unwrap();
                    assert_eq!(a.hits, b.hits, "{}", q.label());
                    assert_eq!(a.offsets, b.offsets, "{}", q.label());
                }
            }
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn culling_keeps_the_records_of_keep_n_without_a_probe() {
    // The own BVH culls at the N-th stored hit plus the probe's interval
    // (gather.comp), so it must keep the very records keep-N keeps,
    // including which triangle of a shared edge or vertex stands for the
    // crossing (the lowest primitive id) when it is the N-th.
    let mut cases: Vec<(String, Scene, Rays)> = Vec::new();
    for name in ["grid", "m35"] {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let rays = Rays::camera(&scene.camera, 32, 24).unwrap();
        cases.push((name.into(), scene, rays));
    }
    for name in ["stress-edges", "stress-coplanar", "stress-layers"] {
        let c = stress_case(name).unwrap();
        cases.push((name.into(), c.scene, c.rays));
    }
    for (name, scene, rays) in &cases {
        let t = tracer(scene);
        for traversal in traversals() {
            for n in [1, 2, 3, 5] {
                for sort in [SortMode::Progressive, SortMode::PostPass] {
                    let q = |method| Query {
                        backend: Backend::Compute,
                        method,
                        sort,
                        max_hits: MaxHits::N(n),
                        traversal,
                        ..Query::default()
                    };
                    let cull = t.trace(rays, &q(Method::Cull)).unwrap();
                    let keep = t.trace(rays, &q(Method::Gather)).unwrap();
                    let label = format!("{name} {}", q(Method::Cull).label());
                    if let Some(i) = (0..keep.len()).find(|&i| cull.ray(i) != keep.ray(i)) {
                        panic!(
                            "{label}: ray {i}\n  cull {:?}\n  keep {:?}",
                            cull.ray(i),
                            keep.ray(i)
                        );
                    }
                    assert!(cull.stats.iter().all(|s| s.passes == 1), "{label}: probed");
                }
            }
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn a_traversal_past_the_step_guard_is_an_error() {
    // The guard: one visit per node and instance entry, the flattened size,
    // and the step into each tree.
    let sheets = Scene::load("builtin:sheets").unwrap();
    let two = multihit::bvh::Bvh::build(&sheets, Instancing::TwoLevel, Splits::Spatial);
    let flat = multihit::bvh::Bvh::build(&sheets, Instancing::Flatten, Splits::Spatial);
    assert_eq!(flat.max_visits(), flat.nodes.len() as u64 + 1);
    assert!(two.max_visits() < two.nodes.len() as u64 * sheets.instances.len() as u64);
    assert!(two.max_visits() > two.nodes.len() as u64);
    let scene = Scene::load("builtin:shells").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let mut t = tracer(&scene);
    t.set_traversal_step_limit(Some(3));
    for traversal in traversals() {
        for method in [Method::Gather, Method::NextHit] {
            let q = Query {
                backend: Backend::Compute,
                method,
                traversal,
                ..Query::default()
            };
            let e = t.trace(&rays, &q).unwrap_err();
            assert!(matches!(e, multihit::Error::Traversal(_)), "{e}");
            assert!(e.to_string().contains("more than 3 steps"), "{e}");
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn compute_backend_needs_its_bvh() {
    let scene = Scene::load("builtin:grid").unwrap();
    let plain = Tracer::new(&ctx(), &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 8, 8).unwrap();
    let q = Query {
        backend: Backend::Compute,
        ..Query::default()
    };
    let e = plain.trace(&rays, &q).unwrap_err().to_string();
    assert!(e.contains("own_bvh"), "{e}");
}

/// A tracer without the driver's BVH: the compute backend's hits are the
/// same as a full tracer's (also after moving instances), no BLAS is
/// built, and the driver's backends are refused by name.
#[test]
fn a_compute_only_tracer_traces_the_same_hits_and_refuses_the_driver_backends() {
    let scene = Scene::load("builtin:sheets").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let full = tracer(&scene);
    let only = BuildOptions {
        compute_only: true,
        ..Default::default()
    };
    let mut lean = Tracer::with_options(&ctx(), &scene, only).unwrap();
    assert_eq!(lean.build_stats().blas_count, 0);
    assert_eq!(lean.build_stats().accel.blas_bytes, 0);
    assert!(lean.build_stats().own_bvh_bytes > 0);
    let q = Query {
        backend: Backend::Compute,
        max_hits: MaxHits::All,
        ..Query::default()
    };
    let a = full.trace(&rays, &q).unwrap();
    let b = lean.trace(&rays, &q).unwrap();
    assert!((0..a.len()).all(|i| a.ray(i) == b.ray(i)));
    assert!((0..a.len()).map(|i| a.ray(i).len()).sum::<usize>() > 100);
    for backend in [Backend::Pipeline, Backend::RayQuery, Backend::Wgsl] {
        let q = Query { backend, ..q };
        let e = lean.trace(&rays, &q).unwrap_err();
        assert!(matches!(e, multihit::Error::Query(_)), "{e}");
        assert!(e.to_string().contains("compute_only"), "{e}");
    }
    // Moved instances: the own BVH is built again, no TLAS.
    let moved: Vec<_> = scene
        .instances
        .iter()
        .map(|i| glam::DAffine3::from_translation(glam::DVec3::new(0.0, 0.1, 0.0)) * i.transform)
        .collect();
    let mut full = full;
    full.update_transforms(&moved).unwrap();
    lean.update_transforms(&moved).unwrap();
    let a = full.trace(&rays, &q).unwrap();
    let b = lean.trace(&rays, &q).unwrap();
    assert!((0..a.len()).all(|i| a.ray(i) == b.ray(i)));
    assert_validation_silent(&ctx());
}

/// Pipelines made ahead (`with_pipelines`, `prepare`) are the ones the
/// traces use: no pipeline is created at the first trace, the hits are
/// the same, and a query the tracer cannot run is refused up front.
#[test]
fn pipelines_made_during_the_build_serve_the_traces() {
    let scene = Scene::load("builtin:grid").unwrap();
    let rays = Rays::camera(&scene.camera, 16, 16).unwrap();
    let mut q = Query {
        backend: Backend::Compute,
        max_hits: MaxHits::N(4),
        sort: SortMode::PostPass,
        ..Query::default()
    };
    q.traversal = Tracer::traversal_for_scene(&ctx(), &scene, &rays, &q).unwrap();
    assert_ne!(q.traversal, Traversal::Auto);
    let only = BuildOptions {
        compute_only: true,
        ..Default::default()
    };
    let t = Tracer::with_pipelines(&ctx(), &scene, only, std::slice::from_ref(&q)).unwrap();
    let made = t.pipeline_ms();
    assert!(made > 0.0);
    let hits = t.trace(&rays, &q).unwrap();
    assert_eq!(t.pipeline_ms(), made, "a pipeline was made at the trace");
    let plain = tracer(&scene).trace(&rays, &q).unwrap();
    assert!((0..hits.len()).all(|i| hits.ray(i) == plain.ray(i)));
    // prepare on a built tracer: the same, for another query.
    let cull = Query {
        method: Method::Cull,
        sort: SortMode::Progressive,
        ..q.clone()
    };
    t.prepare(&cull).unwrap();
    let made = t.pipeline_ms();
    t.trace(&rays, &cull).unwrap();
    assert_eq!(t.pipeline_ms(), made);
    // What the tracer cannot run, refused before any trace.
    let pipeline = Query {
        backend: Backend::Pipeline,
        ..Query::default()
    };
    let e = t.prepare(&pipeline).unwrap_err().to_string();
    assert!(e.contains("compute_only"), "{e}");
    let e = Tracer::with_pipelines(&ctx(), &scene, BuildOptions::default(), &[q])
        .err()
        .expect("no own BVH for the compute query")
        .to_string();
    assert!(e.contains("own_bvh"), "{e}");
    assert_validation_silent(&ctx());
}

#[test]
fn compute_next_hit_and_first_hit_are_exact_and_eps_retrace_like_the_ray_query_one() {
    for name in ["shells", "grid", "m35"] {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let t = tracer(&scene);
        let rays = Rays::camera(&scene.camera, 19, 17).unwrap();
        let reference = Reference::new(&scene).trace(&rays);
        for traversal in traversals() {
            for n in [1, 4] {
                let q = Query {
                    backend: Backend::Compute,
                    method: Method::NextHit,
                    max_hits: MaxHits::N(n),
                    traversal,
                    ..Query::default()
                };
                let hits = t.trace(&rays, &q).unwrap();
                assert_exact_list(&format!("{name} {}", q.label()), &hits, &reference, &q);
            }
            // The first-hit kernel: one closest-hit traversal, on both
            // backends without a closest-hit shader.
            for backend in [Backend::Compute, Backend::RayQuery] {
                let q = Query {
                    backend,
                    traversal,
                    ..Query::first_hit()
                };
                let hits = t.trace(&rays, &q).unwrap();
                assert!(q.label().ends_with("first-hit"), "{}", q.label());
                assert_exact_list(&format!("{name} {}", q.label()), &hits, &reference, &q);
            }
            // Epsilon re-trace is inexact by design: the same closest hits
            // as the ray-query kernel on the first pass, the same count of
            // passes within one per ray.
            let eps = |backend| Query {
                backend,
                method: Method::EpsRetrace,
                max_hits: MaxHits::N(4),
                traversal,
                ..Query::default()
            };
            let a = t.trace(&rays, &eps(Backend::Compute)).unwrap();
            let b = t.trace(&rays, &eps(Backend::RayQuery)).unwrap();
            for r in 0..rays.len() {
                let (ha, hb) = (a.ray(r), b.ray(r));
                assert_eq!(ha.is_empty(), hb.is_empty(), "{name} ray {r}");
                if let (Some(x), Some(y)) = (ha.first(), hb.first()) {
                    assert!(
                        (x.t - y.t).abs() <= 1e-4 * x.t.abs().max(1.0),
                        "{name} ray {r}: {x:?} {y:?}"
                    );
                }
            }
        }
    }
    assert_validation_silent(&ctx());
}

#[test]
fn auto_traversal_follows_the_device_and_the_rays() {
    let c = ctx();
    let scene = Scene::load("builtin:grid").unwrap();
    let t = tracer(&scene);
    let fine =
        multihit::GpuRays::upload(&c, &Rays::camera(&scene.camera, 512, 512).unwrap()).unwrap();
    let coarse =
        multihit::GpuRays::upload(&c, &Rays::camera(&scene.camera, 32, 32).unwrap()).unwrap();
    let packet_ok = Traversal::Packet.resolve(c.info(), true).is_ok();
    let want = if packet_ok && c.info().is_cpu() {
        Traversal::Packet
    } else {
        Traversal::Lane
    };
    assert_eq!(t.resolve_traversal(Traversal::Auto, &fine).unwrap(), want);
    // Incoherent rays: the wide kernel on CPU devices that run it.
    let wide_ok = Traversal::Wide.resolve(c.info(), false).is_ok();
    assert_eq!(
        t.resolve_traversal(Traversal::Auto, &coarse).unwrap(),
        if wide_ok && c.info().is_cpu() {
            Traversal::Wide
        } else {
            Traversal::Lane
        }
    );
    // An explicit choice is kept, whatever the rays.
    assert_eq!(
        t.resolve_traversal(Traversal::Lane, &fine).unwrap(),
        Traversal::Lane
    );
    if packet_ok {
        assert_eq!(
            t.resolve_traversal(Traversal::Packet, &coarse).unwrap(),
            Traversal::Packet
        );
    }
}

/// Unmerged all hits are every triangle the watertight test accepts, so
/// they cannot depend on which leaves a traversal visits: lanes, packets
/// (a leaf any lane enters is tested by all) and wide give the same lists
/// on the stress scenes. stress-edges has rays in the plane y = 0 through
/// vertex fans in it: with the ray's own origin in the slab test, a box
/// whose face lies in that plane was left at t = 0 and culled, so lanes
/// missed fan triangles packets found (ray 2232: 137, 138, 141, 142
/// against 136 to 142), and the merged crossing's id differed.
#[test]
fn every_traversal_reports_the_same_unmerged_hits() {
    for name in [
        "stress-edges",
        "stress-coplanar",
        "stress-layers",
        "stress-grazing",
    ] {
        let c = stress_case(name).unwrap();
        let t = tracer(&c.scene);
        let q = |traversal| Query {
            backend: Backend::Compute,
            merge: false,
            capacity: 256,
            traversal,
            ..Query::default()
        };
        let lane = t.trace(&c.rays, &q(Traversal::Lane)).unwrap();
        assert_eq!(lane.overflowed_rays(), 0, "{name}");
        for traversal in traversals() {
            let other = t.trace(&c.rays, &q(traversal)).unwrap();
            if let Some(i) = (0..lane.len()).find(|&i| lane.ray(i) != other.ray(i)) {
                panic!(
                    "{name}: ray {i}\n  lane {:?}\n  {traversal:?} {:?}",
                    lane.ray(i),
                    other.ray(i)
                );
            }
        }
    }
    assert_validation_silent(&ctx());
}

/// A scene small enough that its whole BVH is one leaf (the root; up to 4
/// or 8 triangles as the leaf size is, the CPU default 8): every
/// traversal finds its hits in the step bound `Bvh::max_visits` gives,
/// which counts that one node.
#[test]
fn a_tree_that_is_one_leaf_is_traversed_within_its_step_bound() {
    use multihit::scene::{Geometry, Instance, Mesh};
    for n in 1..=8u32 {
        // n parallel squares' halves at z = 0, -1, ...: one triangle each.
        let mut p = Vec::new();
        let mut tris = Vec::new();
        for k in 0..n {
            let z = -(k as f32);
            let b = p.len() as u32;
            p.extend([[-1.0, -1.0, z], [1.0, -1.0, z], [-1.0, 1.0, z]]);
            tris.push([b, b + 1, b + 2]);
        }
        let scene = Scene::new(
            "one-leaf",
            vec![Mesh {
                name: "one-leaf".into(),
                geometries: vec![Geometry::new(&p, &tris).unwrap()],
            }],
            vec![Instance {
                name: "one-leaf".into(),
                mesh: 0,
                transform: glam::DAffine3::IDENTITY,
            }],
        )
        .unwrap();
        let t = tracer(&scene);
        let rays = Rays::from_list(vec![
            multihit::Ray::new([-0.5, -0.5, 1.0], [0.0, 0.0, -1.0]),
            multihit::Ray::new([0.9, 0.9, 1.0], [0.0, 0.0, -1.0]),
        ])
        .unwrap();
        for traversal in traversals() {
            let hits = t.trace(&rays, &compute_all_hits(traversal)).unwrap();
            assert_eq!(hits.ray(0).len(), n as usize, "{n} {traversal:?}");
            assert_eq!(hits.ray(1).len(), 0, "{n} {traversal:?}");
        }
    }
    assert_validation_silent(&ctx());
}

/// Instances of a mesh without triangles (`Scene::new` takes one; glTF
/// loading drops such meshes) beside two of a triangle, and a ray down
/// through each.
fn scene_with_an_empty_mesh() -> (Scene, Rays) {
    use multihit::scene::{Geometry, Instance, Mesh};
    let tri = Geometry::new(
        &[[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, 1.0, 0.0]],
        &[[0, 1, 2]],
    )
    .unwrap();
    let meshes = vec![
        Mesh {
            name: "no triangles".into(),
            geometries: vec![],
        },
        Mesh {
            name: "triangle".into(),
            geometries: vec![tri],
        },
    ];
    let at = |mesh: usize, x: f64| Instance {
        name: format!("{mesh} at {x}"),
        mesh,
        transform: glam::DAffine3::from_translation(glam::DVec3::new(x, 0.0, 0.0)),
    };
    let scene = Scene::new(
        "empty mesh",
        meshes,
        vec![at(0, 0.0), at(1, 3.0), at(0, 6.0), at(1, 9.0)],
    )
    .unwrap();
    let rays = Rays::from_list(
        [-0.5, 2.5, 5.5, 8.5]
            .iter()
            .map(|&x| multihit::Ray::new([x, -0.5, 1.0], [0.0, 0.0, -1.0]))
            .collect(),
    )
    .unwrap();
    (scene, rays)
}

/// The hits of instances 1 and 3 only.
fn assert_the_triangles_hit(hits: &multihit::HitList, what: &str) {
    let counts: Vec<usize> = (0..4).map(|r| hits.ray(r).len()).collect();
    assert_eq!(counts, [0, 1, 0, 1], "{what}");
    assert_eq!((hits.ray(1)[0].inst, hits.ray(3)[0].inst), (1, 3), "{what}");
}

/// Two levels leave the empty mesh's instances out of the instance tree
/// (its empty tree's node read as an inner node with children past the
/// end: the host's step bound overflowed its stack), and every traversal
/// finds the other instances' hits, as one level does.
#[test]
fn instances_of_a_mesh_without_triangles_are_left_out() {
    let (scene, rays) = scene_with_an_empty_mesh();
    let reference = Reference::new(&scene).trace(&rays);
    let counts: Vec<usize> = reference.iter().map(Vec::len).collect();
    assert_eq!(counts, [0, 1, 0, 1], "the reference");
    for instancing in [Instancing::TwoLevel, Instancing::Flatten] {
        let options = BuildOptions {
            compute_only: true,
            instancing,
            ..Default::default()
        };
        let t = Tracer::with_options(&ctx(), &scene, options).unwrap();
        for traversal in traversals() {
            let hits = t.trace(&rays, &compute_all_hits(traversal)).unwrap();
            assert_the_triangles_hit(&hits, &format!("{instancing:?} {traversal:?}"));
        }
    }
    // The driver's BVHs trace it too, validation silent.
    for blas in [multihit::BlasMode::PerMesh, multihit::BlasMode::Merged] {
        let options = BuildOptions {
            blas,
            ..Default::default()
        };
        let t = Tracer::with_options(&ctx(), &scene, options).unwrap();
        for backend in [Backend::Pipeline, Backend::RayQuery] {
            let q = Query {
                backend,
                ..Query::default()
            };
            let hits = t.trace(&rays, &q).unwrap();
            assert_the_triangles_hit(&hits, &format!("{blas:?} {backend:?}"));
        }
    }
    assert_validation_silent(&ctx());
}

/// Host sorting (candidates appended on the device, sorted and merged as
/// they are read back) returns the progressive sort's hits record for
/// record: t, ids and barycentrics, on one- and two-level BVHs, shared
/// edges and vertices, coplanar copies, and split triangles met twice,
/// with every traversal, both layouts, with and without merging. The slots
/// are small, so rays overflow, and complete traces trace them again
/// (packets can meet more candidates the second time: a split triangle's
/// other leaf entered by a neighbour).
#[test]
fn host_sorting_returns_the_hits_of_the_progressive_sort() {
    for name in [
        "builtin:m35",
        "builtin:sheets",
        "builtin:grid",
        "stress-edges",
        "stress-coplanar",
        "stress-layers",
    ] {
        let (scene, rays) = match name.strip_prefix("builtin:") {
            Some(_) => {
                let scene = Scene::load(name).unwrap();
                let rays = Rays::camera(&scene.camera, 61, 47).unwrap();
                (scene, rays)
            }
            None => {
                let c = stress_case(name).unwrap();
                (c.scene, c.rays)
            }
        };
        let t = tracer(&scene);
        let mut redone_total = 0;
        for traversal in traversals() {
            for layout in [HitLayout::Aos, HitLayout::Soa] {
                for merge in [true, false] {
                    let q = |sort| Query {
                        backend: Backend::Compute,
                        traversal,
                        layout,
                        sort,
                        merge,
                        capacity: 2,
                        barycentrics: true,
                        ..Query::default()
                    };
                    let what = format!("{name} {traversal:?} {layout:?} merge {merge}");
                    let (want, _) = t.trace_complete(&rays, &q(SortMode::Progressive)).unwrap();
                    let (got, redone) = t.trace_complete(&rays, &q(SortMode::Host)).unwrap();
                    assert_eq!(got.overflowed_rays(), 0, "{what}");
                    redone_total += redone;
                    assert_eq!(got.len(), want.len(), "{what}");
                    for i in 0..want.len() {
                        assert_eq!(got.ray(i), want.ray(i), "{what}: ray {i}");
                        assert_eq!(got.stats[i].count, want.stats[i].count, "{what}: ray {i}");
                    }
                    // A host-sorted ray counts its candidates.
                    assert!((0..got.len()).all(|i| got.stats[i].found >= got.stats[i].count));
                }
            }
        }
        // stress-layers' rays cross at most two surfaces.
        assert!(
            redone_total > 0 || name == "stress-layers",
            "{name}: no ray overflowed 2 slots"
        );
    }
    assert_validation_silent(&ctx());
}

/// Overflow under host sorting: a trace without the second trace keeps
/// each overflowed ray's closest candidates, so its hits are some of the
/// ray's hits, in ray order, at most the capacity of them.
#[test]
fn host_sorted_rays_past_their_slots_keep_some_of_their_hits_in_order() {
    let scene = Scene::load("builtin:shells").unwrap();
    let rays = Rays::camera(&scene.camera, 32, 32).unwrap();
    let t = tracer(&scene);
    let q = |sort, capacity| Query {
        backend: Backend::Compute,
        sort,
        capacity,
        ..Query::default()
    };
    let all = t.trace(&rays, &q(SortMode::Progressive, 64)).unwrap();
    assert_eq!(all.overflowed_rays(), 0);
    let capped = t.trace(&rays, &q(SortMode::Host, 4)).unwrap();
    assert!(
        capped.overflowed_rays() > 100,
        "{}",
        capped.overflowed_rays()
    );
    for i in 0..rays.len() {
        let (got, want) = (capped.ray(i), all.ray(i));
        assert!(got.len() <= 4, "ray {i}");
        assert!(
            got.windows(2).all(|w| w[0].key() < w[1].key()),
            "ray {i}: {got:?}"
        );
        assert!(
            got.iter().all(|h| want.contains(h)),
            "ray {i}: {got:?} of {want:?}"
        );
        if capped.stats[i].found <= 4 {
            assert_eq!(got, want, "ray {i}");
        }
    }
    assert_validation_silent(&ctx());
}

/// Host sorting needs the host's rays and the scene: only the compute
/// backend's all-hit gather in fixed slots, and not for buffers an
/// application records and reads itself.
#[test]
fn host_sorting_is_refused_where_it_cannot_run() {
    let host = |q: Query| Query {
        sort: SortMode::Host,
        ..q
    };
    let compute = Query {
        backend: Backend::Compute,
        ..Query::default()
    };
    assert!(host(compute.clone()).validate().is_ok());
    for q in [
        Query::default(),
        Query {
            max_hits: MaxHits::N(4),
            ..compute.clone()
        },
        Query {
            method: Method::NextHit,
            max_hits: MaxHits::N(4),
            ..compute.clone()
        },
        Query {
            output: multihit::query::Output::Exact,
            ..compute.clone()
        },
    ] {
        let e = host(q).validate().unwrap_err().to_string();
        assert!(e.contains("host sorting"), "{e}");
    }
    let scene = Scene::load("builtin:shells").unwrap();
    let t = tracer(&scene);
    let rays =
        multihit::GpuRays::upload(&ctx(), &Rays::camera(&scene.camera, 8, 8).unwrap()).unwrap();
    let e = multihit::GpuHits::new(&t, &rays, &host(compute))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("host sorting"), "{e}");
}

/// On a CPU device the kernels skip the 8x8 tiles whose rays all miss the
/// scene's box (the host's test, src/tracer/live_tiles.rs) and the
/// readback writes those rays' statistics: every hit and every statistic
/// is the trace's that takes every tile, in every kernel, method (gather,
/// culling, first hit, next-hit, epsilon re-trace), sort and layout, with
/// rays traced again past small slots.
#[test]
fn skipping_the_tiles_that_miss_the_scene_changes_no_hit_or_statistic() {
    let scene = Scene::load("builtin:m35").unwrap();
    let mut t = tracer(&scene);
    // An odd size (tiles cut by the image's edges); about half the tiles
    // miss the model's box.
    let rays = Rays::camera(&scene.camera, 77, 61).unwrap();
    let shares = ctx().info().shares_tiles();
    let mut skipped_any = 0;
    for traversal in traversals() {
        for (method, sort, max_hits, full_stats) in [
            (Method::Gather, SortMode::Progressive, MaxHits::All, true),
            (Method::Gather, SortMode::Host, MaxHits::All, false),
            (Method::Gather, SortMode::None, MaxHits::All, true),
            (Method::Gather, SortMode::Progressive, MaxHits::N(1), false),
            (Method::Cull, SortMode::Progressive, MaxHits::N(4), true),
            (Method::FirstHit, SortMode::Progressive, MaxHits::N(1), true),
            (Method::NextHit, SortMode::Progressive, MaxHits::N(4), true),
            (
                Method::EpsRetrace,
                SortMode::Progressive,
                MaxHits::N(4),
                true,
            ),
        ] {
            for layout in [HitLayout::Aos, HitLayout::Soa] {
                let q = Query {
                    backend: Backend::Compute,
                    traversal,
                    method,
                    sort,
                    max_hits,
                    layout,
                    full_stats,
                    barycentrics: layout == HitLayout::Soa,
                    capacity: 4,
                    ..Query::default()
                };
                let run = |t: &Tracer| match max_hits {
                    MaxHits::All => t.trace_complete(&rays, &q).unwrap().0,
                    MaxHits::N(_) => t.trace(&rays, &q).unwrap(),
                };
                t.set_tile_skipping(false);
                let want = run(&t);
                assert_eq!(t.take_skipped_tiles(), 0);
                t.set_tile_skipping(true);
                let got = run(&t);
                let skipped = t.take_skipped_tiles();
                skipped_any += skipped;
                let what = format!("{traversal:?} {method:?} {sort:?} {max_hits:?} {layout:?}");
                assert_eq!(skipped > 0, shares, "{what}: {skipped} tiles skipped");
                assert!(want.hits.len() > rays.len() / 10, "{what}: few hits");
                assert_eq!(got.offsets, want.offsets, "{what}");
                assert!(got.hits == want.hits, "{what}: hits differ");
                for (r, (a, b)) in got.stats.iter().zip(&want.stats).enumerate() {
                    assert_eq!(
                        bytemuck::bytes_of(a),
                        bytemuck::bytes_of(b),
                        "{what}: ray {r}'s statistics {a:?} / {b:?}"
                    );
                }
                assert_eq!(got.stats.len(), want.stats.len());
            }
        }
    }
    assert_eq!(skipped_any > 0, shares);
    assert_validation_silent(&ctx());
}

/// Host-sorted every-hit launches keep the candidates past a ray's slots in
/// a spill pool (`Tracer::set_spill_pool`) instead of tracing the ray
/// again: the same hits as without the pool, as with a pool too small for
/// them (its rays that find it full traced again), and as the device's
/// progressive sort; in every layout; the statistics the same from run to
/// run, whichever lanes claimed the pool's entries first.
#[test]
fn spilling_past_the_slots_gives_the_hits_of_tracing_again() {
    let scene = Scene::load("builtin:m35").unwrap();
    let mut t = tracer(&scene);
    let rays = Rays::camera(&scene.camera, 77, 61).unwrap();
    for traversal in traversals() {
        for (layout, barycentrics, full_stats) in [
            (HitLayout::Aos, false, false),
            (HitLayout::Aos, true, true),
            (HitLayout::Soa, true, false),
        ] {
            let q = Query {
                backend: Backend::Compute,
                traversal,
                method: Method::Gather,
                sort: SortMode::Host,
                max_hits: MaxHits::All,
                layout,
                barycentrics,
                full_stats,
                capacity: 2,
                ..Query::default()
            };
            let what = format!("{traversal:?} {layout:?} barycentrics {barycentrics}");
            let run = |t: &Tracer, q: &Query| {
                t.trace_tiles_complete_joined(&rays, q, usize::MAX).unwrap()
            };
            t.set_spill_pool(Some(0));
            let (want, redone_without, _) = run(&t, &q);
            t.set_spill_pool(Some(64));
            let (small, redone_small, _) = run(&t, &q);
            t.set_spill_pool(Some(1 << 16));
            let (got, redone, _) = run(&t, &q);
            let (again, _, _) = run(&t, &q);
            t.set_spill_pool(None);
            let (default, redone_default, _) = run(&t, &q);
            let device = Query {
                sort: SortMode::Progressive,
                ..q.clone()
            };
            let (sorted, _, _) = run(&t, &device);
            assert!(
                redone_without > 100,
                "{what}: {redone_without} rays past 2 slots"
            );
            assert_eq!(redone, 0, "{what}: a pool of 65536 holds them all");
            assert!(
                redone_default < redone_without,
                "{what}: {redone_default} traced again"
            );
            assert!(
                redone_small > 0 && redone_small < redone_without,
                "{what}: {redone_small} of {redone_without} traced again past a pool of 64"
            );
            for (name, l) in [
                ("a pool of 65536", &got),
                ("the default pool", &default),
                ("a pool of 64", &small),
                ("progressive", &sorted),
            ] {
                assert_eq!(l.len(), want.len(), "{what}, {name}");
                let differ = (0..want.len())
                    .find(|&r| l.ray(r) != want.ray(r) || l.stats[r].count != want.stats[r].count);
                assert_eq!(
                    differ, None,
                    "{what}, {name}: the first ray whose hits differ"
                );
                assert!(l.offsets == want.offsets, "{what}, {name}");
                assert!(l.overflowed_indices().is_empty(), "{what}, {name}");
            }
            for (r, (a, b)) in got.stats.iter().zip(&again.stats).enumerate() {
                assert_eq!(
                    bytemuck::bytes_of(a),
                    bytemuck::bytes_of(b),
                    "{what}: ray {r}'s statistics {a:?} / {b:?} from run to run"
                );
            }
        }
    }
    assert_validation_silent(&ctx());
}

/// A ray kept whole in the spill pool may have found more candidates than
/// any ray that found the pool full and was traced again: the list's
/// capacity covers both, so neither is reported overflowed. One 8x8 tile:
/// its first two rows (the first subgroups a CPU device runs) through the
/// middle of shells, the rest grazing it, one slot a ray, and a pool just
/// large enough for the first rows' candidates past their slot.
#[test]
fn rays_kept_in_the_spill_pool_are_not_overflowed_after_the_others_are_traced_again() {
    let scene = Scene::load("builtin:shells").unwrap();
    let mut t = tracer(&scene);
    let image = Rays::camera(&scene.camera, 64, 64).unwrap();
    let q0 = Query {
        backend: Backend::Compute,
        method: Method::Gather,
        sort: SortMode::Host,
        max_hits: MaxHits::All,
        full_stats: false,
        capacity: 64,
        ..Query::default()
    };
    // Each ray's candidates (found) at a capacity that holds them all.
    let all = t.trace(&image, &q0).unwrap();
    let found: Vec<u32> = all.stats.iter().map(|s| s.found).collect();
    let most = *found.iter().max().unwrap();
    let deep: Vec<usize> = (0..image.len()).filter(|&r| found[r] == most).collect();
    let shallow: Vec<usize> = (0..image.len()).filter(|&r| found[r] == 2).collect();
    assert!(
        most >= 8 && !deep.is_empty() && shallow.len() >= 48,
        "{most} {deep:?}"
    );
    let picked: Vec<usize> = (0..64)
        .map(|i| {
            if i < 16 {
                deep[i % deep.len()]
            } else {
                shallow[i]
            }
        })
        .collect();
    let rays = Rays {
        rays: picked.iter().map(|&r| image.rays[r]).collect(),
        image: Some((8, 8)),
    };
    for traversal in traversals() {
        let q = Query {
            traversal,
            capacity: 1,
            ..q0.clone()
        };
        let what = format!("{traversal:?}");
        let run = |t: &Tracer| {
            t.trace_tiles_complete_joined(&rays, &q, usize::MAX)
                .unwrap()
        };
        t.set_spill_pool(Some(0));
        let (want, _, _) = run(&t);
        // The first two rows' candidates past their slot, as this tile's
        // packets meet them.
        t.set_spill_pool(Some(1 << 16));
        let (whole, redone, _) = run(&t);
        assert_eq!(redone, 0, "{what}");
        let pool: u32 = whole.stats[..16].iter().map(|s| s.found - 1).sum();
        t.set_spill_pool(Some(pool));
        let (got, redone, _) = run(&t);
        assert!(
            redone > 0,
            "{what}: {redone} rays traced again past a pool of {pool}"
        );
        let differ = (0..want.len()).find(|&r| got.ray(r) != want.ray(r));
        assert_eq!(differ, None, "{what}: the first ray whose hits differ");
        assert_eq!(
            got.overflowed_indices(),
            Vec::<usize>::new(),
            "{what}: capacity {}",
            got.capacity
        );
        let kept = got.stats.iter().map(|s| s.found).max().unwrap();
        assert!(
            got.capacity >= kept,
            "{what}: capacity {} for {kept}",
            got.capacity
        );
    }
    assert_validation_silent(&ctx());
}

/// A launch whose every tile misses the scene (the camera's rays turned
/// around): no tile traced, and every ray's statistics those the kernels
/// write for a ray that enters nothing.
#[test]
fn a_launch_whose_rays_all_miss_the_scene_traces_no_tile() {
    let scene = Scene::load("builtin:m35").unwrap();
    let mut t = tracer(&scene);
    let mut rays = Rays::camera(&scene.camera, 40, 24).unwrap();
    for r in &mut rays.rays {
        r.dir = r.dir.map(|c| -c);
    }
    let shares = ctx().info().shares_tiles();
    for traversal in traversals() {
        let q = Query {
            capacity: 4,
            ..compute_all_hits(traversal)
        };
        t.set_tile_skipping(false);
        let want = t.trace_complete(&rays, &q).unwrap().0;
        assert_eq!(t.take_skipped_tiles(), 0);
        t.set_tile_skipping(true);
        let got = t.trace_complete(&rays, &q).unwrap().0;
        // 5 x 3 tiles of 8x8.
        assert_eq!(t.take_skipped_tiles(), if shares { 15 } else { 0 });
        assert!(got.hits.is_empty() && want.hits.is_empty());
        assert_eq!(got.offsets, want.offsets);
        assert_eq!(got.stats.len(), rays.len());
        for (a, b) in got.stats.iter().zip(&want.stats) {
            assert_eq!(
                bytemuck::bytes_of(a),
                bytemuck::bytes_of(b),
                "{a:?} / {b:?}"
            );
        }
    }
    assert_validation_silent(&ctx());
}
