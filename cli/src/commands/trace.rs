//! `multihit trace`: one configuration, hits written out.

use super::timings::Timings;
use super::{report_validation, write_file, DeviceArgs, QueryArgs, SceneArgs};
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
    /// Output format [default: by extension: .json, .bin; else csv]. csv: ray,rank, then the
    /// --fields; json: every ray's hits and statistics (held in memory); bin: the binary layout
    /// in the README.
    /// csv and bin are written tile by tile, so output larger than host memory is never held at once.
    #[arg(long, value_enum)]
    format: Option<Format>,
    /// Fields of each hit to write, comma-separated; t always comes first. inst, geom, prim: the
    /// caller's ids; bary: barycentrics (recorded on the device only when asked for: records of
    /// 16 instead of 8 bytes); normal: the unit geometric normal in world space and entering: 1
    /// where the ray enters the surface's front (both computed on the host, in f64, from the ids);
    /// node, mesh: glTF names (csv and json only) [default: t,inst,geom,prim, + bary with
    /// --barycentrics].
    #[arg(long, value_enum, value_delimiter = ',')]
    fields: Vec<FieldArg>,
    /// Print where the wall-clock time went (device, scene load, build order, BVH/AS build,
    /// pipeline creation, capacity sample, GPU trace, readback and decode, write); also under
    /// "timings" in json output.
    #[arg(long)]
    timings: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq, Debug)]
enum FieldArg {
    T,
    Inst,
    Geom,
    Prim,
    Bary,
    Normal,
    Entering,
    Node,
    Mesh,
}

impl FieldArg {
    /// Bin record bytes (names have none: csv and json only).
    fn bytes(self) -> Option<u32> {
        match self {
            Self::T | Self::Inst | Self::Geom | Self::Prim | Self::Entering => Some(4),
            Self::Bary => Some(8),
            Self::Normal => Some(12),
            Self::Node | Self::Mesh => None,
        }
    }

    /// Bit in the bin header's field mask.
    fn bit(self) -> u32 {
        1 << (self as u32)
    }

    fn csv_header(self) -> &'static str {
        match self {
            Self::T => "t",
            Self::Inst => "inst",
            Self::Geom => "geom",
            Self::Prim => "prim",
            Self::Bary => "u,v",
            Self::Normal => "nx,ny,nz",
            Self::Entering => "entering",
            Self::Node => "node",
            Self::Mesh => "mesh",
        }
    }
}

/// The fields to write, in the order asked (t first, no repeats).
fn fields(a: &TraceArgs) -> Vec<FieldArg> {
    let asked: Vec<FieldArg> = if a.fields.is_empty() {
        let mut d = vec![FieldArg::T, FieldArg::Inst, FieldArg::Geom, FieldArg::Prim];
        if a.query.barycentrics {
            d.push(FieldArg::Bary);
        }
        d
    } else {
        a.fields.clone()
    };
    let mut out = vec![FieldArg::T];
    for f in asked {
        if !out.contains(&f) {
            out.push(f);
        }
    }
    out
}

/// What one hit's fields need from the scene and ray.
struct Writer<'a> {
    fields: Vec<FieldArg>,
    /// The fields in mask order, as bin records hold them.
    bin_order: Vec<FieldArg>,
    scene: &'a multihit::Scene,
    rays: &'a multihit::Rays,
}

