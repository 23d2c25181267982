//! Command-line front end: argument parsing shared by every subcommand, and
//! dispatch. Library work lives in the crate; this only parses and prints.

mod args;
mod bench;
mod info;
mod render;
mod solid;
pub(crate) mod timings;
mod trace;
mod verify;

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};
use multihit::Context;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "multihit",
    version,
    about = "The N closest ray/triangle hits of every ray, in ray order, on Vulkan ray tracing",
    long_about = "Gathers the N closest ray/triangle intersections of every ray (N = 1 .. all) \
through the Vulkan driver's own BVH and any-hit shaders, checks them against an exact CPU \
reference and measures them (Amstutz et al., JCGT 2015).\n\n\
Scenes are `builtin:NAME` (shells, sheets, soup, grid, m35, ktank, truck, tank_car, havoc; stress scenes \
stress-edges, stress-coplanar, stress-layers, stress-grazing, stress-deep, stress-far, stress-far-1e3, \
stress-degenerate) or a \
.glb/.gltf path. Environment: MULTIHIT_DEVICE picks a device by index or name substring; \
MULTIHIT_VALIDATION=1 enables the Khronos validation layer; VK_DRIVER_FILES selects the driver \
(e.g. /usr/share/vulkan/icd.d/lvp_icd.json for lavapipe)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the device, its driver, ray tracing support and the limits that matter.
    Info(info::InfoArgs),
    /// Trace and compare every configuration with the CPU reference, hit by hit.
    Verify(verify::VerifyArgs),
    /// Trace one configuration and write the hits (CSV or JSON).
    Trace(trace::TraceArgs),
    /// The benchmark: every scene and configuration, timed with GPU timestamps and checked
    /// against the CPU reference; writes results.json/csv, report.md, charts and heatmaps.
    Bench(bench::BenchArgs),
    /// Draw one per-pixel heatmap (hits, swaps, sort SIMD utilisation, depth) of one trace.
    Render(render::RenderArgs),
    /// Radiograph: per pixel of a parallel beam, the path length through material (or the
    /// absorbed fraction with per-part attenuation); 16-bit PNG and a false-colour copy.
    Xray(solid::XrayArgs),
    /// The parts along one line (or a ray file's lines), in order: entry, exit, thickness,
    /// obliquity, node and mesh names (as BRL-CAD's rtshot).
    Shotline(solid::ShotlineArgs),
    /// Classify points as inside or outside the scene's closed parts by crossing parity along
    /// several directions (majority vote); points where the directions disagree are reported.
    Inside(solid::InsideArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => info::run(a),
        Command::Verify(a) => verify::run(a),
        Command::Trace(a) => trace::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Render(a) => render::run(a),
        Command::Xray(a) => solid::run_xray(a),
        Command::Shotline(a) => solid::run_shotline(a),
        Command::Inside(a) => solid::run_inside(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

pub use args::*;

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// Prints validation messages; true when there were any.
pub fn report_validation(ctx: &Context) -> bool {
    let msgs = ctx.take_validation_messages();
    for m in &msgs {
        eprintln!("validation: {m}");
    }
    !msgs.is_empty()
}

/// Writes `text` to `path`, creating its folder.
pub fn write_file(path: &std::path::Path, text: &str) -> Result<()> {
    if let Some(d) = path.parent() {
        if !d.as_os_str().is_empty() {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
