//! `multihit trace`: one configuration, hits written out.

use super::{load_scene, report_validation, write_file, DeviceArgs, QueryArgs, SceneArgs};
use anyhow::{bail, Result};
use clap::Args;
use multihit::HitList;
use std::fmt::Write as _;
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
    /// Where to write the hits: `.csv` (ray,rank,t,inst,geom,prim[,u,v]) or `.json`; `-` for CSV on stdout.
    #[arg(long, short, value_name = "FILE")]
    out: Option<PathBuf>,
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
    let (hits, times) = tracer.trace_frames(&rays, &query, 0, 1)?;
    let ms = times.first().map_or(0.0, |t| t.total_ms());
    eprintln!(
        "{} ({} triangles), {desc}, {}: {} rays, {} hits ({:.2}/ray), {} overflowed, {ms:.2} ms GPU",
        scene.name,
        scene.instance_triangle_count(),
        query.label(),
        hits.len(),
        hits.hits.len(),
        hits.hits.len() as f64 / hits.len().max(1) as f64,
        hits.overflowed_rays()
    );
    if let Some(p) = &a.out {
        let json = p
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let text = if json {
            to_json(&hits)?
        } else {
            to_csv(&hits, query.barycentrics)
        };
        if p.as_os_str() == "-" {
            print!("{text}");
        } else {
            write_file(p, &text)?;
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(if report_validation(&ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn to_csv(h: &HitList, bary: bool) -> String {
    let mut s = String::from(if bary {
        "ray,rank,t,inst,geom,prim,u,v\n"
    } else {
        "ray,rank,t,inst,geom,prim\n"
    });
    for i in 0..h.len() {
        for (k, x) in h.ray(i).iter().enumerate() {
            let _ = write!(s, "{i},{k},{:e},{},{},{}", x.t, x.inst, x.geom, x.prim);
            if bary {
                let _ = write!(s, ",{:e},{:e}", x.bary[0], x.bary[1]);
            }
            s.push('\n');
        }
    }
    s
}

fn to_json(h: &HitList) -> Result<String> {
    let rays: Vec<_> = (0..h.len())
        .map(|i| serde_json::json!({ "hits": h.ray(i), "stats": h.stats[i], "overflowed": h.overflowed(i) }))
        .collect();
    Ok(serde_json::to_string(
        &serde_json::json!({ "capacity": h.capacity, "rays": rays }),
    )?)
}
