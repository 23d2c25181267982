//! The own BVH's host build against Embree's on the same triangles, in one
//! run (no device needed): median wall ms of several builds per scene,
//! with the tree's references, its host walk (what traversal quality a
//! faster build may not lose) and a digest of the tree (a speed-up that
//! keeps it changed nothing else). `cargo bench --bench bvh_build --features
//! embree [-- SCENE...]`; `BUILDS=N` sets the builds per median (default 5),
//! `LEAF=N` the leaf size (default 4, a GPU tracer's; CPU tracers use 8).

use multihit::bvh::{Bvh, Instancing, Splits};
use multihit::{Rays, Scene};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // Triangles per leaf at most (4 by default, as on GPUs; CPU tracers use 8).
    let leaf: usize = std::env::var("LEAF")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4);
    let builds: usize = std::env::var("BUILDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5)
        .max(1);
    // `cargo bench` passes `--bench`; anything else names scenes.
    let mut names: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if names.is_empty() {
        names = ["m35", "ktank", "truck", "tank_car", "havoc"]
            .map(String::from)
            .to_vec();
    }
    println!(
        "{} threads, median of {builds} builds, leaves of at most {leaf} triangles; walk: all-hit host walk of 256x256 camera rays",
        rayon::current_num_threads()
    );
    println!(
        "{:<9} {:>8} {:>10} {:>11} {:>8} {:>8} {:>11} {:>11} {:>10} {:>11} {:>10} {:>8}",
        "scene",
        "tris",
        "spatial ms",
        "refs",
        "nodes/r",
        "tests/r",
        "lane n/t",
        "packet n/t",
        "object ms",
        "embree ms",
        "vs embree",
        "tree"
    );
    for name in names {
        let spec = if name.contains('.') {
            name.clone()
        } else {
            format!("builtin:{name}")
        };
        let scene = match Scene::load(&spec) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{name}: {e}");
                std::process::exit(1);
            }
        };
        let time = |splits: Splits| {
            let mut last = None;
            let ms = median(
                (0..builds)
                    .map(|_| {
                        let b = Bvh::build_leaves(&scene, Instancing::Flatten, splits, leaf);
                        let ms = b.build_ms;
                        last = Some(b);
                        ms
                    })
                    .collect(),
            );
            (ms, last.expect("at least one build"))
        };
        let (spatial_ms, bvh) = time(Splits::Spatial);
        let (object_ms, _) = time(Splits::Object);
        let rays = Rays::camera(&scene.camera, 256, 256).expect("camera rays");
        let walk = bvh.walk(&rays.rays, 256);
        let embree_ms = embree_ms(&scene, builds);
        println!(
            "{:<9} {:>8} {:>10.1} {:>11} {:>8.2} {:>8.2} {:>11} {:>11} {:>10.1} {:>11} {:>10} {:>8}",
            name,
            bvh.triangles,
            spatial_ms,
            format!(
                "{} +{:.0}%",
                bvh.tris.len(),
                (bvh.tris.len() as f64 / bvh.triangles.max(1) as f64 - 1.0) * 100.0
            ),
            walk.steps_per_ray,
            walk.tests_per_ray,
            format!("{:.1}/{:.1}", walk.lane_group_steps, walk.lane_group_tests),
            format!("{:.1}/{:.1}", walk.packet_steps, walk.packet_tests),
            object_ms,
            embree_ms.map_or("-".into(), |m| format!("{m:.1}")),
            embree_ms.map_or("-".into(), |m| format!("{:.2}x", spatial_ms / m)),
            digest(&bvh),
        );
    }
}

/// A short digest of the spatial tree's nodes and triangles: a faster
/// build that keeps it builds the very same tree.
fn digest(bvh: &Bvh) -> String {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    bytemuck::cast_slice::<_, u8>(&bvh.nodes).hash(&mut h);
    bytemuck::cast_slice::<_, u8>(&bvh.tris).hash(&mut h);
    format!("{:08x}", h.finish() as u32)
}

/// Median ms of Embree builds (device, geometry copies and commit: what
/// `Bvh::build` pays too, world transforms included).
#[cfg(feature = "embree")]
fn embree_ms(scene: &Scene, builds: usize) -> Option<f64> {
    let ms = (0..builds)
        .map(|_| {
            let t = Instant::now();
            let e = multihit::peer::embree::Embree::new(scene).expect("Embree build");
            let ms = t.elapsed().as_secs_f64() * 1e3;
            drop(e);
            ms
        })
        .collect();
    Some(median(ms))
}

#[cfg(not(feature = "embree"))]
fn embree_ms(_: &Scene, _: usize) -> Option<f64> {
    let _ = Instant::now;
    None
}
