//! The command line's outputs against the library's: trace CSV and binary
//! records, shotline, xray and inside, on built-in scenes.

mod common;

use multihit::scene::Scene;
use multihit::solid::xray::{beam, View};
use multihit::solid::Pairing;

fn trace_csv(args: &[&str]) -> String {
    let path =
        common::temp_dir("order").join(format!("{}.csv", args.join("_").replace(['-', ':'], "")));
    let p = path.to_str().unwrap();
    let mut all = vec![
        "trace",
        "--scene",
        "builtin:m35",
        "--res",
        "24x24",
        "--format",
        "csv",
        "-o",
        p,
    ];
    all.extend_from_slice(args);
    common::run_ok(&all);
    std::fs::read_to_string(&path).unwrap()
}

/// (ray, rank, inst, geom, prim) of a CSV line.
type Key = (u64, u64, u64, u64, u64);

/// The key of each CSV line, and t.
fn rows(csv: &str) -> Vec<(Key, f64)> {
    csv.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let n = |i: usize| f[i].parse::<u64>().unwrap();
            ((n(0), n(1), n(3), n(4), n(5)), f[2].parse::<f64>().unwrap())
        })
        .collect()
}

#[test]
fn trace_output_names_the_same_triangles_whatever_the_build() {
    let file = trace_csv(&["--order", "file", "--blas", "per-mesh"]);
    assert!(rows(&file).len() > 100);
    // Same BLAS transforms, another BVH: the same triangles at the same t.
    for order in ["median", "sah"] {
        assert_eq!(
            trace_csv(&["--order", order, "--blas", "per-mesh"]),
            file,
            "--order {order}"
        );
    }
    // Merged parts are transformed by the builder, not the ray: the same
    // triangles, t within f32 rounding.
    let merged = rows(&trace_csv(&["--order", "median", "--blas", "merged"]));
    let file = rows(&file);
    assert_eq!(merged.len(), file.len());
    for (a, b) in merged.iter().zip(&file) {
        assert_eq!(a.0, b.0);
        assert!(
            (a.1 - b.1).abs() <= 1e-4 * b.1.abs().max(1.0),
            "{a:?} {b:?}"
        );
    }
}

fn trace(args: &[&str]) -> Vec<u8> {
    let name = format!("{}.out", args.join("_").replace([',', '-'], ""));
    let path = common::temp_dir("fields").join(name);
    let p = path.to_str().unwrap();
    let mut all = vec!["trace", "--scene", "builtin:m35", "--res", "24x16", "-o", p];
    all.extend_from_slice(args);
    common::run_ok(&all);
    std::fs::read(&path).unwrap()
}

/// Header (record bytes, field mask) and the records of a bin trace.
fn bin_records(b: &[u8]) -> (u32, u32, Vec<Vec<u8>>) {
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    assert_eq!(&b[..4], b"MHIT");
    let (size, mask) = (u32_at(16), u32_at(20));
    let mut o = 32;
    let mut out = Vec::new();
    while &b[o..o + 4] == b"TILE" {
        let n = u32_at(o + 4) as usize;
        o += 16;
        let hits: u32 = (0..n).map(|i| u32_at(o + 4 * i) & !(1 << 31)).sum();
        o += 4 * n;
        for _ in 0..hits {
            out.push(b[o..o + size as usize].to_vec());
            o += size as usize;
        }
    }
    assert_eq!(&b[o..o + 4], b"END\0");
    (size, mask, out)
}

