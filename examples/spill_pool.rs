//! The measurement behind `Tracer::set_spill_pool`'s default: warm
//! every-hit calls as `trace_uncapped` and Python's `list_intersections`
//! make them (the sample's capacity and launches, counts-only statistics,
//! barycentrics, host sorting where it pays), with the pool off (every ray
//! past its slots traced again; the sample keeps its headroom) and on,
//! alternating one call of each per round so a drifting machine slows both
//! alike; wall and GPU ms, medians of the rounds, and the rays traced
//! again. The two results are checked equal, hit by hit.
//!
//! `cargo run --release --example spill_pool [-- SCENE... [--res N] [--rounds N]]`
//! (default: m35, truck, tank_car, ktank and havoc at 512x512, 15 rounds).

use multihit::{
    Backend, BuildOptions, Context, ContextOptions, MaxHits, Query, Rays, Scene, SortMode, Tracer,
};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mut scenes = Vec::new();
    let (mut res, mut rounds) = (512u32, 15usize);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |what: &str| -> usize {
            args.next()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{what} needs a number"))
        };
        match a.as_str() {
            "--res" => res = value("--res") as u32,
            "--rounds" => rounds = value("--rounds"),
            _ => scenes.push(a),
        }
    }
    if scenes.is_empty() {
        scenes = ["m35", "truck", "tank_car", "ktank", "havoc"]
            .map(|s| format!("builtin:{s}"))
            .to_vec();
    }
    let ctx = Context::new(&ContextOptions::default()).expect("a Vulkan device");
    println!(
        "{res}x{res} camera rays, all hits, compute backend, {} (median of {rounds} rounds)",
        ctx.info().name
    );
    println!("scene      traced again off / on   wall ms off / on   GPU ms off / on   wall on/off");
    for spec in &scenes {
        let scene = Scene::load(spec).expect("a scene");
        let rays = Rays::camera(&scene.camera, res, res).expect("rays");
        let options = BuildOptions {
            own_bvh: true,
            compute_only: true,
            ..Default::default()
        };
        let mut tracer = Tracer::with_options(&ctx, &scene, options).expect("upload");
        let q = Query {
            backend: Backend::Compute,
            max_hits: MaxHits::All,
            barycentrics: true,
            full_stats: false,
            sort: SortMode::Host,
            ..Query::default()
        };
        let (mut wall, mut gpu) = ([vec![], vec![]], [vec![], vec![]]);
        let mut redone = [0, 0];
        let mut first = [None, None];
        // One warm-up round, then the timed ones.
        for round in 0..=rounds {
            for on in [false, true] {
                tracer.set_spill_pool(if on { None } else { Some(0) });
                let t0 = Instant::now();
                let (hits, _, again, times) = tracer.trace_uncapped(&rays, &q).expect("a trace");
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let k = usize::from(on);
                redone[k] = again;
                if round > 0 {
                    wall[k].push(ms);
                    gpu[k].push(times.trace_ms);
                } else {
                    first[k] = Some(hits);
                }
            }
        }
        let [Some(off), Some(on)] = first else {
            unreachable!("both traced")
        };
        assert_eq!(off.offsets, on.offsets, "{spec}: hits per ray differ");
        assert!(off.hits == on.hits, "{spec}: hits differ");
        let [w0, w1] = wall.map(median);
        let [g0, g1] = gpu.map(median);
        println!(
            "{:<10} {:>8} / {:<8}       {w0:>7.1} / {w1:<7.1}   {g0:>6.1} / {g1:<6.1}    {:.2}",
            scene.name,
            redone[0],
            redone[1],
            w1 / w0
        );
    }
}
