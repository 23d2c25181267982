//! `multihit render`: one heatmap of one trace, without a benchmark.

use super::{load_scene, report_validation, DeviceArgs, QueryArgs, SceneArgs};
use crate::report::heatmap::{self, Metric};
use anyhow::{bail, Context as _, Result};
use clap::{Args, ValueEnum};
use multihit::{Backend, SortMode};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum ImageArg {
    /// Hits returned per pixel.
    Hits,
    /// Record moves by the sort per pixel.
    Swaps,
    /// The sort's SIMD utilisation (active lanes / subgroup size) per pixel.
    Simd,
    /// Distance to the first hit.
    Depth,
}

#[derive(Args)]
pub struct RenderArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    query: QueryArgs,
    #[command(flatten)]
    device: DeviceArgs,
    /// What each pixel shows.
    #[arg(long, value_enum, default_value = "hits")]
    image: ImageArg,
    /// The PNG to write.
    #[arg(short = 'o', long = "out", default_value = "render.png")]
    out: PathBuf,
}

pub fn run(a: RenderArgs) -> Result<ExitCode> {
    let specs = a.scene.scene_list(&["builtin:shells"]);
    if specs.len() != 1 {
        bail!("render draws one scene: give one --scene");
    }
    if a.scene.rays.is_some() {
        bail!("render draws camera rays: give --res, not --rays");
    }
    let metric = match a.image {
        ImageArg::Hits => Metric::Hits,
        ImageArg::Swaps => Metric::Swaps,
        ImageArg::Simd => Metric::Simd,
        ImageArg::Depth => Metric::Depth,
    };
    let ctx = a.device.context(false)?;
    let mut q = a.query.single()?;
    if metric == Metric::Simd {
        let info = ctx.info();
        let ballots = match q.backend {
            Backend::Pipeline if q.sort == SortMode::Progressive => info.ballot_any_hit,
            Backend::Wgsl if q.sort == SortMode::Progressive => false,
            _ => info.ballot_compute,
        };
        if !ballots {
            if a.query.backend.is_none() && info.ray_query && info.ballot_compute {
                eprintln!(
                    "note: {} has no subgroup ballots in any-hit shaders; drawing the ray-query backend's sort",
                    info.name
                );
                q.backend = Backend::RayQuery;
            } else {
                bail!(
                    "{} cannot measure this sort's SIMD utilisation (no subgroup ballots in its stage); \
                     try --backend query or --sort post",
                    info.name
                );
            }
        }
        if q.sort == SortMode::None {
            bail!("--image simd needs a sort: --sort progressive or post");
        }
    }
    let scene = load_scene(&specs[0])?;
    let (rays, what) = a.scene.rays_for(&scene)?;
    let q = multihit::Query {
        traversal: multihit::Tracer::traversal_for_scene(&ctx, &scene, &rays, &q)?,
        ..q
    };
    let tracer = a
        .query
        .single_tracer(&ctx, &scene, super::BackendArg::Pipeline, &q)
        .with_context(|| format!("uploading {}", specs[0]))?;
    let hits = tracer.trace(&rays, &q)?;
    let title = format!("{}: {} ({what})", scene.name, metric.name());
    heatmap::draw_traces(&a.out, &title, metric, rays.image, &[(&q.label(), &hits)])?;
    println!("wrote {} ({} {})", a.out.display(), scene.name, q.label());
    Ok(if report_validation(&ctx) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
