//! Per-pixel heatmaps of per-ray statistics (the paper's Figure 1): one or
//! more panels side by side on one colour scale, with a colour bar.

use super::{draw_err, register_font, save_png};
use anyhow::Result;
use multihit::hits::HitList;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use std::path::Path;

/// What a heatmap shows per ray.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Hits returned.
    Hits,
    /// Record moves by the sort.
    Swaps,
    /// The sort's SIMD utilisation (active lanes / subgroup size).
    Simd,
    /// Distance to the first hit.
    Depth,
}

impl Metric {
    pub fn name(self) -> &'static str {
        match self {
            Self::Hits => "hits per ray",
            Self::Swaps => "swaps per ray",
            Self::Simd => "sort SIMD utilisation",
            Self::Depth => "first-hit distance",
        }
    }

    pub fn file_stem(self) -> &'static str {
        match self {
            Self::Hits => "hits",
            Self::Swaps => "swaps",
            Self::Simd => "simd",
            Self::Depth => "depth",
        }
    }

    /// Per-ray values; NaN where a ray has none (no sort steps, no hit).
    pub fn values(self, hits: &HitList) -> Vec<f64> {
        (0..hits.len())
            .map(|i| {
                let s = &hits.stats[i];
                match self {
                    Self::Hits => s.count as f64,
                    Self::Swaps => s.swaps as f64,
                    Self::Simd => s.simd.utilisation().unwrap_or(f64::NAN),
                    Self::Depth => hits
                        .ray(i)
                        .iter()
                        .map(|h| h.t as f64)
                        .reduce(f64::min)
                        .unwrap_or(f64::NAN),
                }
            })
            .collect()
    }

    /// A fixed scale where the metric has one (utilisation is a share).
    fn range(self) -> Option<(f64, f64)> {
        (self == Self::Simd).then_some((0.0, 1.0))
    }
}

/// One image of a heatmap figure.
pub struct Panel {
    pub title: String,
    /// Row-major, `width * height` values; NaN draws grey.
    pub values: Vec<f64>,
}

/// Draws `panels` (each `image` = (width, height) pixels) side by side on
/// one colour scale, with `title` above and a colour bar labelled `metric`.
pub fn draw(
    path: &Path,
    title: &str,
    metric: Metric,
    image: (u32, u32),
    panels: &[Panel],
) -> Result<()> {
    draw_values(path, title, image, panels, metric.range())
}

/// As [`draw`], for any values: `range` fixes the colour scale, else it
/// runs from 0 to the largest finite value.
pub fn draw_values(
    path: &Path,
    title: &str,
    image: (u32, u32),
    panels: &[Panel],
    range: Option<(f64, f64)>,
) -> Result<()> {
    let (w, h) = image;
    if panels.is_empty() || w == 0 || h == 0 {
        return Err(draw_err(path, "nothing to draw"));
    }
    for p in panels {
        if p.values.len() != (w as usize) * (h as usize) {
            return Err(draw_err(
                path,
                format!("{} values for a {w}x{h} image", p.values.len()),
            ));
        }
    }
    register_font();
    // Small traces are scaled up so a pixel stays visible.
    let scale = (320 / w.max(h)).clamp(1, 8);
    let (pw, ph) = (w * scale, h * scale);
    let gap = 16u32;
    let bar = 100u32;
    let top = 56u32;
    let size = (
        gap + panels.len() as u32 * (pw + gap) + bar,
        top + ph + gap + 8,
    );
    let (lo, hi) = range.unwrap_or_else(|| {
        let max = panels
            .iter()
            .flat_map(|p| p.values.iter().copied())
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        (0.0, if max > 0.0 { max } else { 1.0 })
    });
    let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        let e = |e| draw_err(path, e);
        root.draw_text(
            title,
            &("sans-serif", 18).into_font().color(&BLACK),
            (gap as i32, 8),
        )
        .map_err(e)?;
        for (k, p) in panels.iter().enumerate() {
            let x0 = (gap + k as u32 * (pw + gap)) as i32;
            root.draw_text(
                &p.title,
                &("sans-serif", 14).into_font().color(&BLACK),
                (x0, 34),
            )
            .map_err(e)?;
        }
        // Colour bar: a gradient with the value axis on its right.
        let bx = (gap + panels.len() as u32 * (pw + gap)) as i32;
        let area = root.margin(top as i32, (gap + 8) as i32, bx, 0);
        let mut chart = ChartBuilder::on(&area)
            .y_label_area_size(0)
            .right_y_label_area_size(56)
            .build_cartesian_2d(0.0..1.0, lo..hi)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_y_mesh()
            .disable_x_axis()
            .y_labels(6)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        let steps = 64;
        chart
            .draw_series((0..steps).map(|i| {
                let a = lo + (hi - lo) * i as f64 / steps as f64;
                let b = lo + (hi - lo) * (i + 1) as f64 / steps as f64;
                Rectangle::new([(0.0, a), (0.25, b)], colour(a, lo, hi).filled())
            }))
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    // The images themselves, straight into the buffer (a million-pixel
    // trace would be a million plotters rectangles).
    let stride = size.0 as usize * 3;
    for (k, p) in panels.iter().enumerate() {
        let x0 = (gap + k as u32 * (pw + gap)) as usize;
        for py in 0..ph as usize {
            let y = py / scale as usize;
            for px in 0..pw as usize {
                let v = p.values[y * w as usize + px / scale as usize];
                let c = colour(v, lo, hi);
                let o = (top as usize + py) * stride + (x0 + px) * 3;
                buf[o..o + 3].copy_from_slice(&[c.0, c.1, c.2]);
            }
        }
    }
    save_png(path, &buf, size)
}

fn colour(v: f64, lo: f64, hi: f64) -> RGBColor {
    if !v.is_finite() {
        return RGBColor(200, 200, 200);
    }
    ViridisRGB.get_color_normalized(v.clamp(lo, hi) as f32, lo as f32, hi as f32)
}

/// The heatmap of one metric for traces of a camera image.
pub fn draw_traces(
    path: &Path,
    title: &str,
    metric: Metric,
    image: Option<(u32, u32)>,
    traces: &[(&str, &HitList)],
) -> Result<()> {
    let image = image.ok_or_else(|| {
        super::draw_err(path, "heatmaps need camera rays (an image), not a ray file")
    })?;
    let panels: Vec<Panel> = traces
        .iter()
        .map(|(name, hits)| Panel {
            title: name.to_string(),
            values: metric.values(hits),
        })
        .collect();
    draw(path, title, metric, image, &panels)
}
