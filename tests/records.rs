//! Hit records hold only what was asked for: 8 bytes (t and a key) on the
//! device, 16 with barycentrics, and `trace --fields` writes just the
//! fields requested; fewer fields change no values.

mod common;

use common::{assert_validation_silent, ctx};
use multihit::{GpuHits, GpuRays, MaxHits, Query, Rays, Scene, Tracer};

#[test]
fn records_are_eight_bytes_and_barycentrics_add_eight() {
    let ctx = ctx();
    let scene = Scene::load("builtin:m35").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 24, 16).unwrap();
    let plain = Query {
        max_hits: MaxHits::N(4),
        ..Query::default()
    };
    let bary = Query {
        barycentrics: true,
        ..plain.clone()
    };
    assert_eq!((plain.record_size(), bary.record_size()), (8, 16));
    let gpu_rays = GpuRays::upload(&ctx, &rays).unwrap();
    let a = GpuHits::new(&tracer, &gpu_rays, &plain).unwrap();
    let b = GpuHits::new(&tracer, &gpu_rays, &bary).unwrap();
    assert_eq!(a.hit_bytes(), 24 * 16 * 4 * 8);
    assert_eq!(b.hit_bytes(), 2 * a.hit_bytes());
    // The same hits either way, barycentrics aside.
    let (x, y) = (
        tracer.trace(&rays, &plain).unwrap(),
        tracer.trace(&rays, &bary).unwrap(),
    );
    assert_eq!(x.offsets, y.offsets);
    assert!(x.hits.len() > 50);
    for (p, q) in x.hits.iter().zip(&y.hits) {
        assert_eq!(p.key(), q.key());
        assert_eq!(p.bary, [0.0; 2]);
    }
    assert!(y.hits.iter().any(|h| h.bary != [0.0; 2]));
    assert_validation_silent(&ctx);
}

/// `Query::full_stats` false: the kernels store each ray's count, found
/// and flags only, and the hits, counts and overflow flags are those of
/// the full record, on every backend; the words left out read back as
/// zero. Culling through the driver keeps the full record (its tie probe
/// reads it).
#[test]
fn lean_statistics_keep_counts_found_and_flags() {
    let ctx = ctx();
    let scene = Scene::load("builtin:shells").unwrap();
    let options = multihit::BuildOptions {
        own_bvh: true,
        ..Default::default()
    };
    let tracer = Tracer::with_options(&ctx, &scene, options).unwrap();
    let rays = Rays::camera(&scene.camera, 24, 16).unwrap();
    let mut backends = common::backends(&ctx, true);
    backends.push(multihit::Backend::Compute);
    for backend in backends {
        for (method, max_hits) in [
            (multihit::Method::Gather, MaxHits::All),
            (multihit::Method::Gather, MaxHits::N(3)),
            (multihit::Method::Cull, MaxHits::N(2)),
        ] {
            let full = Query {
                backend,
                method,
                max_hits,
                // Few slots, so some rays overflow (RAY_OVERFLOWED).
                capacity: 4,
                ..Query::default()
            };
            let lean = Query {
                full_stats: false,
                ..full.clone()
            };
            let what = format!("{backend:?} {method:?} {max_hits:?}");
            let (a, b) = (
                tracer.trace(&rays, &full).unwrap(),
                tracer.trace(&rays, &lean).unwrap(),
            );
            assert_eq!(a.offsets, b.offsets, "{what}");
            assert_eq!(a.hits, b.hits, "{what}");
            for (s, l) in a.stats.iter().zip(&b.stats) {
                assert_eq!(
                    (s.count, s.found, s.flags),
                    (l.count, l.found, l.flags),
                    "{what}"
                );
            }
            if max_hits == MaxHits::All {
                assert!(b.overflowed_rays() > 0, "{what}: no ray overflowed");
            }
            assert!(a.stats.iter().any(|s| s.candidates > 0), "{what}");
            if lean.counts_only() {
                assert!(
                    b.stats.iter().all(|s| s.swaps == 0
                        && s.candidates == 0
                        && s.passes == 1
                        && s.committed == f32::INFINITY
                        && s.simd.steps == 0),
                    "{what}: lean statistics with more than counts"
                );
            } else {
                assert_eq!(a.stats, b.stats, "{what}");
            }
        }
    }
    assert_validation_silent(&ctx);
}
