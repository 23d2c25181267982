//! Bad input gets a clear error and a non-zero exit status, never a panic
//! (Rust's panic exit status is 101) or a hang.

use std::path::PathBuf;
use std::process::Command;

fn multihit(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_multihit"))
        .args(args)
        .output()
        .expect("run multihit");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    (out.status.code().unwrap_or(-1), stderr)
}

fn assert_fails(args: &[&str], needle: &str) {
    let (code, err) = multihit(args);
    assert!(code != 0 && code != 101, "{args:?}: exit {code}\n{err}");
    assert!(!err.contains("panicked"), "{args:?} panicked:\n{err}");
    assert!(
        err.to_lowercase().contains(&needle.to_lowercase()),
        "{args:?}: {needle:?} not in\n{err}"
    );
}

fn temp(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("multihit-bad-input-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn base64(data: &[u8]) -> String {
    const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in data.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// A one-triangle .gltf with an embedded buffer; `mode` 4 is triangles.
fn gltf(positions: [[f32; 3]; 3], mode: u32) -> Vec<u8> {
    let bytes: Vec<u8> = positions
        .iter()
        .flatten()
        .flat_map(|f| f.to_le_bytes())
        .collect();
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"mode":{mode}}}]}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}],
"bufferViews":[{{"buffer":0,"byteLength":36}}],
"buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{}"}}]}}"#,
        base64(&bytes)
    )
    .into_bytes()
}

const TRI: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

#[test]
fn a_valid_gltf_traces() {
    let p = temp("ok.gltf", &gltf(TRI, 4));
    let (code, err) = multihit(&["trace", "--scene", p.to_str().unwrap(), "--res", "8x8"]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn missing_file() {
    assert_fails(
        &["trace", "--scene", "/nonexistent/scene.glb"],
        "nonexistent",
    );
}

#[test]
fn malformed_gltf() {
    let p = temp("bad.glb", b"glTF\x02\0\0\0garbage that is not a glb");
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "error");
    let p = temp("bad.gltf", b"{ this is not json");
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "error");
}

#[test]
fn no_triangles() {
    let p = temp("points.gltf", &gltf(TRI, 0)); // mode 0: points
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "no triangles");
}

#[test]
fn nan_vertex() {
    let p = temp(
        "nan.gltf",
        &gltf([[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]], 4),
    );
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "not finite");
}

#[test]
fn unknown_builtin() {
    assert_fails(&["trace", "--scene", "builtin:teapot"], "unknown built-in");
}

#[test]
fn zero_max_hits() {
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--max-hits", "0"],
        "at least 1",
    );
    assert_fails(
        &["verify", "--scene", "builtin:grid", "--max-hits", "4,0"],
        "at least 1",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--capacity", "0"],
        "at least 1",
    );
}

#[test]
fn resolution_past_limits() {
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--res", "0x16"],
        "empty",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--res", "100000x100000"],
        "2^28",
    );
    // One ray's 65536 slots x 8 bytes (512 KiB) over a 256 KiB budget: no
    // tile can hold a ray.
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--res",
            "64x64",
            "--capacity",
            "65536",
            "--memory-budget",
            "256K",
        ],
        "memory budget",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--memory-budget", "12Q"],
        "not a size",
    );
}

#[test]
fn bad_ray_files() {
    let p = temp("nan.csv", b"0,0,-1,0,0,nan\n");
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--rays",
            p.to_str().unwrap(),
        ],
        "not finite",
    );
    let p = temp("short.ray", b"RAY1\x01\0\0\0\x05\0\0\0\0\0\0\0");
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--rays",
            p.to_str().unwrap(),
        ],
        "error",
    );
    let p = temp("zero.csv", b"0,0,-1,0,0,0\n");
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--rays",
            p.to_str().unwrap(),
        ],
        "zero direction",
    );
}

