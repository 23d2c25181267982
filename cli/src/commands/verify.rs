//! `multihit verify`: every configuration against the CPU reference.

use super::{
    load_scene, progress, report_validation, BackendArg, DeviceArgs, LayoutArg, MethodArg, PeerArg,
    QueryArgs, ResultsArgs, SceneArgs, SortArg, TraversalArg,
};
use crate::report::tables;
use anyhow::{Context as _, Result};
use clap::Args;
use multihit::reference::{Parity, ParityOracle};
use multihit::scene::{builtin_names, grid_stress_rays, stress_case, stress_names};
use multihit::verify::stress::{run_case, stress_queries};
use multihit::verify::ReferenceSample;
use multihit::verify::{verify_one, Configurations, ReferenceRun, VerifyRow};
use multihit::{MaxHits, Rays, SortMode};
use std::process::ExitCode;

#[derive(Args)]
pub struct VerifyArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    query: QueryArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// Skip the stress rays aimed at the edges and vertices of builtin:grid
    /// (run by default when no --scene is given).
    #[arg(long)]
    no_stress: bool,
    /// Every row for scripts: JSON (rows, parity, peer) or CSV (one line a
    /// configuration).
    #[command(flatten)]
    results: ResultsArgs,
    /// The stability report instead: every method on every stress scene
    /// (builtin:stress-*, or those given with --scene), with its own rays.
    #[arg(long)]
    stress: bool,
    /// Also trace every scene with a peer engine and compare per-ray hit
    /// counts with each backend's all-hit gather, every difference
    /// classified (needs a build with `--features embree`).
    #[arg(long, value_enum)]
    peer: Option<PeerArg>,
}

