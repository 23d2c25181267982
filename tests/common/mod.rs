//! Shared fixtures: one device per test binary, with the Khronos validation
//! layer on where it is installed; any message it prints fails the test.

#![allow(dead_code)]

use multihit::reference::{compare, CompareOptions, Comparison, Reference};
use multihit::{Context, ContextOptions, Query, Rays, Scene, SortMode, Tracer};
use std::sync::{Arc, OnceLock};

pub fn ctx() -> Arc<Context> {
    static CTX: OnceLock<Arc<Context>> = OnceLock::new();
    CTX.get_or_init(|| {
        Context::new(&ContextOptions {
            validation: Some(true),
            ..Default::default()
        })
        .expect("a Vulkan device with ray tracing pipelines (run scripts/setup.sh)")
    })
    .clone()
}

/// Fails the test if the validation layer said anything.
pub fn assert_validation_silent(ctx: &Context) {
    let msgs = ctx.take_validation_messages();
    assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
}

pub fn options(q: &Query) -> CompareOptions {
    CompareOptions {
        merge: q.merge,
        sorted: q.method.always_sorted() || q.sort != SortMode::None,
    }
}

/// Traces `rays` on the GPU with `q` and compares with the reference.
pub fn gpu_vs_reference(scene: &Scene, rays: &Rays, q: &Query) -> Comparison {
    let ctx = ctx();
    let tracer = Tracer::new(&ctx, scene).expect("upload");
    let hits = tracer.trace(rays, q).expect("trace");
    let reference = Reference::new(scene).trace(rays);
    let c = compare(&hits, &reference, options(q));
    assert_validation_silent(&ctx);
    c
}

/// Compares a trace with the reference under `q`'s options and fails
/// unless every ray is exact.
pub fn assert_exact_list(
    what: &str,
    hits: &multihit::HitList,
    reference: &[Vec<multihit::reference::Crossing>],
    q: &Query,
) {
    assert_exact(what, &compare(hits, reference, options(q)));
}

pub fn assert_exact(what: &str, c: &Comparison) {
    assert!(
        c.exact(),
        "{what}: {:.3}% exact, missed {} extra {} order {}\n{}",
        c.exact_percent(),
        c.missed,
        c.extra,
        c.order_errors,
        c.examples.join("\n")
    );
}

/// The backends the device runs: the pipeline, plus the GLSL ray query
/// (and, with `wgsl`, the WGSL kernel) where it has ray queries.
pub fn backends(ctx: &Context, wgsl: bool) -> Vec<multihit::Backend> {
    use multihit::Backend;
    let mut b = vec![Backend::Pipeline];
    if ctx.info().ray_query {
        b.push(Backend::RayQuery);
        if wgsl {
            b.push(Backend::Wgsl);
        }
    }
    b
}

/// Traces `rays` (all hits, sorted, exact-size) and pairs each.
pub fn segments(
    scene: &Scene,
    rays: &[multihit::Ray],
    pairing: multihit::solid::Pairing,
) -> Vec<multihit::solid::RaySegments> {
    use multihit::{MaxHits, Output};
    let ctx = ctx();
    let tracer = Tracer::new(&ctx, scene).unwrap();
    let q = Query {
        max_hits: MaxHits::All,
        output: Output::Exact,
        ..Query::default()
    };
    let rays = Rays::from_list(rays.to_vec()).unwrap();
    let hits = tracer.trace(&rays, &q).unwrap();
    assert_validation_silent(&ctx);
    let pairer = multihit::solid::Pairer::new(scene, pairing);
    rays.rays
        .iter()
        .enumerate()
        .map(|(i, r)| pairer.pair(r, hits.ray(i)))
        .collect()
}
