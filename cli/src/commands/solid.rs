//! `multihit xray`, `shotline` and `inside`: the answers multi-hit exists
//! for (paper section 1: ballistic shotlines, X-ray views), on top of the
//! library's public API (`multihit::solid`).

use super::timings::Timings;
use super::{parse_res, report_validation, write_file, BuildArgs, DeviceArgs, ResultsArgs};
use anyhow::{bail, Context as _, Result};
use clap::{Args, ValueEnum};
use glam::DVec3;
use multihit::solid::inside::{classify, read_points, InsideRule};
use multihit::solid::xray::{beam, xray, Attenuation, View};
use multihit::solid::{Pairer, Pairing, RaySegments};
use multihit::{MaxHits, Output, Query, Ray, Rays, Scene, Tracer};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum PairingArg {
    /// Entry or exit by each triangle's normal, per part (closed, outward-wound parts).
    Normals,
    /// Every hit toggles inside/outside, whatever the part (sheets, soups).
    Parity,
}

impl PairingArg {
    fn pairing(self) -> Pairing {
        match self {
            Self::Normals => Pairing::Normals,
            Self::Parity => Pairing::Parity,
        }
    }
}

/// What the three commands share.
#[derive(Args)]
pub struct SolidArgs {
    /// Scene: `builtin:NAME` or a .glb/.gltf path.
    #[arg(long, value_name = "SCENE", default_value = "builtin:m35")]
    scene: String,
    /// How hits become segments.
    #[arg(long, value_enum, default_value = "normals")]
    pairing: PairingArg,
    #[command(flatten)]
    build: BuildArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// Print where the wall-clock time went (device, scene load, build order, AS build, pipeline
    /// creation, trace and pairing, write) on standard error; also under "timings" in json output.
    #[arg(long)]
    timings: bool,
}

impl SolidArgs {
    /// The device, scene and tracer, each step timed into `t`.
    fn open(&self, t: &mut Timings) -> Result<(std::sync::Arc<multihit::Context>, Scene, Tracer)> {
        let (ctx, scene) = self.device.context_and_scene(&self.scene, t)?;
        let start = std::time::Instant::now();
        let tracer = Tracer::with_options(&ctx, &scene, self.build.options())
            .with_context(|| format!("uploading {}", self.scene))?;
        t.tracer(&tracer, start.elapsed().as_secs_f64() * 1e3);
        Ok((ctx, scene, tracer))
    }

    /// The traced work's steps after `open`: pipeline creation, then the
    /// rest of `work_ms` (traces, readback, pairing).
    fn traced(&self, t: &mut Timings, tracer: &Tracer, work_ms: f64) {
        t.push("pipeline creation", tracer.pipeline_ms());
        t.push("trace + pairing", (work_ms - tracer.pipeline_ms()).max(0.0));
    }

    /// Prints the timings with the total since `started`, when asked.
    fn finish(&self, t: &mut Timings, started: std::time::Instant) {
        if self.timings {
            t.since("total (wall)", started);
            t.print();
        }
    }
}

fn done(ctx: &multihit::Context) -> ExitCode {
    if report_validation(ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

fn parse_vec3(s: &str) -> std::result::Result<DVec3, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|c| c.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e}"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(DVec3::new(x, y, z)),
        _ => Err(format!("expected three finite numbers x,y,z, got {s:?}")),
    }
}

fn parse_pixel(s: &str) -> std::result::Result<(u32, u32), String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("expected X,Y, got {s:?}"))?;
    let p = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{v:?}: {e}"));
    Ok((p(x)?, p(y)?))
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum ViewArg {
    /// Along the scene camera's direction.
    Camera,
    #[value(name = "+x")]
    PosX,
    #[value(name = "-x")]
    NegX,
    #[value(name = "+y")]
    PosY,
    #[value(name = "-y")]
    NegY,
    #[value(name = "+z")]
    PosZ,
    #[value(name = "-z")]
    NegZ,
}