#[test]
fn verify_reports_and_exits_zero_when_exact() {
    let out = Command::new(env!("CARGO_BIN_EXE_multihit"))
        .args([
            "verify",
            "--scene",
            "builtin:truck",
            "--res",
            "16x16",
            "--max-hits",
            "1,all",
            "--backend",
            "pipeline",
            "--method",
            "gather",
            "--validation",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // first-hit + 2 layouts x 3 sorts x 2 N + all hits uncapped
    assert_eq!(
        stdout.lines().last(),
        Some("verify: 14/14 configurations exact"),
        "{stdout}"
    );
}

#[test]
fn verify_reports_inexact_methods_without_failing() {
    let out = Command::new(env!("CARGO_BIN_EXE_multihit"))
        .args([
            "verify",
            "--scene",
            "builtin:shells",
            "--res",
            "16x16",
            "--max-hits",
            "4",
            "--layout",
            "aos",
        ])
        .args([
            "--sort",
            "progressive",
            "--method",
            "eps-retrace",
            "--retrace-eps",
            "0.1",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    assert!(
        stdout.contains("inexact methods (reported, not failed)"),
        "{stdout}"
    );
    // Only the first-hit baselines (one per backend with a first-hit
    // kernel: pipeline, ray query, compute per traversal) are owed
    // exactness here.
    let first_hits = stdout.lines().filter(|l| l.contains("first-hit ")).count();
    assert!(first_hits >= 3, "{stdout}");
    assert_eq!(
        stdout.lines().last(),
        Some(format!("verify: {first_hits}/{first_hits} configurations exact").as_str()),
        "{stdout}"
    );
}

#[test]
fn trace_takes_one_configuration_and_honours_it() {
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--backend", "all"],
        "one configuration",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--method", "all"],
        "one configuration",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--method", "cull"],
        "N closest",
    );
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--backend",
            "wgsl",
            "--method",
            "next-hit",
        ],
        "WGSL",
    );
    let (code, err) = multihit(&[
        "trace",
        "--scene",
        "builtin:grid",
        "--res",
        "8x8",
        "--method",
        "cull",
        "--max-hits",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("cull/aos/progressive/N=2"), "{err}");
    // The compute backend's kernel: one, and only with that backend.
    let grid = ["trace", "--scene", "builtin:grid", "--res", "8x8"];
    let with = |extra: &[&'static str]| [&grid[..], extra].concat();
    assert_fails(
        &with(&["--backend", "compute", "--traversal", "lane,packet"]),
        "one configuration",
    );
    assert_fails(
        &with(&["--backend", "compute", "--traversal", "all"]),
        "one configuration",
    );
    assert_fails(&with(&["--traversal", "packet"]), "--backend compute");
    assert_fails(
        &with(&["--backend", "compute", "--traversal", "diagonal"]),
        "invalid value",
    );
    let (code, err) = multihit(&with(&[
        "--backend",
        "compute",
        "--traversal",
        "packet",
        "--max-hits",
        "3",
    ]));
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("compute-packet/aos/progressive/N=3"), "{err}");
}

fn trace_rays(file: &std::path::Path) -> Vec<String> {
    vec![
        "trace".into(),
        "--scene".into(),
        "builtin:grid".into(),
        "--rays".into(),
        file.to_str().unwrap().into(),
    ]
}

fn fails(args: &[String], needle: &str) {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    assert_fails(&a, needle);
}

#[test]
fn infinite_vertex_and_out_of_range_index() {
    let p = temp(
        "inf.gltf",
        &gltf(
            [[0.0, 0.0, 0.0], [f32::INFINITY, 0.0, 0.0], [0.0, 1.0, 0.0]],
            4,
        ),
    );
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "not finite");
    // Indices past the three vertices: an index accessor over u16 [0, 1, 7].
    let pos: Vec<u8> = TRI.iter().flatten().flat_map(|f| f.to_le_bytes()).collect();
    let idx: Vec<u8> = [0u16, 1, 7, 0]
        .iter()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    let text = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"mode":4}}]}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
"bufferViews":[{{"buffer":0,"byteLength":36}},{{"buffer":1,"byteLength":6}}],
"buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{}"}},
{{"byteLength":8,"uri":"data:application/octet-stream;base64,{}"}}]}}"#,
        base64(&pos),
        base64(&idx)
    );
    let p = temp("index.gltf", text.as_bytes());
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "uses vertex 7");
}

#[test]
fn truncated_glb_and_missing_buffer() {
    let glb = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenes/brlcad/ktank.glb"
    ))
    .unwrap();
    let p = temp("cut.glb", &glb[..glb.len() / 2]);
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "malformed");
    let text = String::from_utf8(gltf(TRI, 4)).unwrap();
    let uri = text.find("data:").unwrap();
    let end = text[uri..].find('"').unwrap() + uri;
    let text = format!("{}missing.bin{}", &text[..uri], &text[end..]);
    let p = temp("missing.gltf", text.as_bytes());
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "missing.bin");
}