#[test]
fn fewer_fields_shrink_the_output_and_change_no_values() {
    let full = trace(&["--format", "bin"]);
    let some = trace(&["--format", "bin", "--fields", "t,prim,geom"]);
    let (fs, fm, f) = bin_records(&full);
    let (ss, sm, s) = bin_records(&some);
    assert_eq!((fs, fm), (16, 0b1111));
    assert_eq!((ss, sm), (12, 0b1101));
    assert_eq!(f.len(), s.len());
    assert!(f.len() > 50);
    for (a, b) in f.iter().zip(&s) {
        // Full: t inst geom prim; asked: t prim geom, written in mask order
        // (t, geom, prim).
        assert_eq!(&a[0..4], &b[0..4], "t");
        assert_eq!(&a[8..12], &b[4..8], "geom");
        assert_eq!(&a[12..16], &b[8..12], "prim");
    }
    // csv: the columns asked for, in order, the same values.
    let csv = String::from_utf8(trace(&[
        "--format",
        "csv",
        "--fields",
        "prim,entering,node",
    ]))
    .unwrap();
    let full = String::from_utf8(trace(&["--format", "csv"])).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "ray,rank,t,prim,entering,node");
    let scene = Scene::load("builtin:m35").unwrap();
    for (a, b) in lines.zip(full.lines().skip(1)) {
        let a: Vec<&str> = a.split(',').collect();
        let b: Vec<&str> = b.split(',').collect();
        assert_eq!((a[0], a[1], a[2], a[3]), (b[0], b[1], b[2], b[5]));
        assert!(a[4] == "0" || a[4] == "1");
        let inst: usize = b[3].parse().unwrap();
        assert_eq!(a[5], scene.instances[inst].name);
    }
}

#[test]
fn normals_and_entering_follow_nested_spheres() {
    // builtin:shells is 16 closed, outward-wound spheres: along a ray from
    // outside, the first crossing of each enters it (normal against the
    // ray), the second leaves it.
    let dir = common::temp_dir("normals");
    let rays = dir.join("ray.csv");
    std::fs::write(&rays, "-3,0.01,0.02,1,0,0\n").unwrap();
    let out = dir.join("hits.csv");
    let (r, o) = (rays.to_str().unwrap(), out.to_str().unwrap());
    let fields = "t,geom,normal,entering";
    common::run_ok(&[
        "trace",
        "--scene",
        "builtin:shells",
        "--rays",
        r,
        "--fields",
        fields,
        "-o",
        o,
    ]);
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "ray,rank,t,geom,nx,ny,nz,entering");
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse::<f64>().unwrap()).collect())
        .collect();
    // 16 spheres, each crossed twice: entries first (outer to inner), then exits.
    assert_eq!(rows.len(), 32);
    for (k, r) in rows.iter().enumerate() {
        let entering = k < 16;
        assert_eq!(r[7] == 1.0, entering, "row {k}: {r:?}");
        // The normal points against the ray (-x) on entry, with it on exit.
        assert!(
            (r[4] < -0.9) == entering && (r[4] > 0.9) != entering,
            "row {k}: {r:?}"
        );
        let n = (r[4] * r[4] + r[5] * r[5] + r[6] * r[6]).sqrt();
        assert!((n - 1.0).abs() < 1e-9);
    }
}