impl ViewArg {
    fn view(self) -> View {
        match self {
            Self::Camera => View::Camera,
            Self::PosX => View::Along(DVec3::X),
            Self::NegX => View::Along(-DVec3::X),
            Self::PosY => View::Along(DVec3::Y),
            Self::NegY => View::Along(-DVec3::Y),
            Self::PosZ => View::Along(DVec3::Z),
            Self::NegZ => View::Along(-DVec3::Z),
        }
    }
}

#[derive(Args)]
pub struct XrayArgs {
    #[command(flatten)]
    common: SolidArgs,
    /// Image size, WIDTHxHEIGHT (one parallel ray per pixel; the shorter side spans the scene).
    #[arg(long, value_parser = parse_res, default_value = "256x256")]
    res: (u32, u32),
    /// Direction of the beam.
    #[arg(long, value_enum, default_value = "camera", allow_hyphen_values = true)]
    view: ViewArg,
    /// Attenuation per part, JSON `{"default": MU, "parts": {"NAME": MU}}` (1/length, names are
    /// glTF node or mesh names): the image shows 1 - exp(-sum MU x length) instead of path length.
    #[arg(long, value_name = "FILE")]
    mu: Option<PathBuf>,
    /// 16-bit grayscale PNG; a false-colour copy with a scale bar goes next to it (NAME-colour.png).
    #[arg(long, short, value_name = "PNG", default_value = "xray.png")]
    out: PathBuf,
    /// Print the segments and the path length per part of this pixel.
    #[arg(long, value_name = "X,Y", value_parser = parse_pixel)]
    pixel: Option<(u32, u32)>,
    /// Write the pixel's path length per part as CSV (with --pixel).
    #[arg(long, value_name = "FILE", requires = "pixel")]
    csv: Option<PathBuf>,
    /// Print a JSON summary instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run_xray(a: XrayArgs) -> Result<ExitCode> {
    let run_started = std::time::Instant::now();
    let mut timings = Timings::default();
    let attenuation = a.mu.as_ref().map(|p| Attenuation::read(p)).transpose()?;
    let (ctx, scene, tracer) = a.common.open(&mut timings)?;
    let rays = beam(&scene, a.view.view(), a.res)?;
    let started = std::time::Instant::now();
    let x = xray(
        &tracer,
        &scene,
        rays,
        a.common.pairing.pairing(),
        attenuation.as_ref(),
    )?;
    let secs = started.elapsed().as_secs_f64();
    a.common.traced(&mut timings, &tracer, secs * 1e3);
    let started_write = std::time::Instant::now();
    let scale = crate::report::xray::write_png16(&x, &a.out)?;
    let stem = a
        .out
        .file_stem()
        .map_or("xray".into(), |s| s.to_string_lossy().to_string());
    let colour = a.out.with_file_name(format!("{stem}-colour.png"));
    crate::report::xray::write_false_colour(&x, &colour, &scene.name)?;
    let (what, _, _) = x.values();
    let pixel = a
        .pixel
        .map(|(px, py)| x.pixel(&scene, px, py))
        .transpose()?;
    if let (Some(path), Some(s)) = (&a.csv, &pixel) {
        let mut csv = String::from("part,node,mesh,length,mu\n");
        for (p, l) in s.length_per_part() {
            let (node, mesh) = names(&scene, p);
            let mu = attenuation
                .as_ref()
                .map_or(String::new(), |m| m.of(&scene, p).to_string());
            writeln!(csv, "{p},{},{},{l},{mu}", quote(&node), quote(&mesh))?;
        }
        write_file(path, &csv)?;
    }
    timings.since("write", started_write);
    if a.json {
        let mut doc = serde_json::json!({
            "scene": scene.name,
            "image": x.image,
            "pairing": x.pairing,
            "shows": what,
            "png16_full_scale": scale,
            "max_path_length": x.path_length.iter().copied().fold(0.0, f64::max),
            "hits": x.hits.hits.len(),
            "warnings": x.warnings,
            "seconds": secs,
            "pixel": pixel,
        });
        if a.common.timings {
            doc["timings"] = timings.json();
        }
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        let w = &x.warnings;
        println!(
            "{}: {}x{} parallel rays, {} hits, {:.2} s; {what}, 65535 = {scale:.6}",
            scene.name,
            x.image.0,
            x.image.1,
            x.hits.hits.len(),
            secs
        );
        println!(
            "pairing {:?}: {} unmatched entries, {} unmatched exits, {} rays starting inside, {} grazing hits, {} overlaps, {} overflowed rays",
            x.pairing, w.unmatched_entries, w.unmatched_exits, w.started_inside, w.grazing, w.overlaps, w.overflowed_rays
        );
        if let (Some((px, py)), Some(s)) = (a.pixel, &pixel) {
            println!("pixel {px},{py}:");
            print!("{}", segment_table(&scene, s, None));
        }
        println!("wrote {} and {}", a.out.display(), colour.display());
    }
    a.common.finish(&mut timings, run_started);
    Ok(done(&ctx))
}

