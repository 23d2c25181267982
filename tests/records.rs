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
