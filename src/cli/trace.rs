//! `multihit trace`: one configuration, hits written out.

use super::{load_scene, report_validation, write_file, DeviceArgs, QueryArgs, SceneArgs};
use anyhow::{bail, Context as _, Result};
use clap::Args;
use multihit::HitList;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct TraceArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    query: QueryArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// Where to write the hits; `-` for standard output.
    #[arg(long, short, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Output format [default: by extension: .json, .bin; else csv]. csv: ray,rank,t,inst,geom,prim[,u,v];
    /// json: every ray's hits and statistics (held in memory); bin: the binary layout in the README.
    /// csv and bin are written tile by tile, so output larger than host memory is never held at once.
    #[arg(long, value_enum)]
    format: Option<Format>,
}

#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq)]
enum Format {
    Csv,
    Json,
    Bin,
}

pub fn run(a: TraceArgs) -> Result<ExitCode> {
    let specs = a.scene.scene_list(&["builtin:shells"]);
    if specs.len() != 1 {
        bail!("trace takes one --scene");
    }
    let query = a.query.single()?;
    let ctx = a.device.context(false)?;
    let scene = load_scene(&specs[0])?;
    let tracer = a.query.tracer(&ctx, &scene)?;
    let (rays, desc) = a.scene.rays_for(&scene)?;
    let format = a
        .format
        .unwrap_or(match a.out.as_ref().and_then(|p| p.extension()) {
            Some(e) if e.eq_ignore_ascii_case("json") => Format::Json,
            Some(e) if e.eq_ignore_ascii_case("bin") => Format::Bin,
            _ => Format::Csv,
        });
    let summary = |hits: usize, overflowed: usize, how: String| {
        eprintln!(
            "{} ({} triangles), {desc}, {}: {} rays, {hits} hits ({:.2}/ray), {overflowed} overflowed, {how}",
            scene.name,
            scene.instance_triangle_count(),
            query.label(),
            rays.len(),
            hits as f64 / rays.len().max(1) as f64,
        )
    };
    if format == Format::Json {
        let (hits, times) = tracer.trace_frames(&rays, &query, 0, 1)?;
        let ms = times.first().map_or(0.0, |t| t.total_ms());
        summary(
            hits.hits.len(),
            hits.overflowed_rays(),
            format!("{ms:.2} ms GPU"),
        );
        if let Some(p) = &a.out {
            let text = to_json(&hits)?;
            if p.as_os_str() == "-" {
                print!("{text}");
            } else {
                write_file(p, &text)?;
                eprintln!("wrote {}", p.display());
            }
        }
    } else {
        // Streamed: each tile is written as soon as it is read back.
        let mut sink: Option<Box<dyn std::io::Write>> = match &a.out {
            None => None,
            Some(p) if p.as_os_str() == "-" => Some(Box::new(std::io::stdout().lock())),
            Some(p) => {
                if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(d)
                        .with_context(|| format!("creating {}", d.display()))?;
                }
                let f =
                    std::fs::File::create(p).with_context(|| format!("writing {}", p.display()))?;
                Some(Box::new(f))
            }
        };
        let mut out = sink
            .as_mut()
            .map(|w| std::io::BufWriter::with_capacity(1 << 20, w));
        if let Some(w) = out.as_mut() {
            match format {
                Format::Bin => write_bin_header(w, rays.len() as u64, &query)?,
                _ => w.write_all(csv_header(query.barycentrics).as_bytes())?,
            }
        }
        let (mut total, mut overflowed, mut tiles) = (0u64, 0usize, 0usize);
        let started = std::time::Instant::now();
        tracer.trace_tiles(&rays, &query, |first, hits| {
            total += hits.hits.len() as u64;
            overflowed += hits.overflowed_rays();
            tiles += 1;
            if let Some(w) = out.as_mut() {
                let r = match format {
                    Format::Bin => write_bin_tile(w, first as u64, &hits, query.barycentrics),
                    _ => w.write_all(to_csv(&hits, first, query.barycentrics).as_bytes()),
                };
                r.map_err(|e| multihit::Error::Io {
                    path: a
                        .out
                        .as_ref()
                        .map_or("-".into(), |p| p.display().to_string()),
                    message: e.to_string(),
                })?;
            }
            Ok(())
        })?;
        if let Some(mut w) = out {
            if format == Format::Bin {
                w.write_all(b"END\0")?;
                w.write_all(&total.to_le_bytes())?;
            }
            w.flush()?;
        }
        summary(
            total as usize,
            overflowed,
            format!(
                "{tiles} launch{} in {:.2} s (with readback)",
                if tiles == 1 { "" } else { "es" },
                started.elapsed().as_secs_f64()
            ),
        );
        if let Some(p) = a.out.as_ref().filter(|p| p.as_os_str() != "-") {
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(if report_validation(&ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn csv_header(bary: bool) -> &'static str {
    if bary {
        "ray,rank,t,inst,geom,prim,u,v\n"
    } else {
        "ray,rank,t,inst,geom,prim\n"
    }
}

/// One tile's rows; `first` is the index of its first ray.
fn to_csv(h: &HitList, first: usize, bary: bool) -> String {
    let mut s = String::new();
    for i in 0..h.len() {
        for (k, x) in h.ray(i).iter().enumerate() {
            let _ = write!(
                s,
                "{},{k},{:e},{},{},{}",
                first + i,
                x.t,
                x.inst,
                x.geom,
                x.prim
            );
            if bary {
                let _ = write!(s, ",{:e},{:e}", x.bary[0], x.bary[1]);
            }
            s.push('\n');
        }
    }
    s
}

/// `MHIT` header, 32 bytes: magic, version 1, ray count (u64), record bytes
/// (16, or 24 with barycentrics), flags (1: barycentrics), slots per ray,
/// reserved. All little-endian.
fn write_bin_header(
    w: &mut impl std::io::Write,
    rays: u64,
    q: &multihit::Query,
) -> std::io::Result<()> {
    w.write_all(b"MHIT")?;
    w.write_all(&1u32.to_le_bytes())?;
    w.write_all(&rays.to_le_bytes())?;
    w.write_all(&(q.record_size() as u32).to_le_bytes())?;
    w.write_all(&(q.barycentrics as u32).to_le_bytes())?;
    w.write_all(&q.slots_per_ray().to_le_bytes())?;
    w.write_all(&0u32.to_le_bytes())
}

/// One tile: `TILE`, ray count (u32), first ray (u64), per ray its hit count
/// (u32) and then its overflow flag folded in as bit 31, then every hit in ray
/// order: t (f32), inst, geom, prim (u32) [, u, v (f32)].
fn write_bin_tile(
    w: &mut impl std::io::Write,
    first: u64,
    h: &HitList,
    bary: bool,
) -> std::io::Result<()> {
    w.write_all(b"TILE")?;
    w.write_all(&(h.len() as u32).to_le_bytes())?;
    w.write_all(&first.to_le_bytes())?;
    for i in 0..h.len() {
        let n = h.ray(i).len() as u32 | if h.overflowed(i) { 1 << 31 } else { 0 };
        w.write_all(&n.to_le_bytes())?;
    }
    let mut buf = Vec::with_capacity(h.hits.len() * if bary { 24 } else { 16 });
    for x in &h.hits {
        buf.extend(x.t.to_le_bytes());
        buf.extend(x.inst.to_le_bytes());
        buf.extend(x.geom.to_le_bytes());
        buf.extend(x.prim.to_le_bytes());
        if bary {
            buf.extend(x.bary[0].to_le_bytes());
            buf.extend(x.bary[1].to_le_bytes());
        }
    }
    w.write_all(&buf)
}

fn to_json(h: &HitList) -> Result<String> {
    let rays: Vec<_> = (0..h.len())
        .map(|i| serde_json::json!({ "hits": h.ray(i), "stats": h.stats[i], "overflowed": h.overflowed(i) }))
        .collect();
    Ok(serde_json::to_string(
        &serde_json::json!({ "capacity": h.capacity, "rays": rays }),
    )?)
}