/// Writes `doc` to `path`, or to standard output for `-`.
fn names(scene: &Scene, part: u32) -> (String, String) {
    let inst = scene.instances.get(part as usize);
    let node = inst.map_or(String::new(), |i| i.name.clone());
    let mesh = inst
        .and_then(|i| scene.meshes.get(i.mesh))
        .map_or(String::new(), |m| m.name.clone());
    (node, mesh)
}

fn quote(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// rtshot-style: the parts crossed in order, with the air before each.
fn segment_table(scene: &Scene, s: &RaySegments, dir_len: Option<f64>) -> String {
    let len = dir_len.unwrap_or(1.0);
    let mut out = format!(
        "  {:>3} {:>6} {:<24} {:<24} {:>12} {:>12} {:>11} {:>8} {:>8} {:>11}\n",
        "#", "part", "node", "mesh", "in", "out", "thickness", "obl in", "obl out", "air before"
    );
    let mut last = None::<f64>;
    for (k, g) in s.segments.iter().enumerate() {
        let (node, mesh) = names(scene, g.part);
        let gap = last.map_or("-".into(), |t: f64| {
            format!("{:.4}", ((g.t_in - t) * len).max(0.0))
        });
        writeln!(
            out,
            "  {:>3} {:>6} {:<24} {:<24} {:>12.4} {:>12.4} {:>11.4} {:>8.2} {:>8.2} {:>11}{}",
            k,
            g.part,
            node,
            mesh,
            g.t_in,
            g.t_out,
            g.length,
            g.obliquity_in_deg,
            g.obliquity_out_deg,
            gap,
            if g.from_origin {
                "  (from the origin)"
            } else {
                ""
            }
        )
        .expect("writing to a string");
        last = Some(last.map_or(g.t_out, |t: f64| t.max(g.t_out)));
    }
    writeln!(
        out,
        "  material {:.4}; {} unmatched entries, {} unmatched exits, {} started inside, {} grazing, {} overlaps",
        s.material_length, s.unmatched_entries, s.unmatched_exits, s.started_inside, s.grazing, s.overlaps
    )
    .expect("writing to a string");
    out
}

#[derive(Args)]
pub struct ShotlineArgs {
    #[command(flatten)]
    common: SolidArgs,
    /// Start of the shotline, x,y,z (scene units).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, required_unless_present = "rays")]
    origin: Option<DVec3>,
    /// Direction, x,y,z (need not be unit).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, required_unless_present = "rays")]
    dir: Option<DVec3>,
    /// Many shotlines from a ray file instead (binary RAY1 or CSV `ox,oy,oz,dx,dy,dz[,tmin,tmax]`).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["origin", "dir"])]
    rays: Option<PathBuf>,
    /// Every shotline's segments for scripts: JSON (one document) or CSV
    /// (one line a segment).
    #[command(flatten)]
    results: ResultsArgs,
}

pub fn run_shotline(a: ShotlineArgs) -> Result<ExitCode> {
    let run_started = std::time::Instant::now();
    let rays = match (&a.rays, a.origin, a.dir) {
        (Some(p), _, _) => Rays::read_file(p)?,
        (None, Some(o), Some(d)) => {
            if d.length() == 0.0 {
                bail!("--dir is the zero vector");
            }
            Rays::from_list(vec![Ray::new(
                o.as_vec3().to_array(),
                d.as_vec3().to_array(),
            )])?
        }
        _ => bail!("give --origin and --dir, or --rays"),
    };
    let mut timings = Timings::default();
    let (ctx, scene, tracer) = a.common.open(&mut timings)?;
    let query = Query {
        max_hits: MaxHits::All,
        output: Output::Exact,
        ..Query::default()
    };
    let started = std::time::Instant::now();
    let hits = tracer.trace(&rays, &query)?;
    let pairing = a.common.pairing.pairing();
    let mut docs = Vec::new();
    let mut csv = String::from(
        "ray,part,node,mesh,t_in,t_out,thickness,obliquity_in_deg,obliquity_out_deg,from_origin\n",
    );
    let to_stdout = a.results.to_stdout();
    let pairer = Pairer::new(&scene, pairing);
    for (i, r) in rays.rays.iter().enumerate() {
        let s = pairer.pair(r, hits.ray(i));
        if !to_stdout {
            println!(
                "shotline {i}: origin {:?} dir {:?} ({} hits, t in units of |dir| = {:.6})",
                r.origin,
                r.dir,
                hits.ray(i).len(),
                DVec3::from(r.dir.map(f64::from)).length()
            );
            print!(
                "{}",
                segment_table(&scene, &s, Some(DVec3::from(r.dir.map(f64::from)).length()))
            );
        }
        for g in &s.segments {
            let (node, mesh) = names(&scene, g.part);
            writeln!(
                csv,
                "{i},{},{},{},{},{},{},{},{},{}",
                g.part,
                quote(&node),
                quote(&mesh),
                g.t_in,
                g.t_out,
                g.length,
                if g.obliquity_in_deg.is_nan() {
                    String::new()
                } else {
                    g.obliquity_in_deg.to_string()
                },
                g.obliquity_out_deg,
                g.from_origin as u8
            )
            .expect("writing to a string");
        }
        let segs: Vec<serde_json::Value> = s
            .segments
            .iter()
            .map(|g| {
                let (node, mesh) = names(&scene, g.part);
                serde_json::json!({
                    "part": g.part, "node": node, "mesh": mesh,
                    "t_in": g.t_in, "t_out": g.t_out, "thickness": g.length,
                    "obliquity_in_deg": if g.obliquity_in_deg.is_nan() { None } else { Some(g.obliquity_in_deg) },
                    "obliquity_out_deg": g.obliquity_out_deg,
                    "from_origin": g.from_origin,
                })
            })
            .collect();
        docs.push(serde_json::json!({
            "ray": i, "origin": r.origin, "dir": r.dir, "hits": hits.ray(i).len(),
            "segments": segs, "material_length": s.material_length,
            "unmatched_entries": s.unmatched_entries, "unmatched_exits": s.unmatched_exits,
            "started_inside": s.started_inside, "grazing": s.grazing, "overlaps": s.overlaps,
        }));
    }
    a.common
        .traced(&mut timings, &tracer, started.elapsed().as_secs_f64() * 1e3);
    let with_timings = |mut doc: serde_json::Value, t: &Timings| {
        if a.common.timings {
            doc["timings"] = t.json();
        }
        doc
    };
    a.results.write(
        || {
            with_timings(
                serde_json::json!({ "scene": scene.name, "pairing": pairing, "shotlines": docs }),
                &timings,
            )
        },
        || csv,
    )?;
    a.common.finish(&mut timings, run_started);
    Ok(done(&ctx))
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum RuleArg {
    Parity,
    Winding,
}

#[derive(Args)]
pub struct InsideArgs {
    #[command(flatten)]
    common: SolidArgs,
    /// Points, one x,y,z a line.
    #[arg(long, value_name = "FILE")]
    points: PathBuf,
    /// Directions per point (odd): the rule along each, majority vote.
    #[arg(long, default_value_t = 7)]
    directions: u32,
    /// Along one direction, inside = an odd number of the part's crossings (parity), or more
    /// exits than entries by the triangles' normals (winding; nested shells are a union).
    #[arg(long, value_enum, default_value = "parity")]
    rule: RuleArg,
    /// Every point's answer for scripts: JSON (with the votes) or CSV (one
    /// line a point: the parts it is inside, `;`-separated).
    #[command(flatten)]
    results: ResultsArgs,
}

pub fn run_inside(a: InsideArgs) -> Result<ExitCode> {
    let run_started = std::time::Instant::now();
    let mut timings = Timings::default();
    let points = read_points(&a.points)?;
    let (ctx, scene, tracer) = a.common.open(&mut timings)?;
    let rule = match a.rule {
        RuleArg::Parity => InsideRule::Parity,
        RuleArg::Winding => InsideRule::Winding,
    };
    let started = std::time::Instant::now();
    let classes = classify(&tracer, &scene, &points, a.directions, rule)?;
    a.common
        .traced(&mut timings, &tracer, started.elapsed().as_secs_f64() * 1e3);
    let to_stdout = a.results.to_stdout();
    if !to_stdout {
        println!(
            "{:>6} {:<40} {:<32} votes (odd crossings / {})",
            "point", "x,y,z", "inside", a.directions
        );
        for (i, c) in classes.iter().enumerate() {
            let inside = if c.inside.is_empty() {
                "outside".to_string()
            } else {
                c.inside
                    .iter()
                    .map(|&p| scene.part_name(p))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            let votes = c
                .votes
                .iter()
                .filter(|(_, v)| *v > 0)
                .map(|(p, v)| format!("{}:{v}", scene.part_name(*p)))
                .collect::<Vec<_>>()
                .join(" ");
            println!(
                "{i:>6} {:<40} {inside:<32} {votes}{}",
                format!("{:.6},{:.6},{:.6}", c.point[0], c.point[1], c.point[2]),
                if c.disagree { "  DISAGREE" } else { "" }
            );
        }
    }
    let inside = classes.iter().filter(|c| !c.inside.is_empty()).count();
    let disagree = classes.iter().filter(|c| c.disagree).count();
    if !to_stdout {
        println!(
            "{} points: {inside} inside a part, {} outside, {disagree} where the directions disagree",
            classes.len(),
            classes.len() - inside
        );
    }
    let names: std::collections::BTreeMap<String, String> = classes
        .iter()
        .flat_map(|c| c.votes.iter().map(|v| v.0))
        .collect::<std::collections::BTreeSet<u32>>()
        .into_iter()
        .map(|p| (p.to_string(), scene.part_name(p)))
        .collect();
    a.results.write(
        || {
            let mut doc = serde_json::json!({
                "scene": scene.name,
                "directions": a.directions,
                "points": classes,
                "part_names": names,
            });
            if a.common.timings {
                doc["timings"] = timings.json();
            }
            doc
        },
        || {
            let mut csv = String::from("point,x,y,z,inside,disagree\n");
            for (i, c) in classes.iter().enumerate() {
                let inside: Vec<String> = c.inside.iter().map(|&p| scene.part_name(p)).collect();
                writeln!(
                    csv,
                    "{i},{},{},{},{},{}",
                    c.point[0],
                    c.point[1],
                    c.point[2],
                    quote(&inside.join(";")),
                    c.disagree as u8
                )
                .expect("writing to a string");
            }
            csv
        },
    )?;
    a.common.finish(&mut timings, run_started);
    Ok(done(&ctx))
}
