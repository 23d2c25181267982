//! Stress scenes, determinism and synchronization validation.

mod common;

use common::{assert_validation_silent, ctx};
use multihit::scene::{stress_case, stress_names};
use multihit::verify::stress::{run_case, stress_queries};
use multihit::verify::ReferenceSample;
use multihit::{
    Backend, Context, ContextOptions, HitLayout, HitList, MaxHits, Method, Query, Rays, Scene,
    SortMode, Tracer,
};

/// Every exact method is exact on the stress scenes that run quickly here
/// (stress-deep's 10,000 layers are for `verify --stress`), with parity.
#[test]
fn exact_methods_are_exact_on_the_stress_scenes() {
    let ctx = ctx();
    let backends = common::backends(&ctx, false);
    for name in stress_names().iter().filter(|n| **n != "stress-deep") {
        let case = stress_case(name).unwrap();
        let tracer = Tracer::new(&ctx, &case.scene).unwrap();
        let reference = ReferenceSample::new(&case.scene, &case.rays, usize::MAX);
        let queries = stress_queries(&backends, reference.max_crossings());
        let rows = run_case(&tracer, &case, &reference, &queries, |_| {}).unwrap();
        for r in &rows {
            assert!(
                r.ok(),
                "{name} {}: {:.2}% exact, missed {} extra {} order {}, parity {}/{}",
                r.config,
                r.accuracy.exact_percent,
                r.accuracy.missed,
                r.accuracy.extra,
                r.accuracy.out_of_order,
                r.parity_errors,
                r.parity_checked
            );
        }
        if !case.closed.is_empty() && *name != "stress-far" {
            assert!(
                rows.iter().any(|r| r.parity_checked > 0),
                "{name}: no ray had its parity checked"
            );
        }
    }
    assert_validation_silent(&ctx);
}

/// Where the inexact methods break, by construction: ε re-trace skips
/// coplanar duplicates and the finest layer pairs; a capped buffer drops
/// the farthest of 10,000 layers.
#[test]
fn inexact_methods_fail_where_expected() {
    let ctx = ctx();
    let eps = Query {
        method: Method::EpsRetrace,
        max_hits: MaxHits::N(16),
        ..Query::default()
    };
    for (name, at_most) in [("stress-coplanar", 0.0), ("stress-layers", 80.0)] {
        let case = stress_case(name).unwrap();
        let tracer = Tracer::new(&ctx, &case.scene).unwrap();
        let reference = ReferenceSample::new(&case.scene, &case.rays, usize::MAX);
        let hits = tracer.trace(&case.rays, &eps).unwrap();
        let a = reference.check(&case.scene, &hits, &eps);
        assert!(
            a.exact_percent <= at_most,
            "{name}: eps re-trace {:.2}%",
            a.exact_percent
        );
        assert!(a.missed > 0);
    }
    // stress-deep: every ray crosses all 10,000 layers.
    let case = stress_case("stress-deep").unwrap();
    let rays = Rays::from_list(case.rays.rays[..2].to_vec()).unwrap();
    let tracer = Tracer::new(&ctx, &case.scene).unwrap();
    let full = Query {
        capacity: 16384,
        ..Query::default()
    };
    let hits = tracer.trace(&rays, &full).unwrap();
    assert_eq!(hits.ray(0).len(), 10_000);
    assert_eq!(hits.overflowed_rays(), 0);
    assert!(hits.ray(0).windows(2).all(|w| w[0].t < w[1].t));
    let capped = tracer.trace(&rays, &Query::default()).unwrap();
    assert_eq!(capped.overflowed_rays(), 2);
    assert_eq!(capped.ray(0), &hits.ray(0)[..128]);
    assert_eq!(capped.stats[0].found, 10_000);
    assert_validation_silent(&ctx);
}

fn same(a: &HitList, b: &HitList) -> bool {
    // Bit-identical: t compared as bits, not as floats.
    a.offsets == b.offsets
        && a.hits.len() == b.hits.len()
        && a.hits.iter().zip(&b.hits).all(|(x, y)| {
            x.t.to_bits() == y.t.to_bits() && (x.prim, x.geom, x.inst) == (y.prim, y.geom, y.inst)
        })
}

