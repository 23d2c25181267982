//! Charts of one scene's benchmark rows: Mhits/s per configuration (bars)
//! and speed against accuracy (x: Mhits/s, log scale; y: % of checked rays
//! whose hit list equals the CPU reference).

use super::{draw_err, register_font, save_png};
use crate::bench::BenchRow;
use anyhow::Result;
use multihit::query::{MaxHits, Method, Query};
use plotters::prelude::*;
use std::path::Path;

/// The family a configuration belongs to in the charts' colours.
pub fn family(q: &Query) -> &'static str {
    match q.method {
        Method::FirstHit => "first-hit",
        Method::Cull => "node culling",
        Method::NextHit => "exact next-hit",
        Method::EpsRetrace => "eps re-trace",
        Method::Gather if q.max_hits == MaxHits::All && q.capacity < Query::default().capacity => {
            "capped buffer"
        }
        Method::Gather => match q.max_hits {
            MaxHits::All => "gather all",
            MaxHits::N(_) => "keep-N",
        },
    }
}

const FAMILIES: [(&str, RGBColor); 7] = [
    ("first-hit", RGBColor(90, 90, 90)),
    ("gather all", RGBColor(31, 119, 180)),
    ("keep-N", RGBColor(44, 160, 44)),
    ("node culling", RGBColor(148, 103, 189)),
    ("exact next-hit", RGBColor(255, 127, 14)),
    ("eps re-trace", RGBColor(214, 39, 40)),
    ("capped buffer", RGBColor(140, 86, 75)),
];

fn family_colour(name: &str) -> RGBColor {
    FAMILIES.iter().find(|f| f.0 == name).map_or(BLACK, |f| f.1)
}

/// Horizontal bars of Mhits/s, one per row, in the rows' order.
pub fn mhits_bars(path: &Path, scene: &str, rows: &[&BenchRow]) -> Result<()> {
    if rows.is_empty() {
        return Err(draw_err(path, "no rows"));
    }
    register_font();
    let n = rows.len();
    let size = (900u32, 80 + 16 * n as u32);
    let max = rows.iter().map(|r| r.mhits_per_s).fold(0.0, f64::max);
    let xmax = if max > 0.0 { max * 1.1 } else { 1.0 };
    let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let e = |e| draw_err(path, e);
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{scene}: returned hits per second (GPU timestamps)"),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(250)
            .build_cartesian_2d(0.0..xmax, (0..n).into_segmented())
            .map_err(e)?;
        // Row i of the table is drawn at segment n - 1 - i, so the first
        // row is on top.
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(n)
            .y_label_formatter(&|y| match y {
                SegmentValue::CenterOf(k) if *k < n => rows[n - 1 - k].config.clone(),
                _ => String::new(),
            })
            .x_desc("Mhits/s")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(rows.iter().enumerate().map(|(i, r)| {
                let k = n - 1 - i;
                let c = family_colour(family(&r.query));
                let mut bar = Rectangle::new(
                    [
                        (0.0, SegmentValue::Exact(k)),
                        (r.mhits_per_s, SegmentValue::Exact(k + 1)),
                    ],
                    c.filled(),
                );
                bar.set_margin(2, 2, 0, 0);
                bar
            }))
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    save_png(path, &buf, size)
}

/// Speed against accuracy: one point per checked row, coloured by family,
/// inexact points labelled.
pub fn speed_accuracy(path: &Path, scene: &str, rows: &[&BenchRow]) -> Result<()> {
    let pts: Vec<(&BenchRow, f64, f64)> = rows
        .iter()
        .filter_map(|r| r.exact_percent().map(|a| (*r, r.mhits_per_s, a)))
        .collect();
    if pts.is_empty() {
        return Err(draw_err(path, "no row was checked against the reference"));
    }
    register_font();
    let size = (960u32, 640u32);
    let positive = pts.iter().map(|p| p.1).filter(|&x| x > 0.0);
    let xmin = positive.clone().fold(f64::INFINITY, f64::min);
    let xmax = positive.fold(0.0, f64::max);
    let (xmin, xmax) = if xmin.is_finite() && xmax > 0.0 {
        (xmin / 2.0, xmax * 2.0)
    } else {
        (1e-3, 1.0)
    };
    let ymin = pts.iter().map(|p| p.2).fold(100.0, f64::min);
    let ymin = (ymin - 5.0).clamp(0.0, 95.0).floor();
    let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let e = |e| draw_err(path, e);
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{scene}: speed against accuracy"),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d((xmin..xmax).log_scale(), ymin..101.0)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("Mhits/s (log scale)")
            .y_desc("% of rays exactly equal to the CPU reference")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        for (name, colour) in FAMILIES {
            let mine: Vec<_> = pts
                .iter()
                .filter(|p| family(&p.0.query) == name)
                .map(|p| (p.1.max(xmin), p.2))
                .collect();
            if mine.is_empty() {
                continue;
            }
            let style = colour.filled();
            chart
                .draw_series(mine.iter().map(|&c| Circle::new(c, 5, style)))
                .map_err(e)?
                .label(name)
                .legend(move |(x, y)| Circle::new((x + 6, y), 5, colour.filled()));
        }
        // Labels for the points that are not exact, so the sweep reads.
        chart
            .draw_series(pts.iter().filter(|p| p.2 < 99.995).map(|p| {
                let text = match (p.0.query.method, p.0.retrace_eps_rel) {
                    (Method::EpsRetrace, Some(rel)) => format!("eps {rel:.0e} d"),
                    (Method::EpsRetrace, None) => "eps default".into(),
                    _ => short(&p.0.query, &p.0.config),
                };
                Text::new(
                    text,
                    (p.1.max(xmin), p.2),
                    ("sans-serif", 11).into_font().color(&BLACK),
                )
            }))
            .map_err(e)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    save_png(path, &buf, size)
}

fn short(q: &Query, config: &str) -> String {
    if q.max_hits == MaxHits::All && q.capacity < Query::default().capacity {
        format!("cap {}", q.capacity)
    } else {
        config.to_string()
    }
}