pub fn run(a: VerifyArgs) -> Result<ExitCode> {
    // Validation is on by default here: a verified run should also be a clean one.
    let ctx = a.device.context(true)?;
    if a.stress {
        return stress(&a, &ctx);
    }
    let configs = Configurations {
        backends: a.query.backends(BackendArg::All, &ctx),
        methods: a.query.methods(MethodArg::All),
        layouts: a.query.layouts(LayoutArg::All),
        sorts: a.query.sorts(SortArg::All),
        max_hits: a
            .query
            .max_hits(&[MaxHits::N(1), MaxHits::N(4), MaxHits::N(16), MaxHits::All]),
        first_hit: true,
        capacity: a.query.capacity(),
        merge: !a.query.no_merge,
        retrace_eps: a.query.retrace_eps,
        output: a
            .query
            .output_mode
            .map_or(multihit::Output::Fixed, super::OutputArg::output),
    };
    let queries = multihit::with_traversals(
        configs.queries(),
        &a.query.traversals(TraversalArg::All, &ctx),
    );
    let names: Vec<String> = builtin_names()
        .iter()
        .map(|n| format!("builtin:{n}"))
        .collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let specs = a.scene.scene_list(&names);
    let stress = a.scene.scenes.is_empty() && !a.no_stress;
    let cases = specs.len() + stress as usize;
    let pb = progress((cases * queries.len()) as u64, "verify");
    let mut rows: Vec<VerifyRow> = Vec::new();
    let mut parity: Vec<ParityRows> = Vec::new();
    let mut peers: Vec<PeerRow> = Vec::new();
    if a.peer.is_some() && !cfg!(feature = "embree") {
        anyhow::bail!(
            "--peer embree: this multihit was built without Embree; build with \
             `cargo run --release --features embree -- verify --peer embree` (needs libembree-dev)"
        );
    }
    for ci in 0..cases {
        let (spec, stress_case) = if ci < specs.len() {
            (specs[ci].as_str(), false)
        } else {
            ("builtin:grid", true)
        };
        let scene = load_scene(spec)?;
        let tracer = a
            .query
            .tracer(&ctx, &scene, BackendArg::All)
            .with_context(|| format!("uploading {spec}"))?;
        let (rays, desc) = if stress_case {
            (
                Rays::from_list(grid_stress_rays())?,
                "grid stress rays".to_string(),
            )
        } else {
            a.scene.rays_for(&scene)?
        };
        pb.set_message(format!("{} reference", scene.name));
        let reference = ReferenceRun::new(&scene, &rays);
        let oracle = ParityOracle::new(&scene, reference.eps_pos, reference.merge_eps);
        let first = rows.len();
        for q in &queries {
            pb.set_message(format!("{} {}", scene.name, q.label()));
            let (comparison, parity) = verify_one(&tracer, &rays, &reference, &oracle, q)
                .with_context(|| format!("{} {}", scene.name, q.label()))?;
            rows.push(VerifyRow {
                scene: scene.name.clone(),
                rays: desc.clone(),
                config: q.label(),
                query: q.clone(),
                eps_pos: reference.eps_pos,
                merge_eps: reference.merge_eps,
                comparison,
                parity,
            });
            pb.inc(1);
        }
        // The uncapped all-hit path (trace's default), per backend, where
        // all-hit gathering is asked for: the first layout and sort asked.
        let uncapped = configs.max_hits.contains(&MaxHits::All)
            && configs.methods.contains(&multihit::Method::Gather)
            && !stress_case;
        // On the compute backend host sorting too, as Python's
        // list_intersections traces: candidates past their slots go to the
        // spill pool (Tracer::set_spill_pool), checked here against the
        // reference.
        let host_sorted = configs.sorts.contains(&SortMode::Host);
        let uncapped_queries = configs
            .backends
            .iter()
            .filter(|_| uncapped)
            .flat_map(|&backend| {
                let sorts = if backend == multihit::Backend::Compute
                    && host_sorted
                    && configs.sorts[0] != SortMode::Host
                {
                    vec![configs.sorts[0], SortMode::Host]
                } else {
                    vec![configs.sorts[0]]
                };
                sorts.into_iter().map(move |sort| (backend, sort))
            })
            .collect::<Vec<_>>();
        for (backend, sort) in uncapped_queries {
            let q = multihit::Query {
                backend,
                max_hits: MaxHits::All,
                merge: configs.merge,
                layout: configs.layouts[0],
                sort,
                ..multihit::Query::default()
            };
            pb.set_message(format!("{} {} uncapped", scene.name, q.label()));
            let (hits, q, _, _) = tracer
                .trace_uncapped(&rays, &q)
                .with_context(|| format!("{} {} uncapped", scene.name, q.label()))?;
            let (comparison, parity) =
                multihit::verify::check_one(&rays, &hits, &reference, &oracle, &q);
            rows.push(VerifyRow {
                scene: scene.name.clone(),
                rays: desc.clone(),
                config: format!("{}/uncapped", q.label()),
                query: q,
                eps_pos: reference.eps_pos,
                merge_eps: reference.merge_eps,
                comparison,
                parity,
            });
        }
        // The same check without merging, per backend (the merge's effect),
        // and on the reference's own crossings.
        let mut no_merge = Vec::new();
        for &backend in &configs.backends {
            let q = multihit::Query {
                backend,
                max_hits: MaxHits::All,
                capacity: configs.capacity,
                merge: false,
                ..multihit::Query::default()
            };
            pb.set_message(format!("{} {} --no-merge", scene.name, q.label()));
            let hits = tracer
                .trace(&rays, &q)
                .with_context(|| format!("{} {} without merging", scene.name, q.label()))?;
            no_merge.push((
                q.label(),
                oracle.check(&rays, &hits, Some(&reference.crossings)),
            ));
        }
        if let Some(PeerArg::Embree) = a.peer {
            pb.set_message(format!("{} Embree", scene.name));
            peers.extend(
                embree_counts(&scene, &tracer, &rays, &configs, &reference, &oracle)?
                    .into_iter()
                    .map(|(config, counts)| PeerRow {
                        scene: scene.name.clone(),
                        rays: desc.clone(),
                        config,
                        counts,
                    }),
            );
        }
        parity.push(ParityRows {
            scene: scene.name.clone(),
            rays: desc.clone(),
            reference: oracle.check_reference(&rays, &reference.crossings),
            merged: rows[first..]
                .iter()
                .filter_map(|r| Some((r.config.clone(), r.parity.clone()?, r.must_be_exact())))
                .collect(),
            no_merge,
        });
    }
    pb.finish_and_clear();
    print_table(&rows);
    print_parity(&parity);
    if a.peer.is_some() {
        print_peers(&peers);
    }
    println!("tolerance: |dt| <= eps * (2 + 1/cos(angle to normal)) / |d| + merge_eps, eps = diagonal * 2^-17 + max|coordinate| * 2^-20:");
    let mut seen = Vec::new();
    for r in &rows {
        if !seen.contains(&&r.scene) {
            seen.push(&r.scene);
            println!(
                "  {:<10} eps {:.3e}  merge_eps {:.3e}",
                r.scene, r.eps_pos, r.merge_eps
            );
        }
    }
    let invalid = report_validation(&ctx);
    let owed: Vec<&VerifyRow> = rows.iter().filter(|r| r.must_be_exact()).collect();
    let exact = owed.iter().filter(|r| r.exact()).count();
    let inexact: Vec<&VerifyRow> = rows.iter().filter(|r| !r.must_be_exact()).collect();
    a.results.write(
        || {
            serde_json::json!({
                "device": ctx.info(),
                "rows": rows,
                "parity": parity,
                "peer": peers,
                "exact": exact,
                "total": owed.len(),
            })
        },
        || rows_csv(&rows),
    )?;
    for r in owed.iter().filter(|r| !r.exact()) {
        for e in r.comparison.examples.iter().take(2) {
            eprintln!("{} {} {}: {e}", r.scene, r.rays, r.config);
        }
        for e in r.parity.iter().flat_map(|p| p.examples.iter().take(2)) {
            eprintln!("{} {} {}: parity: {e}", r.scene, r.rays, r.config);
        }
    }
    if ctx.info().validation {
        println!(
            "validation layer: on, {}",
            if invalid {
                "MESSAGES (see above)"
            } else {
                "silent"
            }
        );
    } else {
        println!("validation layer: not installed");
    }
    if !inexact.is_empty() {
        let c = |f: fn(&VerifyRow) -> u64| inexact.iter().map(|r| f(r)).sum::<u64>();
        println!(
            "inexact methods (reported, not failed): {} configurations, {} exact, {} missed, {} extra hits",
            inexact.len(),
            inexact.iter().filter(|r| r.exact()).count(),
            c(|r| r.comparison.missed),
            c(|r| r.comparison.extra),
        );
    }
    println!("verify: {exact}/{} configurations exact", owed.len());
    let peers_ok = peers.iter().all(|p| p.counts.ok());
    if !peers.is_empty() {
        println!(
            "peer: {}/{} comparisons with every difference explained",
            peers.iter().filter(|p| p.counts.ok()).count(),
            peers.len()
        );
    }
    Ok(if exact == owed.len() && !invalid && peers_ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// One line a configuration, for scripts.
fn rows_csv(rows: &[VerifyRow]) -> String {
    let mut csv = String::from(
        "scene,rays,config,ray_count,exact_percent,missed,extra,order_errors,max_dt,overflowed_rays,hits,parity_checked,parity_failures,parity_uncertain,must_be_exact\n",
    );
    for r in rows {
        let c = &r.comparison;
        let p = r.parity.as_ref();
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.scene,
            r.rays,
            r.config,
            c.rays,
            c.exact_percent(),
            c.missed,
            c.extra,
            c.order_errors,
            c.max_dt,
            c.overflowed_rays,
            c.gpu_hits,
            p.map_or(String::new(), |p| p.rays_checked.to_string()),
            p.map_or(String::new(), |p| p.failures.to_string()),
            p.map_or(String::new(), |p| p.uncertain.to_string()),
            r.must_be_exact()
        );
    }
    csv
}

fn print_table(rows: &[VerifyRow]) {
    println!(
        "{:<10} {:<18} {:<28} {:>7} {:>9} {:>7} {:>6} {:>6} {:>9} {:>6} {:>8}",
        "scene",
        "rays",
        "config",
        "rays",
        "exact %",
        "missed",
        "extra",
        "order",
        "max|dt|",
        "ovf",
        "hits"
    );
    for r in rows {
        let c = &r.comparison;
        println!(
            "{:<10} {:<18} {:<28} {:>7} {:>9.3} {:>7} {:>6} {:>6} {:>9.2e} {:>6} {:>8}",
            r.scene,
            r.rays,
            r.config,
            c.rays,
            c.exact_percent(),
            c.missed,
            c.extra,
            c.order_errors,
            c.max_dt,
            c.overflowed_rays,
            c.gpu_hits
        );
    }
}

/// One scene's parity checks: the reference's own crossings, every
/// all-hit configuration, and gathering without merging per backend.
#[derive(serde::Serialize)]
struct ParityRows {
    scene: String,
    rays: String,
    reference: Parity,
    /// Label, parity, and whether the method must be exact.
    merged: Vec<(String, Parity, bool)>,
    no_merge: Vec<(String, Parity)>,
}

fn print_parity(scenes: &[ParityRows]) {
    println!();
    println!(
        "parity on closed shells (entries and exits alternate along each ray; uncertain: the \
         reference has a crossing there that f32 may decide either way):"
    );
    println!(
        "{:<10} {:<18} {:>6} {:>7} {:>7}  {:<36} {:>7} {:>8} {:>9}",
        "scene", "rays", "parts", "closed", "shells", "checked", "rays", "failures", "uncertain"
    );
    for s in scenes {
        let r = &s.reference;
        let mut lines = vec![("reference crossings".to_string(), r)];
        // The worst of the merged configurations, exact methods and epsilon
        // re-trace (reported, not failed) apart.
        for exact in [true, false] {
            let of: Vec<_> = s.merged.iter().filter(|m| m.2 == exact).collect();
            if let Some(worst) = of.iter().max_by_key(|m| (m.1.failures, m.1.uncertain)) {
                let kind = if exact { "exact" } else { "inexact" };
                lines.push((
                    format!("{} {kind} all-hit, worst: {}", of.len(), worst.0),
                    &worst.1,
                ));
            }
        }
        for (label, p) in &s.no_merge {
            lines.push((format!("{label} --no-merge"), p));
        }
        for (i, (what, p)) in lines.iter().enumerate() {
            let (parts, closed, shells) = if i == 0 {
                (
                    r.parts.to_string(),
                    r.closed_parts.to_string(),
                    r.closed_shells.to_string(),
                )
            } else {
                Default::default()
            };
            println!(
                "{:<10} {:<18} {:>6} {:>7} {:>7}  {:<36} {:>7} {:>8} {:>9}",
                if i == 0 { s.scene.as_str() } else { "" },
                if i == 0 { s.rays.as_str() } else { "" },
                parts,
                closed,
                shells,
                what,
                p.rays_checked,
                p.failures,
                p.uncertain
            );
        }
    }
}

/// One scene and backend against a peer engine.
#[derive(serde::Serialize)]
struct PeerRow {
    scene: String,
    rays: String,
    config: String,
    counts: CountComparison,
}

#[cfg(feature = "embree")]
type CountComparison = multihit::peer::embree::CountComparison;
/// Without Embree nothing is ever compared (`--peer` is refused first).
#[cfg(not(feature = "embree"))]
#[derive(serde::Serialize)]
struct CountComparison;
#[cfg(not(feature = "embree"))]
impl CountComparison {
    fn ok(&self) -> bool {
        true
    }
}

/// Embree's hits against each backend's all-hit gather, per ray by count.
#[cfg(feature = "embree")]
fn embree_counts(
    scene: &multihit::Scene,
    tracer: &multihit::Tracer,
    rays: &Rays,
    configs: &Configurations,
    reference: &ReferenceRun,
    oracle: &ParityOracle,
) -> Result<Vec<(String, CountComparison)>> {
    use multihit::peer::embree::{compare_counts, Embree};
    let theirs = Embree::new(scene)?.trace(rays);
    let mut out = Vec::new();
    for &backend in &configs.backends {
        let q = multihit::Query {
            backend,
            max_hits: MaxHits::All,
            capacity: configs.capacity,
            merge: configs.merge,
            ..multihit::Query::default()
        };
        let ours = tracer.trace(rays, &q)?;
        let c = compare_counts(rays, &ours, &theirs, oracle, &reference.crossings);
        out.push((q.label(), c));
    }
    Ok(out)
}

#[cfg(not(feature = "embree"))]
fn embree_counts(
    _: &multihit::Scene,
    _: &multihit::Tracer,
    _: &Rays,
    _: &Configurations,
    _: &ReferenceRun,
    _: &ParityOracle,
) -> Result<Vec<(String, CountComparison)>> {
    anyhow::bail!("built without the embree feature")
}

#[cfg(feature = "embree")]
fn print_peers(rows: &[PeerRow]) {
    println!();
    println!(
        "per-ray hit counts against Embree 3 (robust): equal, or a difference explained by \
         parity on closed shells and the reference (Embree crack / double) or by a crossing f32 \
         may decide either way; errors: multihit's (fail verify):"
    );
    println!(
        "{:<10} {:<18} {:<26} {:>7} {:>7} {:>6} {:>6} {:>7} {:>6} {:>6}",
        "scene", "rays", "config", "rays", "equal", "crack", "double", "f32-unc", "errors", "ovf"
    );
    for r in rows {
        let c = &r.counts;
        println!(
            "{:<10} {:<18} {:<26} {:>7} {:>7} {:>6} {:>6} {:>7} {:>6} {:>6}",
            r.scene,
            r.rays,
            r.config,
            c.rays,
            c.equal,
            c.embree_crack,
            c.embree_double,
            c.f32_uncertain,
            c.multihit_errors,
            c.overflowed
        );
        for (class, list) in [
            ("Embree crack", &c.crack_rays),
            ("Embree double", &c.double_rays),
            ("f32-uncertain", &c.uncertain_rays),
            ("multihit error", &c.error_rays),
        ] {
            if !list.is_empty() {
                println!("    {class}: rays {list:?}");
            }
        }
    }
}

#[cfg(not(feature = "embree"))]
fn print_peers(_: &[PeerRow]) {}

/// `verify --stress`: the stability report.
fn stress(a: &VerifyArgs, ctx: &std::sync::Arc<multihit::Context>) -> Result<ExitCode> {
    let names: Vec<String> = if a.scene.scenes.is_empty() {
        stress_names().iter().map(|s| s.to_string()).collect()
    } else {
        a.scene
            .scenes
            .iter()
            .map(|s| s.trim_start_matches("builtin:").to_string())
            .collect()
    };
    let backends = a.query.backends(BackendArg::All, ctx);
    let mut rows = Vec::new();
    let mut about = Vec::new();
    let pb = progress(names.len() as u64, "stress");
    for name in &names {
        let case = stress_case(name)?;
        pb.set_message(format!("{name} reference"));
        let tracer = a
            .query
            .tracer(ctx, &case.scene, BackendArg::All)
            .with_context(|| format!("uploading {name}"))?;
        let reference = ReferenceSample::new(&case.scene, &case.rays, usize::MAX);
        let queries = multihit::with_traversals(
            stress_queries(&backends, reference.max_crossings()),
            &a.query.traversals(TraversalArg::All, ctx),
        );
        rows.extend(
            run_case(&tracer, &case, &reference, &queries, |q| {
                pb.set_message(format!("{name} {}", q.label()))
            })
            .with_context(|| format!("stress scene {name}"))?,
        );
        about.push((name.clone(), case.about));
        pb.inc(1);
    }
    pb.finish_and_clear();
    print!("{}", tables::stability(&rows).to_text());
    println!();
    for (name, text) in &about {
        println!("{name}: {text}");
    }
    let invalid = report_validation(ctx);
    a.results.write(
        || serde_json::json!({ "device": ctx.info(), "stability": rows }),
        || {
            let mut csv = String::from(
                "scene,config,rays,exact_percent,missed,extra,out_of_order,overflowed_rays,parity_checked,parity_errors,must_be_exact\n",
            );
            for r in &rows {
                let a = &r.accuracy;
                csv += &format!(
                    "{},{},{},{},{},{},{},{},{},{},{}\n",
                    r.scene,
                    r.config,
                    r.rays,
                    a.exact_percent,
                    a.missed,
                    a.extra,
                    a.out_of_order,
                    r.overflowed_rays,
                    r.parity_checked,
                    r.parity_errors,
                    r.must_be_exact
                );
            }
            csv
        },
    )?;
    let owed: Vec<_> = rows.iter().filter(|r| r.must_be_exact).collect();
    let ok = owed.iter().filter(|r| r.ok()).count();
    println!(
        "stress: {ok}/{} exact configurations exact (parity included)",
        owed.len()
    );
    Ok(if ok == owed.len() && !invalid {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
