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