impl Writer<'_> {
    fn normal(&self, h: &multihit::Hit) -> glam::DVec3 {
        self.scene
            .geometric_normal(h.inst, h.geom, h.prim)
            .unwrap_or(glam::DVec3::ZERO)
    }

    fn entering(&self, ray: usize, h: &multihit::Hit) -> u32 {
        let d = glam::DVec3::from(self.rays.rays[ray].dir.map(f64::from));
        (d.dot(self.normal(h)) < 0.0) as u32
    }

    fn names(&self, h: &multihit::Hit) -> (&str, &str) {
        let inst = &self.scene.instances[h.inst as usize];
        (
            inst.name.as_str(),
            self.scene.meshes[inst.mesh].name.as_str(),
        )
    }

    fn csv_header(&self) -> String {
        let cols: Vec<&str> = self.fields.iter().map(|f| f.csv_header()).collect();
        format!("ray,rank,{}\n", cols.join(","))
    }

    /// One tile's rows; `first` is the index of its first ray.
    fn csv(&self, h: &HitList, first: usize) -> String {
        let mut s = String::new();
        for i in 0..h.len() {
            for (k, x) in h.ray(i).iter().enumerate() {
                let _ = write!(s, "{},{k}", first + i);
                for f in &self.fields {
                    let _ = match f {
                        FieldArg::T => write!(s, ",{:e}", x.t),
                        FieldArg::Inst => write!(s, ",{}", x.inst),
                        FieldArg::Geom => write!(s, ",{}", x.geom),
                        FieldArg::Prim => write!(s, ",{}", x.prim),
                        FieldArg::Bary => write!(s, ",{:e},{:e}", x.bary[0], x.bary[1]),
                        FieldArg::Normal => {
                            let n = self.normal(x);
                            write!(s, ",{:e},{:e},{:e}", n.x, n.y, n.z)
                        }
                        FieldArg::Entering => write!(s, ",{}", self.entering(first + i, x)),
                        FieldArg::Node => write!(s, ",{}", csv_text(self.names(x).0)),
                        FieldArg::Mesh => write!(s, ",{}", csv_text(self.names(x).1)),
                    };
                }
                s.push('\n');
            }
        }
        s
    }

    fn record_bytes(&self) -> u32 {
        self.fields.iter().filter_map(|f| f.bytes()).sum()
    }

    fn mask(&self) -> u32 {
        self.fields.iter().map(|f| f.bit()).fold(0, |a, b| a | b)
    }

    /// One record: the fields in mask (declaration) order, whatever order
    /// they were asked in.
    fn bin_record(&self, buf: &mut Vec<u8>, ray: usize, x: &multihit::Hit) {
        for f in &self.bin_order {
            match f {
                FieldArg::T => buf.extend_from_slice(&x.t.to_le_bytes()),
                FieldArg::Inst => buf.extend_from_slice(&x.inst.to_le_bytes()),
                FieldArg::Geom => buf.extend_from_slice(&x.geom.to_le_bytes()),
                FieldArg::Prim => buf.extend_from_slice(&x.prim.to_le_bytes()),
                FieldArg::Bary => {
                    buf.extend_from_slice(&x.bary[0].to_le_bytes());
                    buf.extend_from_slice(&x.bary[1].to_le_bytes());
                }
                FieldArg::Normal => {
                    let n = self.normal(x).as_vec3();
                    for c in [n.x, n.y, n.z] {
                        buf.extend_from_slice(&c.to_le_bytes());
                    }
                }
                FieldArg::Entering => buf.extend_from_slice(&self.entering(ray, x).to_le_bytes()),
                FieldArg::Node | FieldArg::Mesh => {}
            }
        }
    }
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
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
    let started_run = std::time::Instant::now();
    let mut timings = Timings::default();
    let mut query = a.query.single()?;
    // Every hit of the compute kernels, no --sort and no --capacity: host
    // sorting where the capacity sample below says it pays
    // (Tracer::trace_uncapped's rule; docs/backends.md, "Host sorting").
    let auto_sort = a.query.sort.is_none()
        && query.backend == multihit::Backend::Compute
        && query.method == multihit::Method::Gather
        && query.max_hits == multihit::MaxHits::All
        && a.query.capacity.is_none()
        && query.output == multihit::Output::Fixed;
    if auto_sort {
        query.sort = multihit::SortMode::Host;
    }
    let fields = fields(&a);
    // Barycentrics are recorded on the device only when written.
    query.barycentrics = fields.contains(&FieldArg::Bary);
    // The rays are made on the scene's thread while the device starts.
    let (ctx, scene, (rays, desc)) =
        a.device
            .context_and_scene_then(&specs[0], &mut timings, Some("rays"), |scene| {
                a.scene.rays_for(scene)
            })?;
    // The compute kernel, chosen once for every trace below (and named in
    // the summary), and its pipeline made while the tracer builds.
    query.traversal = multihit::Tracer::traversal_for_scene(&ctx, &scene, &rays, &query)?;
    let t = std::time::Instant::now();
    let tracer = a
        .query
        .single_tracer(&ctx, &scene, super::BackendArg::Pipeline, &query)?;
    let tracer_ms = t.elapsed().as_secs_f64() * 1e3;
    timings.tracer(&tracer, tracer_ms);
    // All hits and no --capacity: every hit of every ray, with per-ray
    // slots for what a sample of the rays needs (Tracer::sample_for_trace),
    // and the rays that overflow them traced again
    // (Tracer::trace_tiles_complete).
    let complete = query.max_hits == multihit::MaxHits::All
        && a.query.capacity.is_none()
        && query.output == multihit::Output::Fixed;
    if a.timings && !rays.is_empty() {
        // A one-ray launch of the same kernel first: drivers that compile
        // at the first launch (lavapipe) pay it here, where it is seen.
        let t = std::time::Instant::now();
        let one = multihit::Rays {
            rays: rays.rays[..1].to_vec(),
            image: None,
        };
        let q = multihit::Query {
            traversal: tracer.traversal_for(&rays, &query)?,
            capacity: query.capacity.min(128),
            ..query.clone()
        };
        tracer.trace(&one, &q)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        timings.push(
            "first launch (compile)",
            (ms - tracer.pipeline_ms()).max(0.0),
        );
    }
    let t = std::time::Instant::now();
    let before_sample = tracer.pipeline_ms();
    // Launches sized so that their hit slots hold about the call's hits.
    let mut tile_rays = usize::MAX;
    if complete {
        let sample = tracer.sample_for_trace(&rays, &query)?;
        query.capacity = sample.capacity;
        if auto_sort && !sample.host_sort_pays() {
            query.sort = multihit::SortMode::Progressive;
        }
        tile_rays = sample.tile_rays(rays.len());
    }
    let after_sample = tracer.pipeline_ms();
    let sample_ms = (t.elapsed().as_secs_f64() * 1e3 - (after_sample - before_sample)).max(0.0);
    let mut bin_order = fields.clone();
    bin_order.sort_by_key(|f| f.bit());
    let writer = Writer {
        fields,
        bin_order,
        scene: &scene,
        rays: &rays,
    };
    let format = a
        .format
        .unwrap_or(match a.out.as_ref().and_then(|p| p.extension()) {
            Some(e) if e.eq_ignore_ascii_case("json") => Format::Json,
            Some(e) if e.eq_ignore_ascii_case("bin") => Format::Bin,
            _ => Format::Csv,
        });
    // Only json writes the rays' statistics; csv and bin need their counts.
    query.full_stats = format == Format::Json;
    if format == Format::Bin {
        if let Some(f) = writer.fields.iter().find(|f| f.bytes().is_none()) {
            bail!("--fields {f:?} (a name) goes to csv or json output, not bin");
        }
    }
    let summary = |hits: usize, overflowed: usize, how: String| {
        // The device's hit memory: the largest slot buffer of the trace's
        // launches (they run one after another).
        let slots = tracer.take_hit_slot_peak() as f64 / (1 << 20) as f64;
        eprintln!(
            "{} ({} triangles), {desc}, {}: {} rays, {hits} hits ({:.2}/ray), {overflowed} overflowed, {how}, \
             {slots:.1} MiB of hit slots on the device",
            scene.name,
            scene.instance_triangle_count(),
            query.label(),
            rays.len(),
            hits as f64 / rays.len().max(1) as f64,
        )
    };
    let redone_note = |redone: usize| {
        if complete {
            format!(
                ", {} slots per ray, {redone} rays traced again",
                query.capacity
            )
        } else {
            String::new()
        }
    };
    let mut gpu = multihit::PassTimes::default();
    let mut write_ms = 0.0;
    tracer.take_hit_slot_peak();
    let started_trace = std::time::Instant::now();
    if format == Format::Json {
        let (hits, how) = if complete {
            let (all, redone, t) = tracer.trace_tiles_complete_joined(&rays, &query, tile_rays)?;
            gpu.add(&t);
            let s = started_trace.elapsed().as_secs_f64();
            (
                all,
                format!("{s:.2} s (with readback){}", redone_note(redone)),
            )
        } else {
            let (hits, times) = tracer.trace_frames(&rays, &query, 0, 1)?;
            for t in &times {
                gpu.add(t);
            }
            (hits, format!("{:.2} ms GPU", gpu.total_ms()))
        };
        let trace_wall = started_trace.elapsed().as_secs_f64() * 1e3;
        summary(hits.hits.len(), hits.overflowed_rays(), how);
        timings.add_trace(
            sample_ms,
            tracer.pipeline_ms() - after_sample,
            tracer.pipeline_ms(),
            &gpu,
            trace_wall,
            0.0,
        );
        if let Some(p) = &a.out {
            let started_write = std::time::Instant::now();
            let text = writer.json(&hits, a.timings.then_some(&timings))?;
            if p.as_os_str() == "-" {
                print!("{text}");
            } else {
                write_file(p, &text)?;
                eprintln!("wrote {}", p.display());
            }
            write_ms = started_write.elapsed().as_secs_f64() * 1e3;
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
                Format::Bin => {
                    // 0 slots: no cap (every hit of every ray).
                    let slots = if complete { 0 } else { query.slots_per_ray() };
                    write_bin_header(w, rays.len() as u64, slots, &writer)?
                }
                _ => w.write_all(writer.csv_header().as_bytes())?,
            }
        }
        let (mut total, mut overflowed, mut tiles, mut redone) = (0u64, 0usize, 0usize, 0usize);
        let started = std::time::Instant::now();
        let mut write_tile =
            |first: usize, hits: HitList, again: usize, t: &multihit::PassTimes| {
                let started_write = std::time::Instant::now();
                gpu.add(t);
                redone += again;
                total += hits.hits.len() as u64;
                overflowed += hits.overflowed_rays();
                tiles += 1;
                if let Some(w) = out.as_mut() {
                    let r = match format {
                        Format::Bin => write_bin_tile(w, first as u64, &hits, &writer),
                        _ => w.write_all(writer.csv(&hits, first).as_bytes()),
                    };
                    r.map_err(|e| multihit::Error::Io {
                        path: a
                            .out
                            .as_ref()
                            .map_or("-".into(), |p| p.display().to_string()),
                        message: e.to_string(),
                    })?;
                }
                write_ms += started_write.elapsed().as_secs_f64() * 1e3;
                Ok(())
            };
        if complete {
            tracer.trace_tiles_complete_sized(&rays, &query, tile_rays, &mut write_tile)?;
        } else {
            tracer.trace_tiles_timed(&rays, &query, |first, hits, t| {
                write_tile(first, hits, 0, t)
            })?;
        }
        if let Some(mut w) = out {
            let started_write = std::time::Instant::now();
            if format == Format::Bin {
                w.write_all(b"END\0")?;
                w.write_all(&total.to_le_bytes())?;
            }
            w.flush()?;
            write_ms += started_write.elapsed().as_secs_f64() * 1e3;
        }
        let trace_wall = started_trace.elapsed().as_secs_f64() * 1e3;
        timings.add_trace(
            sample_ms,
            tracer.pipeline_ms() - after_sample,
            tracer.pipeline_ms(),
            &gpu,
            trace_wall,
            write_ms,
        );
        summary(
            total as usize,
            overflowed,
            format!(
                "{tiles} launch{} in {:.2} s (with readback){}",
                if tiles == 1 { "" } else { "es" },
                started.elapsed().as_secs_f64(),
                redone_note(redone)
            ),
        );
        if let Some(p) = a.out.as_ref().filter(|p| p.as_os_str() != "-") {
            eprintln!("wrote {}", p.display());
        }
    }
    if a.timings {
        if format == Format::Json {
            timings.push("write", write_ms);
        }
        timings.since("total (wall)", started_run);
        timings.print();
    }
    Ok(if report_validation(&ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `MHIT` header, 32 bytes: magic, version 2, ray count (u64), record
/// bytes, field mask (bit k: field k of t, inst, geom, prim, bary, normal,
/// entering, present, in that order in each record), slots per ray (0:
/// no cap, every hit), reserved. All little-endian.
fn write_bin_header(
    w: &mut impl std::io::Write,
    rays: u64,
    slots: u32,
    writer: &Writer,
) -> std::io::Result<()> {
    w.write_all(b"MHIT")?;
    w.write_all(&2u32.to_le_bytes())?;
    w.write_all(&rays.to_le_bytes())?;
    w.write_all(&writer.record_bytes().to_le_bytes())?;
    w.write_all(&writer.mask().to_le_bytes())?;
    w.write_all(&slots.to_le_bytes())?;
    w.write_all(&0u32.to_le_bytes())
}

/// One tile: `TILE`, ray count (u32), first ray (u64), per ray its hit count
/// (u32) and then its overflow flag folded in as bit 31, then every hit in ray
/// order: t (f32), inst, geom, prim (u32) [, u, v (f32)].
fn write_bin_tile(
    w: &mut impl std::io::Write,
    first: u64,
    h: &HitList,
    writer: &Writer,
) -> std::io::Result<()> {
    w.write_all(b"TILE")?;
    w.write_all(&(h.len() as u32).to_le_bytes())?;
    w.write_all(&first.to_le_bytes())?;
    let counts: Vec<u32> = (0..h.len())
        .map(|i| {
            let n = (h.offsets[i + 1] - h.offsets[i]) as u32;
            (n | if h.overflowed(i) { 1 << 31 } else { 0 }).to_le()
        })
        .collect();
    w.write_all(bytemuck::cast_slice(&counts))?;
    // Runs of rays encoded on all cores (the device is idle meanwhile on
    // a CPU device), written in ray order.
    use rayon::prelude::*;
    const RUN: usize = 8192;
    let runs: Vec<Vec<u8>> = (0..h.len().div_ceil(RUN))
        .into_par_iter()
        .map(|r| {
            let rays = r * RUN..((r + 1) * RUN).min(h.len());
            let hits = (h.offsets[rays.end] - h.offsets[rays.start]) as usize;
            let mut buf = Vec::with_capacity(hits * writer.record_bytes() as usize);
            for i in rays {
                for x in h.ray(i) {
                    writer.bin_record(&mut buf, first as usize + i, x);
                }
            }
            buf
        })
        .collect();
    for run in &runs {
        w.write_all(run)?;
    }
    Ok(())
}

impl Writer<'_> {
    /// Every ray's hits (the asked fields) and statistics, and the
    /// timings so far where asked.
    fn json(&self, h: &HitList, timings: Option<&Timings>) -> Result<String> {
        let rays: Vec<_> = (0..h.len())
            .map(|i| {
                let hits: Vec<serde_json::Value> = h
                    .ray(i)
                    .iter()
                    .map(|x| {
                        let mut o = serde_json::Map::new();
                        for f in &self.fields {
                            let v = match f {
                                FieldArg::T => serde_json::json!(x.t),
                                FieldArg::Inst => serde_json::json!(x.inst),
                                FieldArg::Geom => serde_json::json!(x.geom),
                                FieldArg::Prim => serde_json::json!(x.prim),
                                FieldArg::Bary => serde_json::json!(x.bary),
                                FieldArg::Normal => serde_json::json!(self.normal(x).to_array()),
                                FieldArg::Entering => serde_json::json!(self.entering(i, x) == 1),
                                FieldArg::Node => serde_json::json!(self.names(x).0),
                                FieldArg::Mesh => serde_json::json!(self.names(x).1),
                            };
                            o.insert(format!("{f:?}").to_lowercase(), v);
                        }
                        serde_json::Value::Object(o)
                    })
                    .collect();
                serde_json::json!({ "hits": hits, "stats": h.stats[i], "overflowed": h.overflowed(i) })
            })
            .collect();
        Ok(serde_json::to_string(&match timings {
            Some(t) => {
                serde_json::json!({ "capacity": h.capacity, "rays": rays, "timings": t.json() })
            }
            None => serde_json::json!({ "capacity": h.capacity, "rays": rays }),
        })?)
    }
}
