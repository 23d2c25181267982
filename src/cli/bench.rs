//! `multihit bench`: the main job. Every scene, the baselines and the gather
//! variants, timed with GPU timestamps; a table, JSON and CSV.

use super::{
    load_scene, progress, report_validation, write_file, BackendArg, DeviceArgs, LayoutArg,
    MethodArg, QueryArgs, SceneArgs, SortArg,
};
use anyhow::{Context as _, Result};
use clap::Args;
use multihit::bench::{default_queries, measure, summaries, to_csv, BenchRow, Protocol};
use multihit::scene::builtin_names;
use multihit::verify::ReferenceRun;
use multihit::{MaxHits, Method, Query, SortMode, Tracer};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct BenchArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    query: QueryArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// Timed repetitions per configuration (the median is reported).
    #[arg(long, default_value_t = Protocol::default().frames)]
    frames: u32,
    /// Untimed repetitions before timing.
    #[arg(long, default_value_t = Protocol::default().warmup)]
    warmup: u32,
    /// Configurations whose first frame takes longer than this many GPU ms are timed from that frame alone.
    #[arg(long, default_value_t = Protocol::default().slow_ms, value_name = "MS")]
    slow_ms: f64,
    /// Skip checking each result against the CPU reference.
    #[arg(long)]
    no_check: bool,
    /// Folder for bench.json and bench.csv.
    #[arg(long, default_value = "out/bench", value_name = "DIR")]
    out: PathBuf,
}

pub fn run(a: BenchArgs) -> Result<ExitCode> {
    let ctx = a.device.context(false)?;
    let protocol = Protocol {
        warmup: a.warmup,
        frames: a.frames.max(1),
        slow_ms: a.slow_ms,
    };
    let mut queries = select_queries(&a, &ctx);
    for q in &mut queries {
        q.merge = !a.query.no_merge;
        q.capacity = a.query.capacity;
        q.barycentrics = a.query.barycentrics;
        q.retrace_eps = a.query.retrace_eps;
        q.validate()?;
    }
    let names: Vec<String> = builtin_names()
        .iter()
        .map(|n| format!("builtin:{n}"))
        .collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let specs = a.scene.scene_list(&names);
    let pb = progress((specs.len() * queries.len()) as u64, "bench");
    let mut rows: Vec<BenchRow> = Vec::new();
    let started = std::time::Instant::now();
    for spec in &specs {
        let scene = load_scene(spec)?;
        pb.set_message(format!("{} build", scene.name));
        let tracer = Tracer::new(&ctx, &scene).with_context(|| format!("uploading {spec}"))?;
        let (rays, _) = a.scene.rays_for(&scene)?;
        let reference = (!a.no_check).then(|| {
            pb.set_message(format!("{} reference", scene.name));
            ReferenceRun::new(&scene, &rays)
        });
        let tris = scene.instance_triangle_count();
        for q in &queries {
            pb.set_message(format!("{} {}", scene.name, q.label()));
            rows.push(
                measure(
                    &scene.name,
                    tris,
                    &tracer,
                    &rays,
                    q,
                    protocol,
                    reference.as_ref(),
                )
                .with_context(|| format!("{} {}", scene.name, q.label()))?,
            );
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    let info = ctx.info();
    println!(
        "device: {} ({} {}); rays: {}; {} warm-up + {} timed frames, median GPU time (timestamps)",
        info.name,
        info.driver_name,
        info.driver_info,
        a.scene
            .rays
            .as_ref()
            .map_or(format!("camera {}x{}", a.scene.res.0, a.scene.res.1), |p| p
                .display()
                .to_string()),
        protocol.warmup,
        protocol.frames
    );
    print_table(&rows);
    println!(
        "(Mrays/s and Mhits/s over trace + probe + sort; probe: culling's re-trace of tied rays)"
    );
    print!("{}", summaries(&rows));
    let csv = a.out.join("bench.csv");
    let json = a.out.join("bench.json");
    write_file(&csv, &to_csv(&rows))?;
    let doc = serde_json::json!({
        "device": info,
        "protocol": protocol,
        "resolution": a.scene.res,
        "rays_file": a.scene.rays,
        "seconds": started.elapsed().as_secs_f64(),
        "rows": rows,
    });
    write_file(&json, &serde_json::to_string_pretty(&doc)?)?;
    println!("wrote {} and {}", csv.display(), json.display());
    Ok(if report_validation(&ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn print_table(rows: &[BenchRow]) {
    println!(
        "{:<9} {:<28} {:>9} {:>8} {:>8} {:>9} {:>9} {:>8} {:>7} {:>9} {:>8}",
        "scene",
        "config",
        "trace ms",
        "probe ms",
        "sort ms",
        "Mrays/s",
        "Mhits/s",
        "hits/ray",
        "max",
        "swaps/ray",
        "exact %"
    );
    for r in rows {
        println!(
            "{:<9} {:<28} {:>9.2} {:>8} {:>8.2} {:>9.3} {:>9.3} {:>8.2} {:>7} {:>9.2} {:>8}",
            r.scene,
            r.config,
            r.trace_ms.median,
            if r.query.method == Method::Cull {
                format!("{:.2}", r.probe_ms.median)
            } else {
                "-".into()
            },
            r.sort_ms.median,
            r.mrays_per_s,
            r.mhits_per_s,
            r.hits_per_ray,
            r.max_hits_per_ray,
            r.swaps_per_ray,
            r.exact_percent.map_or("-".into(), |e| format!("{e:.2}"))
        );
    }
}

/// The default set, unless the configuration flags narrow it: then the
/// baselines plus their cross product.
fn select_queries(a: &BenchArgs, ctx: &multihit::Context) -> Vec<Query> {
    let q = &a.query;
    let narrowed = q.layout.is_some()
        || q.sort.is_some()
        || !q.max_hits.is_empty()
        || q.backend.is_some()
        || q.method.is_some();
    let backends = q.backends(BackendArg::All, ctx);
    if !narrowed {
        return default_queries(&backends);
    }
    let mut out = vec![
        Query::first_hit(),
        Query {
            sort: SortMode::None,
            ..Query::default()
        },
    ];
    for backend in backends {
        for method in q.methods(MethodArg::Gather) {
            for layout in q.layouts(LayoutArg::Aos) {
                for sort in q.sorts(SortArg::Progressive) {
                    for max_hits in q.max_hits(&[MaxHits::N(4), MaxHits::All]) {
                        let c = Query {
                            method,
                            backend,
                            layout,
                            sort,
                            max_hits,
                            ..Query::default()
                        };
                        if c.validate().is_ok() && !out.contains(&c) {
                            out.push(c);
                        }
                    }
                }
            }
        }
    }
    out
}