/// The same input gives bit-identical output: across runs, AoS/SoA,
/// progressive/post-pass, launch shapes (2D image tiles vs a flat list) and
/// a trace split into ray tiles.
#[test]
fn results_are_bit_identical_across_runs_layouts_sorts_and_launches() {
    let ctx = ctx();
    for spec in ["builtin:m35", "builtin:stress-coplanar"] {
        let scene = Scene::load(spec).unwrap();
        let tracer = Tracer::new(&ctx, &scene).unwrap();
        let image = Rays::camera(&scene.camera, 48, 40).unwrap();
        let flat = Rays::from_list(image.rays.clone()).unwrap();
        let backends = common::backends(&ctx, true);
        for backend in backends {
            for (method, max_hits) in [
                (Method::Gather, MaxHits::All),
                (Method::Gather, MaxHits::N(3)),
                (Method::Cull, MaxHits::N(3)),
            ] {
                let q = |layout, sort| Query {
                    backend,
                    method,
                    max_hits,
                    layout,
                    sort,
                    ..Query::default()
                };
                let base = tracer
                    .trace(&image, &q(HitLayout::Aos, SortMode::Progressive))
                    .unwrap();
                let what = format!(
                    "{spec} {}",
                    q(HitLayout::Aos, SortMode::Progressive).label()
                );
                let again = tracer
                    .trace(&image, &q(HitLayout::Aos, SortMode::Progressive))
                    .unwrap();
                assert!(same(&base, &again), "{what}: two runs differ");
                for (layout, sort) in [
                    (HitLayout::Soa, SortMode::Progressive),
                    (HitLayout::Aos, SortMode::PostPass),
                    (HitLayout::Soa, SortMode::PostPass),
                ] {
                    let other = tracer.trace(&image, &q(layout, sort)).unwrap();
                    assert!(same(&base, &other), "{what} vs {}", q(layout, sort).label());
                }
                let other = tracer
                    .trace(&flat, &q(HitLayout::Aos, SortMode::Progressive))
                    .unwrap();
                assert!(same(&base, &other), "{what}: image vs flat launch");
                // Two ray tiles traced apart and appended.
                let half = image.len() / 2;
                let parts: Vec<HitList> = [&image.rays[..half], &image.rays[half..]]
                    .iter()
                    .map(|r| {
                        let rays = Rays::from_list(r.to_vec()).unwrap();
                        tracer
                            .trace(&rays, &q(HitLayout::Aos, SortMode::Progressive))
                            .unwrap()
                    })
                    .collect();
                let joined: Vec<Vec<multihit::Hit>> = parts
                    .iter()
                    .flat_map(|p| (0..p.len()).map(|i| p.ray(i).to_vec()))
                    .collect();
                let joined = HitList::from_rays(joined, base.capacity, base.max_hits);
                assert!(same(&base, &joined), "{what}: tiled vs untiled");
            }
        }
    }
    assert_validation_silent(&ctx);
}

/// Synchronization validation: the multi-pass paths (culling with its tie
/// probe, gather with the post-pass sort, next-hit) raise no hazard.
#[test]
fn synchronization_validation_is_silent() {
    let ctx = Context::new(&ContextOptions {
        validation: Some(true),
        sync_validation: true,
        ..Default::default()
    })
    .expect("device");
    if !ctx.info().validation {
        eprintln!("the validation layer is not installed: nothing to check");
        return;
    }
    let scene = Scene::load("builtin:grid").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 24, 24).unwrap();
    // Synchronization validation sees accesses through descriptors only,
    // not through buffer device addresses: the WGSL backend binds its
    // buffers, so its traversal -> probe hazard is visible; the others are
    // run for completeness.
    let backends = common::backends(&ctx, true);
    for backend in backends {
        for q in [
            Query {
                backend,
                sort: SortMode::PostPass,
                ..Query::default()
            },
            Query {
                backend,
                method: Method::Cull,
                max_hits: MaxHits::N(2),
                ..Query::default()
            },
            Query {
                backend,
                method: Method::NextHit,
                max_hits: MaxHits::N(4),
                ..Query::default()
            },
        ] {
            if q.validate().is_ok() {
                tracer.trace_frames(&rays, &q, 1, 2).unwrap();
            }
        }
    }
    assert_validation_silent(&ctx);
}

