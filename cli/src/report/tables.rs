//! The benchmark's tables, as fixed-width text for the terminal and as
//! Markdown for report.md: the full results, the paper's comparisons
//! (Figure 4, Table 1, Figures 6-8), accuracy, and two runs side by side.

use crate::bench::BenchRow;
use multihit::query::{Method, SortMode};

/// A table of strings; the first column is left-aligned, the rest right.
#[derive(Debug, Clone, Default)]
pub struct Table {
    pub title: String,
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    fn new(title: &str, header: &[&str]) -> Self {
        Self {
            title: title.to_string(),
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    pub fn to_text(&self) -> String {
        let widths: Vec<usize> = (0..self.header.len())
            .map(|c| {
                self.rows
                    .iter()
                    .map(|r| r[c].len())
                    .chain([self.header[c].len()])
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let line = |cells: &[String]| {
            let mut s = String::new();
            for (c, cell) in cells.iter().enumerate() {
                if c == 0 || matches!(self.header[c].as_str(), "config" | "backend") {
                    s += &format!("{cell:<w$} ", w = widths[c]);
                } else {
                    s += &format!("{cell:>w$} ", w = widths[c]);
                }
            }
            s.trim_end().to_string() + "\n"
        };
        let mut s = format!("\n{}\n", self.title);
        s += &line(&self.header);
        for r in &self.rows {
            s += &line(r);
        }
        s
    }

    pub fn to_markdown(&self) -> String {
        let mut s = format!("\n### {}\n\n", self.title);
        s += &format!("| {} |\n", self.header.join(" | "));
        s += &format!(
            "|{}\n",
            self.header
                .iter()
                .enumerate()
                .map(|(i, _)| if i == 0 { ":---|" } else { "---:|" })
                .collect::<String>()
        );
        for r in &self.rows {
            s += &format!("| {} |\n", r.join(" | "));
        }
        s
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

/// Every row: times, rates, counts, the sort's figures and accuracy.
pub fn results(rows: &[BenchRow]) -> Table {
    let mut t = Table::new(
        "Results (GPU timestamps: median of the timed frames; total = trace + probe + sort)",
        &[
            "scene",
            "config",
            "trace ms",
            "probe ms",
            "sort ms",
            "total ms",
            "spread",
            "readback ms",
            "Mrays/s",
            "Mhits/s",
            "hits/ray",
            "max",
            "ovfl",
            "swaps/ray",
            "SIMD",
            "hit MiB",
            "B/hit",
            "exact %",
        ],
    );
    for r in rows {
        t.rows.push(vec![
            r.scene.clone(),
            r.config.clone(),
            format!("{:.2}", r.trace_ms.median),
            if r.query.method == Method::Cull {
                format!("{:.2}", r.probe_ms.median)
            } else {
                "-".into()
            },
            format!("{:.2}", r.sort_ms.median),
            format!("{:.2}", r.total_ms.median),
            format!("{:.2}-{:.2}", r.total_ms.min, r.total_ms.max),
            format!("{:.2}", r.readback_ms),
            format!("{:.3}", r.mrays_per_s),
            format!("{:.3}", r.mhits_per_s),
            format!("{:.2}", r.hits_per_ray),
            r.max_hits_per_ray.to_string(),
            r.overflowed_rays.to_string(),
            format!("{:.2}", r.swaps_per_ray),
            opt(r.sort_simd, 3),
            format!("{:.2}", r.hit_bytes as f64 / (1u64 << 20) as f64),
            if r.hits > 0 {
                format!("{:.0}", r.bytes_per_hit)
            } else {
                "-".into()
            },
            opt(r.exact_percent(), 2),
        ]);
    }
    t
}

fn scenes(rows: &[BenchRow]) -> Vec<&str> {
    let mut v: Vec<&str> = Vec::new();
    for r in rows {
        if !v.contains(&r.scene.as_str()) {
            v.push(&r.scene);
        }
    }
    v
}

fn find<'a>(rows: &'a [BenchRow], scene: &str, config: &str) -> Option<&'a BenchRow> {
    rows.iter().find(|r| r.scene == scene && r.config == config)
}

/// The paper's comparisons, per scene.
pub fn paper(rows: &[BenchRow]) -> Vec<Table> {
    let mut fig4 = Table::new(
        "First hit vs unsorted all-hit (paper Figure 4)",
        &[
            "scene",
            "first-hit Mrays/s",
            "all-hit Mrays/s",
            "all-hit Mhits/s",
            "hits/ray",
            "first/all time",
        ],
    );
    let mut tab1 = Table::new(
        "Progressive vs post-pass sort, all hits, AoS (paper Table 1)",
        &[
            "scene",
            "backend",
            "prog ms",
            "post ms",
            "post sort ms",
            "prog swaps/ray",
            "post swaps/ray",
            "prog SIMD",
            "post SIMD",
        ],
    );
    let layouts = [
        "aos/progressive/all",
        "aos/post/all",
        "soa/progressive/all",
        "soa/post/all",
        "aos/progressive/N=4",
        "aos/post/N=4",
        "soa/progressive/N=4",
        "soa/post/N=4",
    ];
    let mut head = vec!["scene", "backend"];
    head.extend(layouts);
    let mut fig6 = Table::new("Mhits/s per layout and sort (paper Figures 6-8)", &head);
    for sc in scenes(rows) {
        if let (Some(f), Some(a)) = (
            find(rows, sc, "first-hit"),
            find(rows, sc, "aos/unsorted/all"),
        ) {
            fig4.rows.push(vec![
                sc.into(),
                format!("{:.3}", f.mrays_per_s),
                format!("{:.3}", a.mrays_per_s),
                format!("{:.3}", a.mhits_per_s),
                format!("{:.2}", a.hits_per_ray),
                format!("{:.2}", f.total_ms.median / a.total_ms.median.max(1e-9)),
            ]);
        }
        for (backend, prefix) in [("pipeline", ""), ("ray query", "rq/"), ("wgsl", "wgsl/")] {
            let p = find(rows, sc, &format!("{prefix}aos/progressive/all"));
            let q = find(rows, sc, &format!("{prefix}aos/post/all"));
            if let (Some(p), Some(q)) = (p, q) {
                tab1.rows.push(vec![
                    sc.into(),
                    backend.into(),
                    format!("{:.2}", p.total_ms.median),
                    format!("{:.2}", q.total_ms.median),
                    format!("{:.2}", q.sort_ms.median),
                    format!("{:.2}", p.swaps_per_ray),
                    format!("{:.2}", q.swaps_per_ray),
                    opt(p.sort_simd, 3),
                    opt(q.sort_simd, 3),
                ]);
            }
        }
        for (backend, prefix) in [("pipeline", ""), ("ray query", "rq/"), ("wgsl", "wgsl/")] {
            let cells: Vec<String> = layouts
                .iter()
                .map(|c| {
                    opt(
                        find(rows, sc, &format!("{prefix}{c}")).map(|r| r.mhits_per_s),
                        3,
                    )
                })
                .collect();
            if cells.iter().any(|c| c != "-") {
                let mut row = vec![sc.to_string(), backend.to_string()];
                row.extend(cells);
                fig6.rows.push(row);
            }
        }
    }
    vec![fig4, tab1, fig6]
}

/// Fixed-capacity against exact-size output: hit memory and time (the
/// exact rows' time includes the count pass and the scan).
pub fn memory(rows: &[BenchRow]) -> Table {
    let mut t = Table::new(
        "Hit memory: fixed capacity (128 slots or N per ray) vs exact size (count + GPU scan)",
        &[
            "scene",
            "config",
            "fixed MiB",
            "exact MiB",
            "fixed/exact",
            "B/hit exact",
            "fixed ms",
            "exact ms",
            "count ms",
            "exact/fixed time",
        ],
    );
    let mib = |b: u64| format!("{:.3}", b as f64 / (1u64 << 20) as f64);
    for e in rows
        .iter()
        .filter(|r| r.query.output == multihit::query::Output::Exact)
    {
        let fixed_q = multihit::query::Query {
            output: multihit::query::Output::Fixed,
            ..e.query.clone()
        };
        let Some(f) = rows
            .iter()
            .find(|r| r.scene == e.scene && r.query == fixed_q)
        else {
            continue;
        };
        t.rows.push(vec![
            e.scene.clone(),
            f.config.clone(),
            mib(f.hit_bytes),
            mib(e.hit_bytes),
            format!("{:.1}x", f.hit_bytes as f64 / e.hit_bytes.max(1) as f64),
            if e.hits > 0 {
                format!("{:.1}", e.bytes_per_hit)
            } else {
                "-".into()
            },
            format!("{:.2}", f.total_ms.median),
            format!("{:.2}", e.total_ms.median),
            format!("{:.2}", e.count_ms.median),
            format!("{:.2}", e.total_ms.median / f.total_ms.median.max(1e-9)),
        ]);
    }
    t
}

/// Speed against accuracy: every checked row that is not exact, and the
/// fastest exact row of each N, per scene.
pub fn accuracy(rows: &[BenchRow]) -> Table {
    let mut t = Table::new(
        "Speed against accuracy (inexact settings, and the fastest exact configuration per N)",
        &[
            "scene", "config", "Mhits/s", "exact %", "missed", "extra", "order", "parity",
            "checked",
        ],
    );
    for sc in scenes(rows) {
        let mine: Vec<&BenchRow> = rows
            .iter()
            .filter(|r| r.scene == sc && r.accuracy.is_some())
            .collect();
        let mut best: Vec<&BenchRow> = Vec::new();
        for r in &mine {
            let a = r.accuracy.unwrap();
            if a.exact_percent < 100.0 {
                best.push(r);
                continue;
            }
            if r.query.method.is_exact() {
                match best.iter_mut().find(|b| {
                    b.query.max_hits == r.query.max_hits && b.exact_percent() == Some(100.0)
                }) {
                    Some(b) if b.mhits_per_s < r.mhits_per_s => *b = r,
                    Some(_) => {}
                    None => best.push(r),
                }
            }
        }
        for r in best {
            let a = r.accuracy.unwrap();
            t.rows.push(vec![
                sc.into(),
                r.config.clone(),
                format!("{:.3}", r.mhits_per_s),
                format!("{:.2}", a.exact_percent),
                a.missed.to_string(),
                a.extra.to_string(),
                a.out_of_order.to_string(),
                parity_cell(&a),
                a.checked_rays.to_string(),
            ]);
        }
    }
    t
}

/// Two runs side by side: the time ratio per configuration both have.
pub fn compare(a: &[BenchRow], b: &[BenchRow], a_name: &str, b_name: &str) -> Table {
    let mut t = Table::new(
        &format!("{b_name} against {a_name} (time ratio > 1: B is faster)"),
        &[
            "scene",
            "config",
            "A total ms",
            "B total ms",
            "A/B time",
            "A Mhits/s",
            "B Mhits/s",
            "A exact %",
            "B exact %",
        ],
    );
    for ra in a {
        if let Some(rb) = find(b, &ra.scene, &ra.config) {
            t.rows.push(vec![
                ra.scene.clone(),
                ra.config.clone(),
                format!("{:.2}", ra.total_ms.median),
                format!("{:.2}", rb.total_ms.median),
                if rb.total_ms.median > 0.0 {
                    format!("{:.2}x", ra.total_ms.median / rb.total_ms.median)
                } else {
                    "-".into()
                },
                format!("{:.3}", ra.mhits_per_s),
                format!("{:.3}", rb.mhits_per_s),
                opt(ra.exact_percent(), 2),
                opt(rb.exact_percent(), 2),
            ]);
        }
    }
    t
}

/// Whether a row is one of the sort comparisons' rows (for heatmaps).
/// Parity failures / rays checked (+ uncertain), or "-" where none was
/// checked (N-limited queries).
fn parity_cell(a: &multihit::verify::Accuracy) -> String {
    if a.parity_checked == 0 {
        return "-".into();
    }
    let mut s = format!("{}/{}", a.parity_failures, a.parity_checked);
    if a.parity_uncertain > 0 {
        s += &format!(" (+{} unc.)", a.parity_uncertain);
    }
    s
}

/// The stability report: one row per stress scene and method.
pub fn stability(rows: &[multihit::verify::stress::StabilityRow]) -> Table {
    let mut t = Table::new(
        "Stability on the stress scenes (exact methods must be exact; eps re-trace and capped buffers are reported)",
        &[
            "scene", "config", "rays", "exact %", "missed", "extra", "order", "ovfl", "parity",
            "verdict",
        ],
    );
    for r in rows {
        let a = &r.accuracy;
        t.rows.push(vec![
            r.scene.clone(),
            r.config.clone(),
            r.rays.to_string(),
            format!("{:.2}", a.exact_percent),
            a.missed.to_string(),
            a.extra.to_string(),
            a.out_of_order.to_string(),
            r.overflowed_rays.to_string(),
            if r.parity_checked > 0 {
                format!("{}/{}", r.parity_errors, r.parity_checked)
            } else {
                "-".into()
            },
            if !r.must_be_exact {
                "inexact method".into()
            } else if r.ok() {
                "ok".into()
            } else {
                "FAIL".into()
            },
        ]);
    }
    t
}

/// Build options per scene: build and trace times apart, and each trace
/// against the fastest variant of its scene and backend.
pub fn builds(rows: &[crate::bench::BuildRow]) -> Table {
    let mut t = Table::new(
        "Acceleration structure builds (order of triangles/geometries/instances x BLAS per mesh or merged; \
         build = host ms around BLAS + TLAS builds; traces = median GPU ms)",
        &[
            "scene",
            "variant",
            "backend",
            "BLASes",
            "TLAS inst",
            "order ms",
            "build ms",
            "first-hit ms",
            "Mrays/s",
            "all-hit ms",
            "Mhits/s",
            "first/best",
            "all/best",
            "exact %",
        ],
    );
    for r in rows {
        let best = |f: fn(&crate::bench::BuildRow) -> f64| {
            rows.iter()
                .filter(|o| o.scene == r.scene && o.backend == r.backend)
                .map(f)
                .fold(f64::INFINITY, f64::min)
        };
        t.rows.push(vec![
            r.scene.clone(),
            r.variant.clone(),
            r.backend.name().to_string(),
            r.blas_count.to_string(),
            r.tlas_instances.to_string(),
            format!("{:.1}", r.order_ms),
            format!("{:.1}", r.build_ms),
            format!("{:.2}", r.first_hit_ms),
            format!("{:.3}", r.first_hit_mrays_per_s),
            format!("{:.2}", r.all_hit_ms),
            format!("{:.3}", r.all_hit_mhits_per_s),
            format!("{:.2}", r.first_hit_ms / best(|o| o.first_hit_ms)),
            format!("{:.2}", r.all_hit_ms / best(|o| o.all_hit_ms)),
            opt(r.exact_percent, 1),
        ]);
    }
    t
}

/// The backends side by side (median GPU ms of the same rays): each
/// backend's first-hit kernel (N = 1 with culling where it has none: WGSL),
/// all hits sorted, keep-N and culling for N = 1, 4, 16; AoS, progressive
/// sort, fixed output. The last columns: ray queries over the fastest
/// compute kernel for the same mode, and for culling, ray-query keep-N over
/// compute culling (the pruning the driver's traversal cannot do).
pub fn backends(rows: &[BenchRow]) -> Table {
    use multihit::query::{Backend, MaxHits, Output, Traversal};
    let plain = |r: &&BenchRow| {
        r.query.layout == multihit::query::HitLayout::Aos
            && (r.query.sort == SortMode::Progressive || r.query.method == Method::FirstHit)
            && r.query.output == Output::Fixed
            && r.query.merge
            && !r.query.barycentrics
    };
    // Columns: every (backend, traversal) present, in a fixed order.
    let mut columns: Vec<(Backend, Traversal)> = Vec::new();
    for b in [
        Backend::Pipeline,
        Backend::RayQuery,
        Backend::Wgsl,
        Backend::Compute,
    ] {
        for t in [
            Traversal::Auto,
            Traversal::Lane,
            Traversal::Packet,
            Traversal::Wide,
        ] {
            let present = rows
                .iter()
                .filter(plain)
                .any(|r| r.query.backend == b && r.query.traversal == t);
            if present && !columns.contains(&(b, t)) {
                columns.push((b, t));
            }
        }
    }
    let column_name = |(b, t): (Backend, Traversal)| match (b, t) {
        (Backend::Pipeline, _) => "pipeline".to_string(),
        (Backend::RayQuery, _) => "ray query".to_string(),
        (Backend::Wgsl, _) => "wgsl".to_string(),
        (Backend::Compute, Traversal::Auto) => "compute".to_string(),
        (Backend::Compute, t) => format!("compute {}", t.name()),
    };
    let mut header: Vec<String> = vec!["scene".into(), "mode".into()];
    header.extend(columns.iter().map(|&c| column_name(c)));
    header.push("rq / compute".into());
    header.push("rq keep-N / compute".into());
    let header_refs: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut t = Table::new(
        "Backends side by side (GPU ms; first hit: each backend's closest-hit kernel, N = 1 culling in WGSL)",
        &header_refs,
    );
    let modes: Vec<(String, Method, MaxHits)> =
        [("first hit".to_string(), Method::FirstHit, MaxHits::N(1))]
            .into_iter()
            .chain([("all hits".to_string(), Method::Gather, MaxHits::All)])
            .chain([1, 4, 16].map(|n| (format!("keep-N N={n}"), Method::Gather, MaxHits::N(n))))
            .chain([1, 4, 16].map(|n| (format!("cull N={n}"), Method::Cull, MaxHits::N(n))))
            .collect();
    let cell = |scene: &str, b: Backend, tr: Traversal, m: Method, n: MaxHits| {
        let pick = |m: Method| {
            rows.iter().filter(plain).find(|r| {
                r.scene == scene
                    && r.query.method == m
                    && r.query.max_hits == n
                    && r.query.backend == b
                    && r.query.traversal == tr
            })
        };
        match m {
            Method::FirstHit => pick(Method::FirstHit).or_else(|| pick(Method::Cull)),
            _ => pick(m),
        }
        .map(|r| r.total_ms.median)
    };
    for sc in scenes(rows) {
        for (name, m, n) in &modes {
            let ms: Vec<Option<f64>> = columns
                .iter()
                .map(|&(b, tr)| cell(sc, b, tr, *m, *n))
                .collect();
            if ms.iter().all(Option::is_none) {
                continue;
            }
            let best_compute = columns
                .iter()
                .zip(&ms)
                .filter(|((b, _), _)| *b == Backend::Compute)
                .filter_map(|(_, v)| *v)
                .min_by(f64::total_cmp);
            let rq = cell(sc, Backend::RayQuery, Traversal::Auto, *m, *n);
            let rq_keep = (*m == Method::Cull)
                .then(|| cell(sc, Backend::RayQuery, Traversal::Auto, Method::Gather, *n))
                .flatten();
            let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
                (Some(a), Some(b)) if b > 0.0 => format!("{:.2}x", a / b),
                _ => "-".into(),
            };
            let mut cells = vec![sc.to_string(), name.clone()];
            cells.extend(ms.iter().map(|v| opt(*v, 2)));
            cells.push(ratio(rq, best_compute));
            cells.push(ratio(rq_keep, best_compute));
            t.rows.push(cells);
        }
    }
    t
}

/// Whole all-hit calls: wall clock against GPU time, peak memory.
pub fn end_to_end(rows: &[crate::bench::EndToEndRow]) -> Table {
    let mut t = Table::new(
        "End to end: all-hit calls (gather, no cap), median of the calls; fresh process = a whole \
         `multihit trace` (device, scene, build, shaders, trace, writing to /dev/null; BVH \
         cached: with --bvh-cache, the file there); warm tracer = the call alone",
        &[
            "scene",
            "backend",
            "mode",
            "wall ms",
            "GPU ms",
            "wall / GPU",
            "peak RSS MB",
            "hit slots MB",
            "hits",
        ],
    );
    for r in rows {
        t.rows.push(vec![
            r.scene.clone(),
            format!("{:?}", r.backend),
            r.mode.clone(),
            format!("{:.1}", r.wall_ms),
            format!("{:.1}", r.gpu_ms),
            if r.gpu_ms > 0.0 {
                format!("{:.1}x", r.wall_ms / r.gpu_ms)
            } else {
                "-".into()
            },
            r.peak_rss_mb.map_or("-".into(), |m| format!("{m:.0}")),
            format!("{:.1}", r.hit_slot_bytes as f64 / 1e6),
            r.hits.to_string(),
        ]);
    }
    t
}

/// The compute rows against Embree on the same rays and CPU.
pub fn peer(rows: &[crate::bench::PeerRow]) -> Table {
    let mut t = Table::new(
        "Against Embree 3 on this CPU, same rays: multihit's compute backend (GPU time, \
         median) and Embree's rtcIntersect1M in blocks of 256 on every core (wall time, median), \
         Embree recording through filter functions; speed = Embree's time / multihit's",
        &[
            "scene",
            "multihit",
            "Embree",
            "multihit ms",
            "Embree ms",
            "speed vs Embree",
        ],
    );
    for r in rows {
        t.rows.push(vec![
            r.scene.clone(),
            r.config.clone(),
            r.peer_query.clone(),
            format!("{:.2}", r.multihit_ms),
            r.embree_ms
                .map_or("not installed".into(), |m| format!("{m:.2}")),
            r.speed_vs_embree.map_or("-".into(), |s| format!("{s:.2}x")),
        ]);
    }
    if rows.is_empty() {
        t.rows.push(vec![
            "-".into(),
            "no compute rows".into(),
            "-".into(),
            "-".into(),
            "-".into(),
            "-".into(),
        ]);
    }
    t
}
