//! Benchmark measurements: GPU time from timestamp queries (after warm-up,
//! median of repetitions) and the per-ray counts the shaders kept, for one
//! scene, ray set and configuration.

use crate::error::Result;
use crate::hits::HitList;
use crate::query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};
use crate::rays::Rays;
use crate::reference::{compare, CompareOptions};
use crate::tracer::{PassTimes, Tracer};
use crate::verify::ReferenceRun;

/// How long and how often to measure.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Protocol {
    pub warmup: u32,
    pub frames: u32,
    /// A configuration whose first frame takes longer than this (GPU ms) is
    /// reported from that one frame, so the default run stays short on
    /// software Vulkan (soup's next-hit on lavapipe takes many seconds).
    pub slow_ms: f64,
}

impl Default for Protocol {
    fn default() -> Self {
        Self {
            warmup: 1,
            frames: 3,
            slow_ms: 1000.0,
        }
    }
}

/// Median, minimum and maximum of a sample.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return Self::default();
        }
        let mut v = xs.to_vec();
        v.sort_by(f64::total_cmp);
        let m = v.len() / 2;
        let median = if v.len() % 2 == 1 {
            v[m]
        } else {
            0.5 * (v[m - 1] + v[m])
        };
        Self {
            median,
            min: v[0],
            max: v[v.len() - 1],
        }
    }
}

/// One measured configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchRow {
    pub scene: String,
    pub triangles: usize,
    pub config: String,
    pub query: Query,
    pub rays: usize,
    /// Timed frames behind the medians (1 for slow configurations).
    pub frames: usize,
    /// Traversal with gathering (and the progressive sort), ms.
    pub trace_ms: Spread,
    /// The post-pass sort, ms (0 for other modes).
    pub sort_ms: Spread,
    /// Culling's tie probe, ms.
    pub probe_ms: Spread,
    /// All of them, per frame, ms.
    pub total_ms: Spread,
    /// Rays per second over the median total, in millions.
    pub mrays_per_s: f64,
    /// Returned hits per second over the median total, in millions.
    pub mhits_per_s: f64,
    pub hits: u64,
    pub hits_per_ray: f64,
    pub max_hits_per_ray: u32,
    pub overflowed_rays: usize,
    /// Record moves by the sort, per ray.
    pub swaps_per_ray: f64,
    /// Any-hit invocations per ray (before merging duplicates).
    pub candidates_per_ray: f64,
    /// Rays the tie probe revisited after culling (N-th hit within the
    /// merge tolerance of the committed t).
    pub tied_rays: usize,
    /// Rays whose hits equal the reference's (None when not checked).
    pub exact_percent: Option<f64>,
}

/// Traces `rays` with `query` under `protocol` and summarises it. With a
/// reference, the last frame's result is also checked against it.
pub fn measure(
    scene_name: &str,
    triangles: usize,
    tracer: &Tracer,
    rays: &Rays,
    query: &Query,
    protocol: Protocol,
    reference: Option<&ReferenceRun>,
) -> Result<BenchRow> {
    let (mut hits, mut times) = tracer.trace_frames(rays, query, 0, 1)?;
    let first_ms = times.first().map_or(0.0, |t| t.total_ms());
    if first_ms <= protocol.slow_ms && protocol.warmup + protocol.frames > 1 {
        let warmup = protocol.warmup.saturating_sub(1);
        (hits, times) = tracer.trace_frames(rays, query, warmup, protocol.frames)?;
    }
    let exact_percent = reference.map(|r| {
        compare(
            &hits,
            &r.crossings,
            CompareOptions {
                merge: query.merge,
                sorted: query.method.always_sorted() || query.sort != SortMode::None,
            },
        )
        .exact_percent()
    });
    Ok(summarise(
        scene_name,
        triangles,
        query,
        &hits,
        &times,
        exact_percent,
    ))
}

