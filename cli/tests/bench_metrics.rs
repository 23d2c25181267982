//! The benchmark's figures where the answer is known by construction, and
//! its output files (written and parseable).

mod common;

use common::{assert_validation_silent, ctx};
use multihit::verify::ReferenceSample;
use multihit::{Backend, Hit, MaxHits, Query, Ray, Rays, Scene, SortMode, Tracer};
use multihit_cli::bench::{measure, BenchDoc, Profile, Protocol};
use std::process::Command;

const ONE_FRAME: Protocol = Protocol {
    warmup: 0,
    frames: 1,
    slow_ms: 1e12,
};

/// A ray down the z axis near the centre of `sheets`: 16 sheets, one
/// crossing each, clear of their triangles' shared edges.
fn central_ray() -> Ray {
    Ray::new([0.0131, 0.0213, 3.0], [0.0, 0.0, -1.0])
}

/// A ray that leaves the scene without a hit.
fn missing_ray() -> Ray {
    Ray::new([0.0131, 0.0213, 3.0], [0.0, 0.0, 1.0])
}

fn sheets() -> Scene {
    Scene::load("builtin:sheets").unwrap()
}

#[test]
fn sheets_central_rays_have_16_hits_and_capped_buffers_drop_them() {
    let ctx = ctx();
    let scene = sheets();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::from_list(vec![central_ray(); 64]).unwrap();
    let reference = ReferenceSample::new(&scene, &rays, 1 << 20);
    assert_eq!(reference.max_crossings(), 16);
    for backend in [Backend::Pipeline, Backend::RayQuery] {
        let q = Query {
            backend,
            ..Query::default()
        };
        let (row, _) = measure(&scene, &tracer, &rays, &q, ONE_FRAME, Some(&reference)).unwrap();
        assert_eq!(row.hits_per_ray, 16.0, "{}", row.config);
        // 64 rays x 128 slots x 8 bytes for 16 hits each: 64 bytes per hit.
        assert_eq!(row.hit_bytes, 64 * 128 * 8);
        assert_eq!(row.bytes_per_hit, 64.0);
        assert_eq!(row.max_hits_per_ray, 16);
        assert_eq!(row.overflowed_rays, 0);
        assert_eq!(row.accuracy.unwrap().exact_percent, 100.0);
        // All-hit into 8 slots: every ray overflows, keeps its 8 closest, and
        // the accuracy check counts the 8 dropped as missed.
        let capped = Query { capacity: 8, ..q };
        let (row, _) =
            measure(&scene, &tracer, &rays, &capped, ONE_FRAME, Some(&reference)).unwrap();
        assert_eq!(row.hits_per_ray, 8.0);
        assert_eq!(row.overflowed_rays, 64);
        let a = row.accuracy.unwrap();
        assert_eq!((a.exact_percent, a.missed, a.extra), (0.0, 8 * 64, 0));
    }
    assert_validation_silent(&ctx);
}

/// Swaps the progressive insertion sort makes: the inversions of the
/// arrival order. Selection sort: one swap per position whose minimum is
/// elsewhere.
fn insertion_swaps(arrival: &[Hit]) -> u32 {
    let mut n = 0;
    for (i, a) in arrival.iter().enumerate() {
        n += arrival[..i].iter().filter(|b| a.less(b)).count() as u32;
    }
    n
}

fn selection_swaps(arrival: &[Hit]) -> u32 {
    let mut v = arrival.to_vec();
    let mut n = 0;
    for i in 0..v.len() {
        let m = (i..v.len()).fold(i, |m, j| if v[j].less(&v[m]) { j } else { m });
        if m != i {
            v.swap(i, m);
            n += 1;
        }
    }
    n
}

