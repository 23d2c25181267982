//! What a benchmark leaves for people and scripts: per-pixel heatmaps,
//! charts (plotters, with a bundled font so no system fonts are needed),
//! the text and Markdown tables, and the comparison of two runs.

pub mod charts;
pub mod heatmap;
pub mod tables;
pub mod xray;

use anyhow::Result;
use std::path::Path;

/// The font plotters draws with, registered once per process.
pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bundled DejaVu Sans is a valid TrueType font; failure here is a
        // build problem, and text then stays undrawn rather than panicking.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

pub(crate) fn draw_err(path: &Path, e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("cannot draw {}: {e}", path.display())
}

/// Writes an RGB buffer as PNG with the `image` crate, creating the folder.
pub(crate) fn save_png(path: &Path, buf: &[u8], (w, h): (u32, u32)) -> Result<()> {
    if let Some(d) = path.parent() {
        if !d.as_os_str().is_empty() {
            std::fs::create_dir_all(d).map_err(|e| draw_err(path, e))?;
        }
    }
    image::save_buffer(path, buf, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| draw_err(path, e))
}

/// `report.md`: how the run was made, the paper's tables, accuracy, the
/// full results, and links to the pictures.
pub fn markdown(doc: &crate::bench::BenchDoc) -> String {
    use std::fmt::Write as _;
    let d = &doc.device;
    let mut s = String::from("# multihit benchmark\n\n");
    let _ = writeln!(
        s,
        "- device: {} ({}; {} {}), Vulkan {}, subgroup size {}",
        d.name, d.device_type, d.driver_name, d.driver_info, d.api_version, d.subgroup_size
    );
    let _ = writeln!(
        s,
        "- sort SIMD utilisation measured by subgroup ballots in: {}{}",
        if d.ballot_compute {
            "compute (ray-query gather, post-pass sort)"
        } else {
            "no compute stage"
        },
        if d.ballot_any_hit {
            ", any-hit (pipeline's progressive sort)"
        } else {
            "; not in any-hit on this device, so the pipeline's progressive sort has no SIMD figure"
        }
    );
    let _ = writeln!(
        s,
        "- profile: {}; rays: {}; {} warm-up + {} timed frames (configurations slower than {} ms per frame: one frame)",
        doc.profile.map_or("custom".into(), |p| format!("{p:?}").to_lowercase()),
        match (&doc.rays_file, doc.resolution) {
            (Some(f), _) => f.clone(),
            (None, Some((w, h))) => format!("camera {w}x{h}, one ray per pixel"),
            _ => "-".into(),
        },
        doc.protocol.warmup,
        doc.protocol.frames,
        doc.protocol.slow_ms
    );
    let _ = writeln!(s, "- timed: {}", crate::bench::TIMED);
    match doc.reference_rays {
        Some(n) => {
            let _ = writeln!(
                s,
                "- accuracy: against the f64 CPU reference on up to {n} rays per scene (an even sample of larger traces)"
            );
        }
        None => s += "- accuracy: not checked (--no-check)\n",
    }
    let _ = writeln!(s, "- run took {:.0} s", doc.seconds);
    let mut scenes: Vec<&str> = Vec::new();
    for r in &doc.rows {
        if !scenes.contains(&r.scene.as_str()) {
            scenes.push(&r.scene);
        }
    }
    s += "\n## Pictures\n\n";
    for sc in &scenes {
        let _ = write!(s, "- **{sc}**:");
        for f in doc.charts.iter().chain(&doc.heatmaps) {
            let stem = std::path::Path::new(f)
                .file_stem()
                .and_then(|x| x.to_str())
                .unwrap_or("");
            if stem.starts_with(&format!("{sc}-")) {
                let _ = write!(s, " [{}]({f})", &stem[sc.len() + 1..]);
            }
        }
        s.push('\n');
    }
    if let Some(first) = scenes.first() {
        for f in doc.charts.iter().chain(&doc.heatmaps) {
            if f.contains(&format!("/{first}-accuracy")) || f.contains(&format!("/{first}-simd")) {
                let _ = writeln!(s, "\n![{f}]({f})");
            }
        }
    }
    s += "\n## The paper's comparisons\n";
    for t in tables::paper(&doc.rows) {
        s += &t.to_markdown();
    }
    let side = tables::backends(&doc.rows);
    if side.header.len() > 5 {
        s += "\n## Backends\n";
        s += &side.to_markdown();
    }
    s += "\n## Hit memory\n";
    s += &tables::memory(&doc.rows).to_markdown();
    if !doc.end_to_end.is_empty() {
        s += "\n## End to end\n\nWhat a user waits for: an all-hit call's wall clock next to its GPU time, and its peak memory, in a fresh `multihit trace` process and on a warm `Tracer`.\n";
        s += &tables::end_to_end(&doc.end_to_end).to_markdown();
    }
    if !doc.peer.is_empty() {
        s += "\n## Against Embree\n\nThe compute backend against Embree 3 on the same rays and CPU (`--peer embree`).\n";
        s += &tables::peer(&doc.peer).to_markdown();
    }
    if !doc.builds.is_empty() {
        s += "\n## Acceleration structure builds\n\nThe same scene built with its triangles, BLAS geometries and TLAS instances in file order or a spatial order (`--order`), one BLAS per mesh or single-use meshes merged (`--blas`), and pre-sorted on the host (`presorted`: built in its new file order). Hits are the same every way (ids are mapped back to the caller's).\n";
        s += &tables::builds(&doc.builds).to_markdown();
    }
    s += "\n## Speed against accuracy\n";
    s += &tables::accuracy(&doc.rows).to_markdown();
    if !doc.stability.is_empty() {
        s += "\n## Stability on the stress scenes\n";
        s += &tables::stability(&doc.stability).to_markdown();
        s += "\nWhat each stress scene expects: see the README (Stress scenes and the stability report).\n";
    }
    s += "\n## Ratios\n\n```text";
    s += &crate::bench::summaries(&doc.rows);
    s += "```\n\n## All results\n";
    s += &tables::results(&doc.rows).to_markdown();
    s
}
