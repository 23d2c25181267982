//! Criterion benches for the gather, sort and culling paths on a small scene. Each iteration
//! is timed on the GPU (timestamp queries around traversal and sort), not on
//! the host, so uploads and readback do not count.

use criterion::{criterion_group, criterion_main, Criterion};
use multihit::{
    Context, ContextOptions, HitLayout, MaxHits, Method, Query, Rays, Scene, SortMode, Tracer,
};
use std::time::Duration;

fn gather(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions::default()).expect("a Vulkan device with ray tracing");
    let scene = Scene::load("builtin:truck").expect("scene");
    let tracer = Tracer::new(&ctx, &scene).expect("upload");
    let rays = Rays::camera(&scene.camera, 64, 64).expect("rays");
    let queries = [
        Query::first_hit(),
        Query {
            sort: SortMode::None,
            ..Query::default()
        },
        Query::default(),
        Query {
            sort: SortMode::PostPass,
            ..Query::default()
        },
        Query {
            layout: HitLayout::Soa,
            ..Query::default()
        },
        Query {
            max_hits: MaxHits::N(4),
            ..Query::default()
        },
        // Node culling against keep-N at the same N.
        Query {
            method: Method::Cull,
            max_hits: MaxHits::N(4),
            ..Query::default()
        },
        Query {
            method: Method::Cull,
            max_hits: MaxHits::N(1),
            ..Query::default()
        },
    ];
    let mut g = c.benchmark_group("truck_64x64");
    g.sample_size(10).warm_up_time(Duration::from_millis(500));
    for q in queries {
        g.bench_function(q.label(), |b| {
            b.iter_custom(|iters| {
                let (_, times) = tracer
                    .trace_frames(&rays, &q, 0, iters as u32)
                    .expect("trace");
                Duration::from_secs_f64(times.iter().map(|t| t.total_ms()).sum::<f64>() * 1e-3)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, gather);
criterion_main!(benches);