#[test]
fn swap_counts_follow_the_arrival_order() {
    // Unsorted gathering appends in the order traversal reports hits (no
    // merging, no overflow), and traversal of one ray through one BVH is
    // the same in every pass: so its order predicts both sorts' swaps.
    let ctx = ctx();
    let scene = Scene::load("builtin:m35").unwrap();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let rays = Rays::camera(&scene.camera, 24, 24).unwrap();
    for backend in [Backend::Pipeline, Backend::RayQuery] {
        let q = |sort| Query {
            backend,
            sort,
            merge: false,
            ..Query::default()
        };
        let arrival = tracer.trace(&rays, &q(SortMode::None)).unwrap();
        let prog = tracer.trace(&rays, &q(SortMode::Progressive)).unwrap();
        let post = tracer.trace(&rays, &q(SortMode::PostPass)).unwrap();
        let mut total = 0;
        for i in 0..rays.len() {
            let a = arrival.ray(i);
            assert!(a.len() < 128, "ray {i} overflowed");
            assert_eq!(
                prog.stats[i].swaps,
                insertion_swaps(a),
                "{backend:?} ray {i}"
            );
            assert_eq!(
                post.stats[i].swaps,
                selection_swaps(a),
                "{backend:?} ray {i}"
            );
            total += prog.stats[i].swaps;
        }
        assert!(total > 0, "m35 should make the sort work");
    }
    assert_validation_silent(&ctx);
}

#[test]
fn sort_simd_utilisation_is_one_for_uniform_rays_and_half_for_half() {
    let ctx = ctx();
    if !ctx.info().ballot_compute || !ctx.info().ray_query {
        eprintln!("device has no ballots in compute or no ray queries: nothing to measure");
        return;
    }
    let subgroup = ctx.info().subgroup_size as usize;
    let scene = sheets();
    let tracer = Tracer::new(&ctx, &scene).unwrap();
    let uniform = Rays::from_list(vec![central_ray(); 256]).unwrap();
    // Lanes alternate between a ray with 16 hits and one with none.
    let half = Rays::from_list(
        (0..256)
            .map(|i| {
                if i % 2 == 0 {
                    central_ray()
                } else {
                    missing_ray()
                }
            })
            .collect(),
    )
    .unwrap();
    for sort in [SortMode::Progressive, SortMode::PostPass] {
        let q = Query {
            backend: Backend::RayQuery,
            sort,
            ..Query::default()
        };
        let (row, _) = measure(&scene, &tracer, &uniform, &q, ONE_FRAME, None).unwrap();
        let u = row.sort_simd.expect("measured");
        assert!((u - 1.0).abs() < 1e-4, "{}: uniform rays {u}", row.config);
        assert!(row.sort_steps_per_ray > 0.0);
        let (row, _) = measure(&scene, &tracer, &half, &q, ONE_FRAME, None).unwrap();
        let u = row.sort_simd.expect("measured");
        if subgroup > 1 {
            assert!((u - 0.5).abs() < 1e-3, "{}: half the lanes {u}", row.config);
        }
    }
    // The pipeline's any-hit sort: measured only where any-hit has ballots.
    let q = Query::default();
    let (row, _) = measure(&scene, &tracer, &uniform, &q, ONE_FRAME, None).unwrap();
    assert_eq!(row.sort_simd.is_some(), ctx.info().ballot_any_hit);
    assert_validation_silent(&ctx);
}

#[test]
fn profiles_and_the_reference_sample() {
    assert_eq!(Profile::Paper.resolution(), (1024, 1024));
    assert_eq!(Profile::Paper.protocol().frames, 100);
    let scene = sheets();
    let rays = Rays::camera(&scene.camera, 40, 40).unwrap();
    let s = ReferenceSample::new(&scene, &rays, 100);
    assert_eq!(s.checked_rays(), 100);
    let ix = s.indices.as_ref().unwrap();
    assert_eq!((ix[0], ix[99]), (0, 99 * 1600 / 100));
    assert!(ix.windows(2).all(|w| w[0] < w[1]));
}

fn multihit(args: &[&str]) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_multihit"));
    cmd.args(args);
    // The end-to-end rows' BVH cache in a folder of this test's.
    let caches = std::env::temp_dir().join(format!("multihit-bench-caches-{}", std::process::id()));
    common::own_caches(&mut cmd, &caches);
    let out = cmd.output().expect("run multihit");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (img.width(), img.height())
}