/// A trace larger than the memory budget is split into ray tiles (whole
/// image rows, or spans of a flat list) and gives the same hits as one launch.
#[test]
fn traces_over_the_memory_budget_are_tiled_with_the_same_result() {
    let ctx = ctx();
    let scene = Scene::load("builtin:m35").unwrap();
    let image = Rays::camera(&scene.camera, 40, 30).unwrap();
    let flat = Rays::from_list(image.rays.clone()).unwrap();
    let backends = common::backends(&ctx, true);
    let mut tracer = Tracer::new(&ctx, &scene).unwrap();
    for backend in backends {
        for q in [
            Query {
                backend,
                ..Query::default()
            },
            Query {
                backend,
                method: Method::Cull,
                max_hits: MaxHits::N(2),
                ..Query::default()
            },
        ] {
            tracer.set_memory_budget(multihit::tracer::DEFAULT_MEMORY_BUDGET);
            let whole = tracer.trace(&image, &q).unwrap();
            // 7 rows of 40 rays (or 280 flat rays) per tile: 5 tiles, the last short.
            let per_ray = q.slots_per_ray() as u64 * q.record_size();
            tracer.set_memory_budget(per_ray * 290);
            let tiled = tracer.trace(&image, &q).unwrap();
            assert!(same(&whole, &tiled), "{}: tiled image differs", q.label());
            assert_eq!(tiled.stats.len(), 1200);
            let tiled = tracer.trace(&flat, &q).unwrap();
            assert!(same(&whole, &tiled), "{}: tiled list differs", q.label());
        }
    }
    assert_validation_silent(&ctx);
}

/// The parity oracle finds exactly the closed geometries each stress scene
/// was built with (stress-far's sphere has 3 bits of position left: what
/// welds there is not the sphere it was).
#[test]
fn the_oracle_finds_the_closed_meshes_the_scenes_declare() {
    use multihit::scene::topology::MeshShells;
    for name in multihit::scene::stress_names() {
        if *name == "stress-far" {
            continue;
        }
        let case = stress_case(name).unwrap();
        for (ii, inst) in case.scene.instances.iter().enumerate() {
            let mesh = &case.scene.meshes[inst.mesh];
            let shells = MeshShells::new(mesh);
            for (gi, g) in mesh.geometries.iter().enumerate() {
                let declared = case.closed.contains(&(ii as u32, gi as u32));
                let closed = (0..g.triangles.len() as u32)
                    .filter(|&p| shells.closed_shell(gi as u32, p).is_some())
                    .count();
                if declared {
                    assert_eq!(
                        closed,
                        g.triangles.len(),
                        "{name} instance {ii} geometry {gi}"
                    );
                } else {
                    assert_eq!(closed, 0, "{name} instance {ii} geometry {gi}");
                }
            }
        }
    }
}

/// Buffers kept between launches (`Tracer::set_buffer_reuse`) come back
/// holding the last launch's records and statistics: deep records with
/// barycentrics under shallow ones without, SoA over AoS, full statistics
/// under counts only. No result may depend on what they held: every hit
/// (barycentrics too) and every ray's statistics equal a tracer's that
/// keeps none.
#[test]
fn kept_buffers_change_no_result() {
    let ctx = ctx();
    let scene = Scene::load("builtin:shells").unwrap();
    let kept = Tracer::new(&ctx, &scene).unwrap();
    let fresh = Tracer::new(&ctx, &scene).unwrap();
    fresh.set_buffer_reuse(0);
    let rays = Rays::camera(&scene.camera, 40, 32).unwrap();
    // The WGSL kernel's buffers are never kept (bound whole, they must
    // stay within maxStorageBufferRange).
    let backends = common::backends(&ctx, true);
    for backend in backends.into_iter().filter(|b| *b != Backend::Wgsl) {
        let base = Query {
            backend,
            ..Query::default()
        };
        let queries = [
            Query {
                capacity: 64,
                barycentrics: true,
                ..base.clone()
            },
            Query {
                max_hits: MaxHits::N(1),
                ..base.clone()
            },
            Query {
                layout: HitLayout::Soa,
                capacity: 16,
                ..base.clone()
            },
            Query {
                method: Method::Cull,
                max_hits: MaxHits::N(3),
                barycentrics: true,
                ..base.clone()
            },
            Query {
                sort: SortMode::PostPass,
                full_stats: false,
                ..base.clone()
            },
            Query {
                method: Method::NextHit,
                max_hits: MaxHits::N(4),
                ..base.clone()
            },
        ];
        for q in &queries {
            let a = kept.trace(&rays, q).unwrap();
            let b = fresh.trace(&rays, q).unwrap();
            assert_eq!(a.offsets, b.offsets, "{}", q.label());
            assert!(a.hits == b.hits, "{}: hits differ", q.label());
            assert!(a.stats == b.stats, "{}: statistics differ", q.label());
            assert_eq!(fresh.kept_buffer_bytes(), 0);
        }
    }
    assert!(kept.kept_buffer_bytes() > 0, "nothing was kept");
    assert_validation_silent(&ctx);
}