#[test]
fn shotline_xray_and_inside_commands_agree_with_the_library() {
    let dir = common::temp_dir("solids");
    // A shotline through m35 where its X-ray is darkest: compare with the
    // library's pairing of the same ray.
    let scene = Scene::load("builtin:m35").unwrap();
    let beam = beam(&scene, View::Camera, (24, 24)).unwrap();
    let all = common::segments(&scene, &beam.rays, Pairing::Normals);
    let k = (0..all.len())
        .max_by_key(|&k| all[k].segments.len())
        .unwrap();
    let (ray, lib) = (beam.rays[k], &all[k]);
    let o = format!("{},{},{}", ray.origin[0], ray.origin[1], ray.origin[2]);
    let d = format!("{},{},{}", ray.dir[0], ray.dir[1], ray.dir[2]);
    let json = common::run_ok(&[
        "shotline",
        "--scene",
        "builtin:m35",
        "--origin",
        &o,
        "--dir",
        &d,
        "--json",
        "-",
    ]);
    let doc: serde_json::Value = serde_json::from_str(&json).unwrap();
    let segs = doc["shotlines"][0]["segments"].as_array().unwrap();
    assert_eq!(segs.len(), lib.segments.len());
    assert!(!segs.is_empty(), "the line crosses the truck");
    for (a, b) in segs.iter().zip(&lib.segments) {
        assert_eq!(a["part"].as_u64().unwrap(), b.part as u64);
        assert!((a["thickness"].as_f64().unwrap() - b.length).abs() <= 1e-6 * b.length.max(1.0));
        let node = a["node"].as_str().unwrap();
        assert_eq!(node, scene.instances[b.part as usize].name);
    }
    // X-ray: a 16-bit image and a false-colour one, the CSV for a pixel.
    let png = dir.join("sheets.png");
    let csv = dir.join("px.csv");
    let text = common::run_ok(&[
        "xray",
        "--scene",
        "builtin:sheets",
        "--view",
        "-z",
        "--res",
        "33x33",
        "--pairing",
        "parity",
        "-o",
        png.to_str().unwrap(),
        "--pixel",
        "16,16",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(text.contains("material 0.8000"), "{text}");
    let img = image::open(&png).unwrap();
    assert_eq!(img.color(), image::ColorType::L16);
    assert_eq!((img.width(), img.height()), (33, 33));
    image::open(dir.join("sheets-colour.png")).unwrap();
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 1 + 8, "{rows}");
    // Inside, on 16 nested spheres in one part (radii 0.3 .. 1): the centre
    // is behind 16 surfaces (even: parity says outside, winding inside),
    // r = 0.32 behind 15 (inside either way), r = 2 outside.
    let points = dir.join("points.csv");
    std::fs::write(
        &points,
        "x,y,z\n# centre, between shells, outside\n0,0,0\n0.32,0,0.01\n2,0,0\n",
    )
    .unwrap();
    for (rule, expect) in [
        ("parity", [false, true, false]),
        ("winding", [true, true, false]),
    ] {
        let json = common::run_ok(&[
            "inside",
            "--scene",
            "builtin:shells",
            "--points",
            points.to_str().unwrap(),
            "--rule",
            rule,
            "--json",
            "-",
        ]);
        let doc: serde_json::Value = serde_json::from_str(&json).unwrap();
        let got: Vec<bool> = doc["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| !p["inside"].as_array().unwrap().is_empty())
            .collect();
        assert_eq!(got, expect, "{rule}: {json}");
    }
}

/// `trace --bvh-cache` with its cache in a folder of its own (Mesa's
/// shader cache left where it was, so nothing compiles cold): stderr and
/// the binary output.
fn trace_cached(cache: &std::path::Path, out: &std::path::Path) -> (String, Vec<u8>) {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_multihit"));
    cmd.args([
        "trace",
        "--scene",
        "builtin:grid",
        "--res",
        "32x32",
        "--backend",
        "compute",
        "--instancing",
        "two-level",
        "--bvh-cache",
        "--timings",
        "--format",
        "bin",
        "-o",
    ])
    .arg(out);
    common::own_caches(&mut cmd, cache);
    let o = cmd.output().expect("running multihit");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    (err, std::fs::read(out).unwrap())
}

#[test]
fn the_bvh_cache_is_loaded_the_second_time_and_a_damaged_file_is_rebuilt() {
    let dir = common::temp_dir("bvh-cache");
    let cache = dir.join("cache");
    let _ = std::fs::remove_dir_all(&cache);
    let out = dir.join("hits.bin");
    let (first, built) = trace_cached(&cache, &out);
    assert!(first.contains("own BVH build"), "{first}");
    let files: Vec<_> = std::fs::read_dir(cache.join("multihit").join("bvh"))
        .expect("the cache folder")
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let (second, loaded) = trace_cached(&cache, &out);
    assert!(second.contains("own BVH load (cache)"), "{second}");
    assert!(!second.contains("warning"), "{second}");
    assert_eq!(built, loaded, "the same hits from the cached BVH");
    // One byte of the tree flipped: refused with a warning, rebuilt, and
    // the same hits again; the rebuilt file serves the next run.
    let mut data = std::fs::read(&files[0]).unwrap();
    let at = data.len() - 100;
    data[at] ^= 0x40;
    std::fs::write(&files[0], &data).unwrap();
    let (third, rebuilt) = trace_cached(&cache, &out);
    assert!(
        third.contains("warning: ignoring the cached BVH"),
        "{third}"
    );
    assert!(third.contains("own BVH build"), "{third}");
    assert_eq!(built, rebuilt);
    let (fourth, _) = trace_cached(&cache, &out);
    assert!(fourth.contains("own BVH load (cache)"), "{fourth}");
}