fn summarise(
    scene: &str,
    triangles: usize,
    query: &Query,
    hits: &HitList,
    times: &[PassTimes],
    exact_percent: Option<f64>,
) -> BenchRow {
    let col = |f: fn(&PassTimes) -> f64| Spread::of(&times.iter().map(f).collect::<Vec<_>>());
    let total_ms = col(PassTimes::total_ms);
    let n = hits.len().max(1) as f64;
    let sum =
        |f: fn(&crate::hits::RayStats) -> u32| hits.stats.iter().map(|s| f(s) as f64).sum::<f64>();
    let secs = total_ms.median * 1e-3;
    let per_s = |x: f64| if secs > 0.0 { x / secs * 1e-6 } else { 0.0 };
    BenchRow {
        scene: scene.to_string(),
        triangles,
        config: query.label(),
        query: query.clone(),
        rays: hits.len(),
        frames: times.len(),
        trace_ms: col(|t| t.trace_ms),
        sort_ms: col(|t| t.sort_ms),
        probe_ms: col(|t| t.probe_ms),
        total_ms,
        mrays_per_s: per_s(hits.len() as f64),
        mhits_per_s: per_s(hits.hits.len() as f64),
        hits: hits.hits.len() as u64,
        hits_per_ray: hits.hits.len() as f64 / n,
        max_hits_per_ray: (0..hits.len())
            .map(|i| hits.ray(i).len() as u32)
            .max()
            .unwrap_or(0),
        overflowed_rays: hits.overflowed_rays(),
        swaps_per_ray: sum(|s| s.swaps) / n,
        candidates_per_ray: sum(|s| s.candidates) / n,
        tied_rays: hits
            .stats
            .iter()
            .filter(|s| s.flags & crate::hits::RAY_TIED != 0)
            .count(),
        exact_percent,
    }
}

/// The default benchmark: the paper's baselines (first-hit, unsorted
/// all-hit), AoS/SoA x progressive/post-pass x N in {4, all} on the
/// pipeline, the same on ray queries for AoS, and keep-N vs culling for
/// N in {1, 4, 16} on each backend, exact next-hit for the same N, and
/// epsilon re-trace for N = 16.
pub fn default_queries(backends: &[Backend]) -> Vec<Query> {
    let mut out = vec![
        Query::first_hit(),
        Query {
            sort: SortMode::None,
            ..Query::default()
        },
    ];
    // Skips what a backend does not implement (WGSL: next-hit, re-trace).
    let mut push = |q: Query| {
        if q.validate().is_ok() && !out.contains(&q) {
            out.push(q);
        }
    };
    for &backend in backends {
        let layouts: &[HitLayout] = match backend {
            Backend::Pipeline => &[HitLayout::Aos, HitLayout::Soa],
            Backend::RayQuery | Backend::Wgsl => &[HitLayout::Aos],
        };
        for &layout in layouts {
            for sort in [SortMode::Progressive, SortMode::PostPass] {
                for max_hits in [MaxHits::N(4), MaxHits::All] {
                    push(Query {
                        backend,
                        layout,
                        sort,
                        max_hits,
                        ..Query::default()
                    });
                }
            }
        }
        for method in [Method::Gather, Method::Cull, Method::NextHit] {
            for n in [1, 4, 16] {
                push(Query {
                    backend,
                    method,
                    max_hits: MaxHits::N(n),
                    ..Query::default()
                });
            }
        }
        push(Query {
            backend,
            method: Method::EpsRetrace,
            max_hits: MaxHits::N(16),
            ..Query::default()
        });
    }
    out
}