#[test]
fn point_and_line_primitives_are_skipped_with_a_warning() {
    // One mesh: a triangle primitive and a lines primitive over the same positions.
    let text = String::from_utf8(gltf(TRI, 4)).unwrap().replace(
        r#""primitives":[{"attributes":{"POSITION":0},"mode":4}]"#,
        r#""primitives":[{"attributes":{"POSITION":0},"mode":4},{"attributes":{"POSITION":0},"mode":1}]"#,
    );
    let p = temp("mixed.gltf", text.as_bytes());
    let (code, err) = multihit(&["trace", "--scene", p.to_str().unwrap(), "--res", "4x4"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning") && err.contains("Lines"), "{err}");
    // Only lines: nothing left to trace.
    let p = temp("lines.gltf", &gltf(TRI, 1));
    assert_fails(&["trace", "--scene", p.to_str().unwrap()], "no triangles");
}

#[test]
fn bad_rays_zero_rays_and_unreadable_files() {
    fails(
        &trace_rays(&temp("inf.csv", b"0,0,-1,0,0,inf\n")),
        "not finite",
    );
    fails(&trace_rays(&temp("empty.csv", b"")), "no rays");
    fails(
        &trace_rays(&temp("tmax.csv", b"0,0,-1,0,0,1,2,1\n")),
        "tmax",
    );
    fails(&trace_rays(&std::env::temp_dir()), "directory");
    fails(
        &trace_rays(std::path::Path::new("/nonexistent/rays.csv")),
        "nonexistent",
    );
}

#[test]
fn absurd_budgets() {
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--capacity",
            "4000000000",
        ],
        "more than the supported",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--max-hits", "99999999"],
        "more than the supported",
    );
    assert_fails(
        &["bench", "--scene", "builtin:grid", "--res", "0x0"],
        "empty",
    );
    assert_fails(
        &["render", "--scene", "builtin:grid", "--res", "70000x70000"],
        "2^28",
    );
}

