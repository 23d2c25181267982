//! X-ray images as files: a 16-bit grayscale PNG and a false-colour PNG
//! with a scale bar, from `multihit::solid::xray::Xray`'s values.

use super::heatmap;
use anyhow::{Context as _, Result};
use multihit::solid::xray::Xray;
use std::path::Path;

/// A 16-bit grayscale PNG: 0 = nothing in the way, 65535 = the largest
/// path length (or full absorption); the scale is returned.
pub fn write_png16(x: &Xray, path: &Path) -> Result<f64> {
    let (_, v, max) = x.values();
    let scale = if max > 0.0 { max } else { 1.0 };
    let data: Vec<u16> = v
        .iter()
        .map(|x| ((x / scale).clamp(0.0, 1.0) * 65535.0).round() as u16)
        .collect();
    let img =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(x.image.0, x.image.1, data)
            .context("one value per pixel")?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(scale)
}

/// A false-colour PNG with a scale bar.
pub fn write_false_colour(x: &Xray, path: &Path, title: &str) -> Result<()> {
    let (what, values, max) = x.values();
    heatmap::draw_values(
        path,
        &format!("{title}: {what}"),
        x.image,
        &[heatmap::Panel {
            title: String::new(),
            values,
        }],
        Some((0.0, if max > 0.0 { max } else { 1.0 })),
    )
}