#[test]
fn bench_writes_every_output_and_compare_reads_them() {
    let dir = std::env::temp_dir().join(format!("multihit-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let (code, stdout, stderr) = multihit(&[
        "bench",
        "--scene",
        "builtin:grid",
        "--res",
        "16x16",
        "--frames",
        "1",
        "--warmup",
        "0",
        "--validation",
        "--out",
        out,
    ]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    for title in [
        "paper Figure 4",
        "paper Table 1",
        "Speed against accuracy",
        "Stability on the stress scenes",
    ] {
        assert!(stdout.contains(title), "{title} not printed:\n{stdout}");
    }
    let doc = BenchDoc::read(&dir.join("results.json")).unwrap();
    assert!(doc.rows.len() > 40, "{} rows", doc.rows.len());
    assert_eq!(doc.resolution, Some((16, 16)));
    // The stability report: every stress scene, exact methods exact.
    for name in multihit::scene::stress_names() {
        assert!(
            doc.stability.iter().any(|r| r.scene == *name),
            "{name} missing"
        );
    }
    assert!(doc.stability.iter().all(|r| r.ok()));
    // Every exact method is exact; the epsilon re-trace is not (grid's
    // coincident copy and shared edges defeat it), and neither are the
    // capped buffers.
    for r in &doc.rows {
        let a = r.accuracy.expect("checked");
        assert_eq!(a.checked_rays, 256);
        if r.query.method.is_exact() && r.query.capacity == Query::default().capacity {
            assert_eq!(a.exact_percent, 100.0, "{}", r.config);
        }
    }
    let inexact = |f: fn(&Query) -> bool| {
        doc.rows
            .iter()
            .filter(|r| f(&r.query))
            .any(|r| r.accuracy.unwrap().exact_percent < 100.0)
    };
    assert!(inexact(|q| q.method == multihit::Method::EpsRetrace));
    assert!(inexact(|q| q.max_hits == MaxHits::All && q.capacity < 128));
    let csv = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), doc.rows.len() + 1);
    let columns = lines[0].split(',').count();
    assert!(lines.iter().all(|l| l.split(',').count() == columns));
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("paper Table 1") && report.contains("charts/grid-accuracy.png"));
    assert!(report.contains("Stability on the stress scenes"));
    // End to end: each backend as a fresh process and on the warm tracer,
    // wall clock at least the GPU time, the same hits both ways.
    assert!(report.contains("## End to end") && stdout.contains("End to end"));
    for mode in ["fresh process", "fresh process, BVH cached", "warm tracer"] {
        assert!(
            doc.end_to_end.iter().any(|r| r.mode == mode),
            "{mode} missing"
        );
    }
    for r in &doc.end_to_end {
        assert!(r.wall_ms >= r.gpu_ms && r.gpu_ms > 0.0, "{r:?}");
        assert!(r.hits > 0 && r.hit_slot_bytes > 0, "{r:?}");
        if cfg!(target_os = "linux") {
            assert!(r.peak_rss_mb.is_some_and(|m| m > 1.0), "{r:?}");
        }
        let other = doc
            .end_to_end
            .iter()
            .find(|o| o.backend == r.backend && o.mode != r.mode)
            .expect("both modes");
        assert_eq!(r.hits, other.hits, "{r:?} {other:?}");
    }
    assert_eq!(doc.charts.len(), 2);
    assert_eq!(doc.heatmaps.len(), 3);
    for f in doc.charts.iter().chain(&doc.heatmaps) {
        let (w, h) = png_size(&dir.join(f));
        assert!(w > 100 && h > 100, "{f}: {w}x{h}");
    }
    let json = dir.join("results.json");
    let j = json.to_str().unwrap();
    let (code, stdout, stderr) = multihit(&["bench", "--compare", j, j]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("first-hit") && stdout.contains("1.00x"),
        "{stdout}"
    );
    let (code, _, stderr) = multihit(&["bench", "--compare", j, "/nonexistent/results.json"]);
    assert!(
        code != 0 && code != 101 && stderr.contains("nonexistent"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn render_writes_each_picture() {
    let dir = std::env::temp_dir().join(format!("multihit-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for image in ["hits", "swaps", "simd", "depth"] {
        let png = dir.join(format!("{image}.png"));
        let (code, stdout, stderr) = multihit(&[
            "render",
            "--scene",
            "builtin:m35",
            "--res",
            "24x16",
            "--image",
            image,
            "-o",
            png.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{image}: {stdout}\n{stderr}");
        let (w, h) = png_size(&png);
        assert!(w > 24 && h > 16);
    }
    let (code, _, stderr) = multihit(&["render", "--scene", "builtin:m35", "--rays", "x.csv"]);
    assert!(
        code != 0 && code != 101 && stderr.contains("camera"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn info_reports_scene_memory_with_instancing() {
    let (code, stdout, stderr) = multihit(&["info", "--scene", "builtin:sheets", "--json"]);
    assert_eq!(code, 0, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let s = &v["scene"];
    let unique = s["triangles_unique"].as_u64().unwrap();
    assert_eq!(s["instances"].as_u64(), Some(16));
    assert_eq!(s["triangles_instanced"].as_u64(), Some(16 * unique));
    let m = &s["memory"];
    // One mesh's vertices and indices on the device, not 16 copies.
    let index = m["index_bytes"].as_u64().unwrap();
    assert!(
        index >= 12 * unique && index < 12 * unique + 4096,
        "{index}"
    );
    for k in [
        "vertex_bytes",
        "blas_bytes",
        "blas_bytes_compacted",
        "tlas_bytes",
        "scratch_bytes",
    ] {
        assert!(m[k].as_u64().unwrap() > 0, "{k}");
    }
    assert!(m["blas_bytes_compacted"].as_u64() <= m["blas_bytes"].as_u64());
}

/// `bench --peer embree` adds the compute rows and times Embree beside
/// them; a build without Embree says "not installed" and still runs.
#[test]
fn bench_peer_embree_table() {
    let dir = std::env::temp_dir().join(format!("multihit-bench-peer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (code, stdout, stderr) = multihit(&[
        "bench",
        "--scene",
        "builtin:m35",
        "--res",
        "24x24",
        "--frames",
        "1",
        "--warmup",
        "0",
        "--backend",
        "compute",
        "--no-sweep",
        "--no-stress",
        "--no-builds",
        "--no-end-to-end",
        "--peer",
        "embree",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(stdout.contains("Against Embree"), "{stdout}");
    let doc = BenchDoc::read(&dir.join("results.json")).unwrap();
    let jobs: Vec<&str> = doc.peer.iter().map(|r| r.peer_query.as_str()).collect();
    for job in [
        "first hit",
        "all hits (unsorted)",
        "N=4 closest, culled",
        "N=1 closest, culled",
    ] {
        assert!(jobs.contains(&job), "{job} missing: {jobs:?}");
    }
    for r in &doc.peer {
        assert!(r.multihit_ms > 0.0, "{r:?}");
        let row = doc
            .rows
            .iter()
            .find(|b| b.config == r.config)
            .expect("its row");
        assert_eq!(row.query.backend, multihit::Backend::Compute);
        if cfg!(feature = "embree") {
            let (ms, hits) = (r.embree_ms.unwrap(), r.embree_hits.unwrap());
            assert!(ms > 0.0 && hits > 0, "{r:?}");
            assert!((r.speed_vs_embree.unwrap() - ms / r.multihit_ms).abs() < 1e-9);
            // Embree returns what multihit returns, up to shared-edge doubles.
            if r.peer_query.starts_with("N=") || r.peer_query == "first hit" {
                assert!(
                    hits.abs_diff(row.hits) * 100 <= row.hits,
                    "{r:?}: {}",
                    row.hits
                );
            }
        } else {
            assert!(r.embree_ms.is_none() && stdout.contains("not installed"));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