/// The comparisons the issues ask for, as text: culling vs keep-N per N and
/// backend, ray query vs pipeline, progressive vs post-pass.
pub fn summaries(rows: &[BenchRow]) -> String {
    use std::fmt::Write as _;
    let mut scenes: Vec<&str> = rows.iter().map(|r| r.scene.as_str()).collect();
    scenes.dedup();
    let ms = |scene: &str, label: &str| {
        rows.iter()
            .find(|r| r.scene == scene && r.config == label)
            .map(|r| r.total_ms.median)
    };
    let ratio = |scene: &str, slow: &str, fast: &str| match (ms(scene, slow), ms(scene, fast)) {
        (Some(a), Some(b)) if b > 0.0 => format!("{:>7.2}x", a / b),
        _ => format!("{:>8}", "-"),
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nspeed-up (ratio of median GPU times; > 1: the second is faster):"
    );
    let _ = writeln!(
        s,
        "{:<9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "scene",
        "cull N=1",
        "N=4",
        "N=16",
        "rq cull1",
        "N=4",
        "N=16",
        "rq/pipe",
        "prog/post",
        "wgsl/rq",
        "wgsl cl1"
    );
    let mut next = String::new();
    let _ = writeln!(
        next,
        "\nexact next-hit vs keep-N (GPU time ratio; < 1: next-hit is slower):"
    );
    let _ = writeln!(
        next,
        "{:<9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "scene", "N=1", "N=4", "N=16", "rq N=1", "N=4", "N=16"
    );
    for sc in scenes {
        let _ = writeln!(
            s,
            "{:<9} {} {} {} {} {} {} {} {} {} {}",
            sc,
            ratio(sc, "aos/progressive/N=1", "cull/aos/progressive/N=1"),
            ratio(sc, "aos/progressive/N=4", "cull/aos/progressive/N=4"),
            ratio(sc, "aos/progressive/N=16", "cull/aos/progressive/N=16"),
            ratio(sc, "rq/aos/progressive/N=1", "rq/cull/aos/progressive/N=1"),
            ratio(sc, "rq/aos/progressive/N=4", "rq/cull/aos/progressive/N=4"),
            ratio(
                sc,
                "rq/aos/progressive/N=16",
                "rq/cull/aos/progressive/N=16"
            ),
            ratio(sc, "aos/progressive/all", "rq/aos/progressive/all"),
            ratio(sc, "aos/post/all", "aos/progressive/all"),
            // > 1: WGSL (naga) faster than the GLSL ray query, same algorithm.
            ratio(sc, "rq/aos/progressive/all", "wgsl/aos/progressive/all"),
            ratio(
                sc,
                "rq/cull/aos/progressive/N=1",
                "wgsl/cull/aos/progressive/N=1"
            ),
        );
        let _ = writeln!(
            next,
            "{:<9} {} {} {} {} {} {}",
            sc,
            ratio(sc, "aos/progressive/N=1", "next-hit/aos/N=1"),
            ratio(sc, "aos/progressive/N=4", "next-hit/aos/N=4"),
            ratio(sc, "aos/progressive/N=16", "next-hit/aos/N=16"),
            ratio(sc, "rq/aos/progressive/N=1", "rq/next-hit/aos/N=1"),
            ratio(sc, "rq/aos/progressive/N=4", "rq/next-hit/aos/N=4"),
            ratio(sc, "rq/aos/progressive/N=16", "rq/next-hit/aos/N=16"),
        );
    }
    s + &next
}

/// CSV header and rows, one line per configuration.
pub fn to_csv(rows: &[BenchRow]) -> String {
    let mut s = String::from(
        "scene,triangles,config,rays,trace_ms,sort_ms,total_ms,total_ms_min,total_ms_max,\
         mrays_per_s,mhits_per_s,hits,hits_per_ray,max_hits_per_ray,overflowed_rays,\
         swaps_per_ray,candidates_per_ray,tied_rays,probe_ms,exact_percent\n",
    );
    for r in rows {
        s += &format!(
            "{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{:.4},{},{},{:.4},{:.4},{},{:.4},{}\n",
            r.scene,
            r.triangles,
            r.config,
            r.rays,
            r.trace_ms.median,
            r.sort_ms.median,
            r.total_ms.median,
            r.total_ms.min,
            r.total_ms.max,
            r.mrays_per_s,
            r.mhits_per_s,
            r.hits,
            r.hits_per_ray,
            r.max_hits_per_ray,
            r.overflowed_rays,
            r.swaps_per_ray,
            r.candidates_per_ray,
            r.tied_rays,
            r.probe_ms.median,
            r.exact_percent.map_or(String::new(), |e| format!("{e:.3}")),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_median_odd_even() {
        let s = Spread::of(&[3.0, 1.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        assert_eq!(Spread::of(&[4.0, 1.0, 2.0, 3.0]).median, 2.5);
        assert_eq!(Spread::of(&[]).median, 0.0);
    }
}
