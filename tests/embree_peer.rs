//! Against the engine the field trusts: per-ray hit counts on the BRL-CAD
//! scenes equal Embree 3's (robust mode), except where a difference is
//! explained, by class: Embree crack, Embree double, f32-uncertain
//! (`multihit::peer::embree::compare_counts`). Built with `--features
//! embree` (needs libembree-dev; `make test` turns it on).
#![cfg(feature = "embree")]

mod common;

use common::*;
use multihit::peer::embree::{compare_counts, CountComparison, Embree};
use multihit::reference::{ParityOracle, Reference};
use multihit::scene::grid_stress_rays;
use multihit::{Backend, BuildOptions, MaxHits, Query, Rays, Scene, Tracer};

fn counts(scene: &Scene, rays: &Rays, backend: Backend) -> CountComparison {
    let tracer = Tracer::with_options(
        &ctx(),
        scene,
        BuildOptions {
            own_bvh: true,
            ..Default::default()
        },
    )
    .unwrap();
    let q = Query {
        backend,
        max_hits: MaxHits::All,
        ..Query::default()
    };
    let ours = tracer.trace(rays, &q).unwrap();
    let r = Reference::new(scene);
    let reference = r.trace(rays);
    let oracle = ParityOracle::new(scene, r.eps_pos, r.merge_eps);
    let theirs = Embree::new(scene).unwrap().trace(rays);
    compare_counts(rays, &ours, &theirs, &oracle, &reference)
}

#[test]
fn brlcad_counts_equal_embree_but_where_explained() {
    let ctx = ctx();
    for name in ["m35", "ktank", "truck", "tank_car", "havoc"] {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let rays = Rays::camera(&scene.camera, 96, 96).unwrap();
        for backend in [Backend::Pipeline, Backend::Compute] {
            let c = counts(&scene, &rays, backend);
            eprintln!("{name} {backend:?}: {c:?}");
            assert!(
                c.ok(),
                "{name} {backend:?}: multihit errors {:?}",
                c.error_rays
            );
            assert_eq!(c.overflowed, 0, "{name}");
            // Nearly every ray agrees outright.
            assert!(
                c.equal * 1000 >= c.rays * 999,
                "{name} {backend:?}: {} of {} equal",
                c.equal,
                c.rays
            );
        }
    }
    assert_validation_silent(&ctx);
}

/// Rays aimed exactly at a grid's shared edges and vertices: Embree
/// reports every triangle there (robust mode has no cracks, but doubles),
/// the comparison names those doubles, and multihit's one crossing per
/// surface agrees with the reference.
#[test]
fn grid_edges_are_embree_doubles() {
    let ctx = ctx();
    let scene = Scene::load("builtin:grid").unwrap();
    let rays = Rays::from_list(grid_stress_rays()).unwrap();
    let c = counts(&scene, &rays, Backend::Compute);
    eprintln!("{c:?}");
    assert!(c.ok(), "multihit errors {:?}", c.error_rays);
    assert!(c.embree_double > 0, "{c:?}");
    assert_eq!(c.embree_crack, 0, "{c:?}");
    assert_validation_silent(&ctx);
}

/// The modes `bench --peer embree` times do the work they are named for:
/// the culled N closest are the first N of all hits (the culling filter
/// loses none), and Embree's first hit is the nearest of them.
#[test]
fn timed_peer_modes_agree_with_all_hits() {
    use multihit::peer::embree::PeerQuery;
    for name in ["shells", "m35", "soup"] {
        let scene = Scene::load(&format!("builtin:{name}")).unwrap();
        let rays = Rays::camera(&scene.camera, 48, 48).unwrap();
        let e = Embree::new(&scene).unwrap();
        let all = e.trace(&rays);
        let first = e.trace_query(&rays, PeerQuery::FirstHit);
        for n in [1, 4] {
            let closest = e.trace_query(&rays, PeerQuery::Closest(n));
            for i in 0..rays.len() {
                let want: Vec<_> = all
                    .ray(i)
                    .iter()
                    .take(n as usize)
                    .map(|h| (h.t, h.inst, h.geom, h.prim))
                    .collect();
                let got: Vec<_> = closest
                    .ray(i)
                    .iter()
                    .map(|h| (h.t, h.inst, h.geom, h.prim))
                    .collect();
                assert_eq!(got, want, "{name} ray {i}, N = {n}");
            }
        }
        let mut hit_rays = 0;
        for i in 0..rays.len() {
            let want = all.ray(i).first().map(|h| h.t);
            let got = first.ray(i).first().map(|h| h.t);
            assert_eq!(got, want, "{name} ray {i}: first hit");
            hit_rays += usize::from(got.is_some());
        }
        assert!(hit_rays > rays.len() / 10, "{name}: {hit_rays} rays hit");
        let t = e.time(&rays, PeerQuery::AllHits, 2, 0, 1).unwrap();
        assert!(t.hits >= all.hits.len() as u64, "{name}: {t:?}");
    }
}
