//! `multihit bench`: the main job. Every scene under a profile, the paper's
//! configurations plus the speed-against-accuracy sweep, timed with GPU
//! timestamps and checked against the CPU reference; tables on the
//! terminal, and results.json, results.csv, report.md, charts/ and
//! heatmaps/ in the output folder.

use super::{
    load_scene, progress, report_validation, write_file, BackendArg, DeviceArgs, LayoutArg,
    MethodArg, PeerArg, QueryArgs, SceneArgs, SortArg, TraversalArg,
};
use crate::bench::{
    accuracy_queries, default_queries, measure, measure_builds, summaries, to_csv, BenchDoc,
    BenchRow, Profile, Protocol,
};
use crate::report::heatmap::{self, Metric};
use crate::report::{charts, tables};
use anyhow::{bail, Context as _, Result};
use clap::{Args, ValueEnum};
use multihit::scene::{builtin_names, stress_case, stress_names};
use multihit::verify::stress::{run_case, stress_queries};
use multihit::verify::ReferenceSample;
use multihit::{Backend, HitList, MaxHits, Method, Query, SortMode};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum ProfileArg {
    /// Every built-in scene at 64x64, 1 warm-up + 3 frames (minutes on lavapipe).
    Quick,
    /// The paper's protocol: 1024x1024, 100 frames, every scene.
    Paper,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Resolution, frames and reference sample size: `quick` or `paper`.
    #[arg(long, value_enum, default_value = "quick")]
    profile: ProfileArg,
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    query: QueryArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// Timed repetitions per configuration (the median is reported) [default: the profile's].
    #[arg(long)]
    frames: Option<u32>,
    /// Untimed repetitions before timing [default: the profile's].
    #[arg(long)]
    warmup: Option<u32>,
    /// Configurations whose first frame takes longer than this many GPU ms are timed from that frame alone [default: the profile's].
    #[arg(long, value_name = "MS")]
    slow_ms: Option<f64>,
    /// Skip checking each result against the CPU reference.
    #[arg(long)]
    no_check: bool,
    /// Check at most this many rays per scene against the reference (an even sample) [default: the profile's].
    #[arg(long, value_name = "RAYS")]
    reference_rays: Option<usize>,
    /// Leave out the speed-against-accuracy sweep (re-trace epsilons, capped buffers).
    #[arg(long)]
    no_sweep: bool,
    /// Leave out the stability report on the stress scenes (as `verify --stress`; ~20 s on lavapipe).
    #[arg(long)]
    no_stress: bool,
    /// Leave out the build comparison (orders x BLAS per mesh/merged, and a pre-sorted copy,
    /// with first-hit and all-hit traces on the pipeline and ray queries).
    #[arg(long)]
    no_builds: bool,
    /// Leave out the end-to-end table (all-hit calls per backend: 3 fresh `multihit trace`
    /// processes and 3 calls on the warm tracer, wall clock, GPU time, peak memory).
    #[arg(long)]
    no_end_to_end: bool,
    /// Also time the same rays through a peer engine on this CPU (first hit, all hits, N closest
    /// with culling) beside the compute backend's rows, with the ratio; adds those compute rows
    /// to the run (when the compute backend is in it). Without a build with `--features embree` the table says "not installed".
    #[arg(long, value_enum)]
    peer: Option<PeerArg>,
    /// Output folder [default: bench-results/<UTC timestamp>].
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    out: Option<PathBuf>,
    /// Compare two earlier runs instead of measuring: A/results.json B/results.json.
    #[arg(long, num_args = 2, value_names = ["A", "B"])]
    compare: Vec<PathBuf>,
}

