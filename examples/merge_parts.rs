//! The measurement behind `BlasMode::Auto` (`BuildPlan::AUTO_RULE`): many
//! single-use parts traced with one BLAS per mesh against all of them
//! merged into one BLAS, both in the default spatial order. Synthetic
//! scenes of 3000, 500 and 100 closed parts (8, 128 and 800 triangles),
//! 128x128 camera rays, median GPU ms of 5 frames after one warm-up.
//!
//! `cargo run --release --example merge_parts`

use glam::{DAffine3, DVec3};
use multihit::scene::{Geometry, Instance, Mesh};
use multihit::{
    Backend, BlasMode, BuildOptions, Context, ContextOptions, Query, Rays, Scene, Tracer,
};

/// A closed, lathe-like blob of `4 sub x sub` quads around `c`.
fn blob(c: DVec3, r: f64, sub: u32) -> Geometry {
    let n = 4 * sub;
    let mut pos = Vec::new();
    for k in 0..n {
        let a = k as f64 / n as f64 * std::f64::consts::TAU;
        for h in 0..=sub {
            let z = h as f64 / sub as f64 * 2.0 - 1.0;
            let rr = (1.0 - z * z).sqrt();
            pos.push(
                (c + r * DVec3::new(rr * a.cos(), rr * a.sin(), z))
                    .as_vec3()
                    .to_array(),
            );
        }
    }
    let w = sub + 1;
    let mut tris = Vec::new();
    for k in 0..n {
        let k2 = (k + 1) % n;
        for h in 0..sub {
            let (a, b) = (k * w + h, k2 * w + h);
            tris.push([a, b, a + 1]);
            tris.push([b, b + 1, a + 1]);
        }
    }
    Geometry::new(&pos, &tris).expect("a valid blob")
}

fn main() {
    let ctx = Context::new(&ContextOptions::default()).expect("a Vulkan device");
    let mut seed = 12345u64;
    let mut unit = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    println!("parts tris/part BLAS      first-hit ms  all-hit ms  rq all-hit ms");
    for (parts, sub) in [(3000usize, 1u32), (500, 4), (100, 10)] {
        let mut meshes = Vec::new();
        let mut instances = Vec::new();
        for i in 0..parts {
            let c = DVec3::new(unit(), unit(), unit());
            meshes.push(Mesh {
                name: format!("part{i}"),
                geometries: vec![blob(c, 0.02 + 0.03 * unit(), sub)],
            });
            instances.push(Instance {
                name: format!("part{i}"),
                mesh: i,
                transform: DAffine3::IDENTITY,
            });
        }
        let scene = Scene::new("parts", meshes, instances).expect("a valid scene");
        let rays = Rays::camera(&scene.camera, 128, 128).expect("rays");
        for blas in [BlasMode::PerMesh, BlasMode::Merged] {
            let options = BuildOptions {
                blas,
                ..Default::default()
            };
            let tracer = Tracer::with_options(&ctx, &scene, options).expect("upload");
            let mut row = Vec::new();
            for q in [
                Query::first_hit(),
                Query::default(),
                Query {
                    backend: Backend::RayQuery,
                    ..Query::default()
                },
            ] {
                if q.backend == Backend::RayQuery && !ctx.info().ray_query {
                    row.push(f64::NAN);
                    continue;
                }
                let (_, times) = tracer.trace_frames(&rays, &q, 1, 5).expect("trace");
                let mut ms: Vec<f64> = times.iter().map(|t| t.total_ms()).collect();
                ms.sort_by(f64::total_cmp);
                row.push(ms.get(ms.len() / 2).copied().unwrap_or(f64::NAN));
            }
            println!(
                "{parts:5} {:9} {:9} {:12.2} {:11.2} {:14.2}",
                scene.instance_triangle_count() / parts,
                blas.name(),
                row[0],
                row[1],
                row[2]
            );
        }
    }
}
