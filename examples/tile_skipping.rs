//! The measurement behind `Tracer::set_tile_skipping`'s default: warm
//! every-hit calls of the compute backend (the sample's capacity and
//! launches, as `trace_uncapped` and Python's `list_intersections` run
//! them, counts-only statistics, host sorting where it pays) with and
//! without skipping the 8x8 ray tiles that miss the scene, alternating one
//! call of each per round so a drifting machine slows both alike; wall and
//! GPU ms, medians of the rounds. The two results are checked equal, hit by
//! hit and statistic by statistic.
//!
//! `cargo run --release --example tile_skipping [-- SCENE... [--res N] [--rounds N]]`
//! (default: m35, truck, tank_car and shells at 512x512, 15 rounds).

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
        scenes = ["m35", "truck", "tank_car", "shells"]
            .map(|s| format!("builtin:{s}"))
            .to_vec();
    }
    let ctx = Context::new(&ContextOptions::default()).expect("a Vulkan device");
    println!(
        "{res}x{res} camera rays, all hits, compute backend, {} (median of {rounds} rounds)",
        ctx.info().name
    );
    println!("scene      tiles skipped   wall ms off / on   GPU ms off / on   wall on/off");
    for spec in &scenes {
        let scene = Scene::load(spec).expect("a scene");
        let rays = Rays::camera(&scene.camera, res, res).expect("rays");
        let options = BuildOptions {
            own_bvh: true,
            compute_only: true,
            ..Default::default()
        };
        let mut tracer = Tracer::with_options(&ctx, &scene, options).expect("upload");
        let mut q = Query {
            backend: Backend::Compute,
            max_hits: MaxHits::All,
            barycentrics: true,
            full_stats: false,
            sort: SortMode::Host,
            ..Query::default()
        };
        q.traversal = tracer.traversal_for(&rays, &q).expect("a kernel");
        let sample = tracer.sample_for_trace(&rays, &q).expect("a sample");
        if !sample.host_sort_pays() {
            q.sort = SortMode::Progressive;
        }
        q.capacity = sample.capacity;
        let tile = sample.tile_rays(rays.len());
        let (mut wall, mut gpu) = ([vec![], vec![]], [vec![], vec![]]);
        let mut first = [None, None];
        let mut skipped = 0;
        // One warm-up round, then the timed ones.
        for round in 0..=rounds {
            for on in [false, true] {
                tracer.set_tile_skipping(on);
                let t0 = Instant::now();
                let (hits, _, times) = tracer
                    .trace_tiles_complete_joined(&rays, &q, tile)
                    .expect("a trace");
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let k = usize::from(on);
                if on {
                    skipped = tracer.take_skipped_tiles();
                }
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
        assert!(
            off.stats
                .iter()
                .zip(&on.stats)
                .all(|(a, b)| bytemuck::bytes_of(a) == bytemuck::bytes_of(b)),
            "{spec}: statistics differ"
        );
        let tiles = (res as u64).div_ceil(8).pow(2);
        let [w0, w1] = wall.map(median);
        let [g0, g1] = gpu.map(median);
        println!(
            "{:<10} {:>5} of {:<5}   {w0:>7.1} / {w1:<7.1}   {g0:>6.1} / {g1:<6.1}    {:.2}",
            scene.name,
            skipped,
            tiles,
            w1 / w0
        );
    }
}