pub fn run(a: BenchArgs) -> Result<ExitCode> {
    if !a.compare.is_empty() {
        return compare(&a.compare[0], &a.compare[1]);
    }
    let profile = match a.profile {
        ProfileArg::Quick => Profile::Quick,
        ProfileArg::Paper => Profile::Paper,
    };
    let base = profile.protocol();
    let protocol = Protocol {
        warmup: a.warmup.unwrap_or(base.warmup),
        frames: a.frames.unwrap_or(base.frames).max(1),
        slow_ms: a.slow_ms.unwrap_or(base.slow_ms),
    };
    let res = a.scene.res_or(profile.resolution());
    let reference_rays = a.reference_rays.unwrap_or(profile.reference_rays());
    let out = a.out.clone().unwrap_or_else(default_out);
    let ctx = a.device.context(false)?;
    let info = ctx.info().clone();
    let mut selected = select_queries(&a, &ctx);
    if a.peer.is_some()
        && a.query
            .backends(BackendArg::All, &ctx)
            .contains(&Backend::Compute)
    {
        for q in crate::bench::peer_queries() {
            if !selected.contains(&q) {
                selected.push(q);
            }
        }
    }
    let mut queries =
        multihit::with_traversals(selected, &a.query.traversals(TraversalArg::All, &ctx));
    for q in &mut queries {
        apply_flags(q, &a.query);
        q.validate()?;
    }
    let backends = a.query.backends(BackendArg::All, &ctx);
    // SIMD heatmaps need a sort stage with subgroup ballots.
    let heat_backend = if info.ballot_any_hit {
        Some(Backend::Pipeline)
    } else if info.ballot_compute && backends.contains(&Backend::RayQuery) {
        Some(Backend::RayQuery)
    } else {
        backends.first().copied()
    };
    // The sweep runs on one backend: ray queries where there are (ε
    // re-trace is several times faster there on lavapipe).
    let sweep_backend = if backends.contains(&Backend::RayQuery) {
        Backend::RayQuery
    } else {
        backends.first().copied().unwrap_or(Backend::Pipeline)
    };
    let sweep = !a.no_sweep;
    let methods = a.query.methods(MethodArg::All);
    let names: Vec<String> = builtin_names()
        .iter()
        .map(|n| format!("builtin:{n}"))
        .collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let specs = a.scene.scene_list(&names);
    let per_scene = queries.len() + if sweep { 8 } else { 0 };
    let pb = progress((specs.len() * per_scene) as u64, "bench");
    let mut rows: Vec<BenchRow> = Vec::new();
    let mut builds = Vec::new();
    let mut end_to_end = Vec::new();
    let mut peer = Vec::new();
    let mut charts_written = Vec::new();
    let mut heatmaps_written = Vec::new();
    let started = std::time::Instant::now();
    for spec in &specs {
        let scene = load_scene(spec)?;
        pb.set_message(format!("{} build", scene.name));
        let tracer = a
            .query
            .tracer(&ctx, &scene, BackendArg::All)
            .with_context(|| format!("uploading {spec}"))?;
        let (rays, _) = a.scene.rays_at(&scene, res)?;
        let reference = (!a.no_check).then(|| {
            pb.set_message(format!("{} reference", scene.name));
            ReferenceSample::new(&scene, &rays, reference_rays)
        });
        let mut scene_queries = queries.clone();
        let first = rows.len();
        let mut heat: Vec<(String, HitList)> = Vec::new();
        let mut k = 0;
        while k < scene_queries.len() {
            let q = scene_queries[k].clone();
            pb.set_message(format!("{} {}", scene.name, q.label()));
            let (row, hits) = measure(&scene, &tracer, &rays, &q, protocol, reference.as_ref())
                .with_context(|| format!("{} {}", scene.name, q.label()))?;
            if Some(q.backend) == heat_backend
                && q.method == Method::Gather
                && q.max_hits == MaxHits::All
                && q.capacity == Query::default().capacity
                && q.layout == multihit::HitLayout::Aos
                && q.sort != SortMode::None
            {
                heat.push((row.config.clone(), hits));
            }
            rows.push(row);
            pb.inc(1);
            k += 1;
            if k == queries.len() && sweep {
                // The sweep's capped buffers sit below this scene's deepest ray.
                let deepest = reference
                    .as_ref()
                    .map(|r| r.max_crossings())
                    .unwrap_or(0)
                    .max(
                        rows[first..]
                            .iter()
                            .map(|r| r.max_hits_per_ray as usize)
                            .max()
                            .unwrap_or(0),
                    );
                let (lo, hi) = scene.bounds();
                for mut q in accuracy_queries(sweep_backend, (hi - lo).length(), deepest) {
                    if !methods.contains(&q.method) {
                        continue;
                    }
                    apply_flags(&mut q, &a.query);
                    q.retrace_eps = q.retrace_eps.or(a.query.retrace_eps);
                    if !scene_queries.contains(&q) {
                        scene_queries.push(q);
                    }
                }
                pb.inc_length((scene_queries.len() - queries.len()) as u64);
                pb.dec_length(8);
            }
        }
        if !a.no_builds {
            let bb: Vec<Backend> = backends
                .iter()
                .copied()
                .filter(|b| matches!(b, Backend::Pipeline | Backend::RayQuery))
                .collect();
            builds.extend(measure_builds(
                &ctx,
                &scene,
                &rays,
                &bb,
                protocol,
                reference.as_ref(),
                |v| pb.set_message(format!("{} build {v}", scene.name)),
            )?);
        }
        if !a.no_end_to_end {
            for &b in backends
                .iter()
                .filter(|b| matches!(b, Backend::Pipeline | Backend::RayQuery | Backend::Compute))
            {
                pb.set_message(format!("{} end to end {b:?}", scene.name));
                if a.scene.rays.is_none() {
                    let fresh =
                        |cached| crate::bench::fresh_process(spec, &scene.name, res, b, 3, cached);
                    end_to_end.push(fresh(false)?);
                    if b == Backend::Compute {
                        end_to_end.push(fresh(true)?);
                    }
                }
                end_to_end.push(crate::bench::warm_tracer(
                    &tracer,
                    &scene.name,
                    &rays,
                    b,
                    3,
                )?);
            }
        }
        if a.peer == Some(PeerArg::Embree) {
            pb.set_message(format!("{} Embree", scene.name));
            peer.extend(crate::bench::peer_rows(
                &scene,
                &rays,
                &rows[first..],
                protocol,
            )?);
        }
        let mine: Vec<&BenchRow> = rows[first..].iter().collect();
        let chart_dir = out.join("charts");
        let bars = chart_dir.join(format!("{}-mhits.png", scene.name));
        charts::mhits_bars(&bars, &scene.name, &mine)?;
        charts_written.push(bars);
        if reference.is_some() {
            let acc = chart_dir.join(format!("{}-accuracy.png", scene.name));
            charts::speed_accuracy(&acc, &scene.name, &mine)?;
            charts_written.push(acc);
        }
        if rays.image.is_some() && !heat.is_empty() {
            let traces: Vec<(&str, &HitList)> = heat.iter().map(|(n, h)| (n.as_str(), h)).collect();
            for metric in [Metric::Hits, Metric::Swaps, Metric::Simd] {
                let path =
                    out.join("heatmaps")
                        .join(format!("{}-{}.png", scene.name, metric.file_stem()));
                let title = format!("{}: {} ({}x{})", scene.name, metric.name(), res.0, res.1);
                heatmap::draw_traces(&path, &title, metric, rays.image, &traces)?;
                heatmaps_written.push(path);
            }
        }
    }
    pb.finish_and_clear();
    let mut stability = Vec::new();
    if !a.no_stress {
        let pb = progress(stress_names().len() as u64, "stress");
        for name in stress_names() {
            let case = stress_case(name)?;
            let tracer = a.query.tracer(&ctx, &case.scene, BackendArg::All)?;
            let reference = ReferenceSample::new(&case.scene, &case.rays, usize::MAX);
            let queries = stress_queries(&backends, reference.max_crossings());
            stability.extend(run_case(&tracer, &case, &reference, &queries, |q| {
                pb.set_message(format!("{name} {}", q.label()))
            })?);
            pb.inc(1);
        }
        pb.finish_and_clear();
    }
    let rel = |v: &[PathBuf]| -> Vec<String> {
        v.iter()
            .map(|p| p.strip_prefix(&out).unwrap_or(p).display().to_string())
            .collect()
    };
    let doc = BenchDoc {
        multihit_version: env!("CARGO_PKG_VERSION").into(),
        device: info.clone(),
        profile: Some(profile),
        protocol,
        resolution: a.scene.rays.is_none().then_some(res),
        rays_file: a.scene.rays.as_ref().map(|p| p.display().to_string()),
        reference_rays: (!a.no_check).then_some(reference_rays),
        heatmap_backend: heat_backend,
        seconds: started.elapsed().as_secs_f64(),
        rows,
        charts: rel(&charts_written),
        heatmaps: rel(&heatmaps_written),
        stability,
        builds,
        end_to_end,
        peer,
    };
    println!(
        "device: {} ({} {}), subgroup size {}; rays: {}; {} warm-up + {} timed frames; median GPU time (timestamps)",
        info.name,
        info.driver_name,
        info.driver_info,
        info.subgroup_size,
        doc.rays_file.clone().unwrap_or(format!("camera {}x{}", res.0, res.1)),
        protocol.warmup,
        protocol.frames
    );
    print!("{}", tables::results(&doc.rows).to_text());
    for t in tables::paper(&doc.rows) {
        print!("{}", t.to_text());
    }
    let side = tables::backends(&doc.rows);
    if side.header.len() > 5 {
        print!("{}", side.to_text());
    }
    print!("{}", tables::memory(&doc.rows).to_text());
    if !doc.builds.is_empty() {
        print!("{}", tables::builds(&doc.builds).to_text());
    }
    if !doc.end_to_end.is_empty() {
        print!("{}", tables::end_to_end(&doc.end_to_end).to_text());
    }
    if a.peer.is_some() {
        print!("{}", tables::peer(&doc.peer).to_text());
    }
    if !a.no_check {
        print!("{}", tables::accuracy(&doc.rows).to_text());
    }
    if !doc.stability.is_empty() {
        print!("{}", tables::stability(&doc.stability).to_text());
    }
    print!("{}", summaries(&doc.rows));
    write_file(&out.join("results.csv"), &to_csv(&doc.rows))?;
    write_file(
        &out.join("results.json"),
        &serde_json::to_string_pretty(&doc)?,
    )?;
    write_file(&out.join("report.md"), &crate::report::markdown(&doc))?;
    println!(
        "\nwrote {0}/results.json, results.csv, report.md, {1} charts and {2} heatmaps ({0}/charts, {0}/heatmaps) in {3:.0} s",
        out.display(),
        doc.charts.len(),
        doc.heatmaps.len(),
        doc.seconds
    );
    Ok(if report_validation(&ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn apply_flags(q: &mut Query, a: &QueryArgs) {
    if let Some(o) = a.output_mode {
        q.output = o.output();
        if q.validate().is_err() {
            q.output = multihit::Output::Fixed;
        }
    }
    q.merge = !a.no_merge;
    if q.capacity == Query::default().capacity {
        q.capacity = a.capacity();
    }
    q.barycentrics = a.barycentrics;
    if q.retrace_eps.is_none() {
        q.retrace_eps = a.retrace_eps;
    }
}

/// `bench-results/<UTC time>`, sortable and free of characters that need quoting.
fn default_out() -> PathBuf {
    let t = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string();
    PathBuf::from("bench-results").join(t.replace(':', "").trim_end_matches('Z'))
}

fn compare(a: &Path, b: &Path) -> Result<ExitCode> {
    let da = BenchDoc::read(a)?;
    let db = BenchDoc::read(b)?;
    let t = tables::compare(&da.rows, &db.rows, "A", "B");
    if t.rows.is_empty() {
        bail!(
            "{} and {} have no (scene, configuration) in common",
            a.display(),
            b.display()
        );
    }
    println!(
        "A: {} ({}), {}",
        a.display(),
        da.device.name,
        da.device.driver_info
    );
    println!(
        "B: {} ({}), {}",
        b.display(),
        db.device.name,
        db.device.driver_info
    );
    print!("{}", t.to_text());
    Ok(ExitCode::SUCCESS)
}

/// The default set, unless the configuration flags narrow it: then the
/// baselines plus their cross product.
fn select_queries(a: &BenchArgs, ctx: &multihit::Context) -> Vec<Query> {
    let q = &a.query;
    let narrowed = q.layout.is_some()
        || q.sort.is_some()
        || !q.max_hits.is_empty()
        || q.backend.is_some()
        || !q.method.is_empty();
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
        // Each backend's first-hit kernel (the pipeline's is above).
        let first = Query {
            backend,
            ..Query::first_hit()
        };
        if first.validate().is_ok() && !out.contains(&first) {
            out.push(first);
        }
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