/// `trace` streams csv and bin tile by tile: a trace split into 15 tiles by
/// a small budget at a fixed capacity writes the same csv as one uncapped
/// launch (the default: sampled slots, overflowed rays traced again), and
/// its bin file parses back to the same hits; uncapped tiles too.
#[test]
fn trace_streams_csv_and_bin_tile_by_tile() {
    let dir = std::env::temp_dir().join(format!("multihit-stream-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |extra: &[&str], file: &str| {
        let p = dir.join(file);
        let mut args = vec!["trace", "--scene", "builtin:m35", "--res", "40x30", "-o"];
        let ps = p.to_str().unwrap().to_string();
        args.push(&ps);
        args.extend_from_slice(extra);
        let (code, err) = multihit(&args);
        assert_eq!(code, 0, "{err}");
        (std::fs::read(&p).unwrap(), err)
    };
    let (whole, _) = run(&[], "whole.csv");
    // 30 rows of 40 rays x 128 slots x 8-byte records: two rows per 100 KiB tile.
    let fixed = ["--capacity", "128", "--memory-budget", "100K"];
    let (tiled, err) = run(&fixed, "tiled.csv");
    assert!(err.contains("15 launches"), "{err}");
    assert_eq!(whole, tiled);
    // Uncapped tiles (at 6 KiB, a few rows each at the sampled capacity).
    let (uncapped, err) = run(&["--memory-budget", "6K"], "uncapped.csv");
    assert!(
        err.contains("rays traced again") && !err.contains(" 1 launch "),
        "{err}"
    );
    assert_eq!(whole, uncapped);
    let (bin, _) = run(&fixed, "tiled.bin");
    // Parse: header, tiles, end marker; rebuild the csv rows.
    let u32_at = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let u64_at = |b: &[u8], o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
    assert_eq!(&bin[..4], b"MHIT");
    assert_eq!(
        (u32_at(&bin, 4), u64_at(&bin, 8), u32_at(&bin, 16)),
        (2, 1200, 16)
    );
    // Fields t, inst, geom, prim (mask bits 0-3).
    assert_eq!(u32_at(&bin, 20), 0b1111);
    let mut o = 32;
    let mut rows = String::from("ray,rank,t,inst,geom,prim\n");
    let mut total = 0u64;
    while &bin[o..o + 4] == b"TILE" {
        let n = u32_at(&bin, o + 4) as usize;
        let first = u64_at(&bin, o + 8) as usize;
        o += 16;
        let counts: Vec<u32> = (0..n)
            .map(|i| u32_at(&bin, o + 4 * i) & !(1 << 31))
            .collect();
        o += 4 * n;
        for (i, &c) in counts.iter().enumerate() {
            for k in 0..c as usize {
                let t = f32::from_bits(u32_at(&bin, o));
                let (inst, geom, prim) = (
                    u32_at(&bin, o + 4),
                    u32_at(&bin, o + 8),
                    u32_at(&bin, o + 12),
                );
                rows += &format!("{},{k},{t:e},{inst},{geom},{prim}\n", first + i);
                o += 16;
                total += 1;
            }
        }
    }
    assert_eq!(&bin[o..o + 4], b"END\0");
    assert_eq!(u64_at(&bin, o + 4), total);
    assert_eq!(o + 12, bin.len());
    assert_eq!(rows.as_bytes(), &whole[..]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_solid_and_field_input() {
    let points = temp("points.csv", b"0,0,0\n1,2\n");
    let p = points.to_str().unwrap();
    assert_fails(
        &["inside", "--scene", "builtin:grid", "--points", p],
        "three finite numbers",
    );
    let nan = temp("nan.csv", b"0,NaN,0\n");
    let n = nan.to_str().unwrap();
    assert_fails(
        &["inside", "--scene", "builtin:grid", "--points", n],
        "finite",
    );
    assert_fails(
        &[
            "inside",
            "--scene",
            "builtin:grid",
            "--points",
            "/nonexistent/points.csv",
        ],
        "points.csv",
    );
    let ok = temp("ok.csv", b"0,0,0\n");
    let o = ok.to_str().unwrap();
    assert_fails(
        &[
            "inside",
            "--scene",
            "builtin:grid",
            "--points",
            o,
            "--directions",
            "4",
        ],
        "odd",
    );
    let mu = temp("mu.json", br#"{"default": -1}"#);
    let m = mu.to_str().unwrap();
    let out = temp("x.png", b"");
    let x = out.to_str().unwrap();
    assert_fails(
        &["xray", "--scene", "builtin:grid", "--mu", m, "-o", x],
        ">= 0",
    );
    let junk = temp("junk.json", b"{not json");
    let j = junk.to_str().unwrap();
    assert_fails(
        &["xray", "--scene", "builtin:grid", "--mu", j, "-o", x],
        "attenuation",
    );
    assert_fails(
        &[
            "xray",
            "--scene",
            "builtin:grid",
            "--res",
            "8x8",
            "--pixel",
            "8,0",
            "-o",
            x,
        ],
        "outside",
    );
    assert_fails(
        &[
            "shotline",
            "--scene",
            "builtin:grid",
            "--origin",
            "0,0,1",
            "--dir",
            "0,0,0",
        ],
        "zero",
    );
    assert_fails(
        &[
            "shotline",
            "--scene",
            "builtin:grid",
            "--origin",
            "0,nan,1",
            "--dir",
            "0,0,1",
        ],
        "finite",
    );
    assert_fails(
        &[
            "trace",
            "--scene",
            "builtin:grid",
            "--fields",
            "t,node",
            "--format",
            "bin",
            "-o",
            x,
        ],
        "csv or json",
    );
    assert_fails(
        &["trace", "--scene", "builtin:grid", "--fields", "t,colour"],
        "invalid value",
    );
}

/// `trace --timings` names every step on standard error and in json
/// output, and the steps (less those beside others) add up to no more
/// than the whole.
#[test]
fn trace_timings_name_every_step() {
    let out = temp("timed.json", b"");
    let o = out.to_str().unwrap();
    let (code, err) = multihit(&[
        "trace",
        "--scene",
        "builtin:shells",
        "--res",
        "72x72",
        "--backend",
        "compute",
        "-o",
        o,
        "--timings",
    ]);
    assert_eq!(code, 0, "{err}");
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let t = doc["timings"].as_object().expect("timings in the json");
    for step in [
        "device",
        "scene load",
        "rays",
        "own BVH build",
        "first launch (compile)",
        "capacity sample",
        "pipeline creation",
        "GPU trace",
        "readback + decode",
    ] {
        assert!(
            t.get(step).and_then(|v| v.as_f64()).is_some(),
            "{step}: {t:?}"
        );
        assert!(err.contains(step), "{step} not printed: {err}");
    }
    let total: f64 = err
        .lines()
        .find_map(|l| l.trim().strip_prefix("total (wall)"))
        .and_then(|v| v.trim().parse().ok())
        .expect("a total");
    // Steps on another thread (scene load and rays beside the device,
    // pipelines beside the own BVH's build) are listed apart and not summed.
    let beside: Vec<&str> = t["beside"]
        .as_array()
        .expect("a beside list")
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(beside.contains(&"scene load"), "{beside:?}");
    assert!(beside.contains(&"rays"), "{beside:?}");
    assert!(beside.contains(&"pipeline creation"), "{beside:?}");
    let parts: f64 = t
        .iter()
        .filter(|(k, _)| !beside.contains(&k.as_str()))
        .filter_map(|(_, v)| v.as_f64())
        .sum();
    assert!(
        parts <= total * 1.02 + 1.0,
        "steps {parts} ms > total {total} ms"
    );
}
