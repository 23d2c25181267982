//! One configuration measured: timed frames, the per-ray counts, the
//! reference check.

use super::{Protocol, Spread};
use multihit::error::Result;
use multihit::hits::{HitList, RayStats};
use multihit::query::{MaxHits, Method, Query};
use multihit::rays::Rays;
use multihit::scene::Scene;
use multihit::tracer::{PassTimes, Tracer};
use multihit::verify::{Accuracy, ReferenceSample};

/// One measured configuration.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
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
    /// Exact-size output's count pass and scan, ms (0 for fixed output).
    #[serde(default)]
    pub count_ms: Spread,
    /// All of them, per frame, ms.
    pub total_ms: Spread,
    /// Host wall-clock of reading the last frame's hits and statistics back
    /// (copy, download, unpack), ms; not in `total_ms`, nor in the rates.
    pub readback_ms: f64,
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
    /// Iterations of the sort's loops, per ray.
    pub sort_steps_per_ray: f64,
    /// Active lanes / subgroup size while sorting (subgroup ballots); None
    /// where the sort ran in a stage without ballots or did not run.
    pub sort_simd: Option<f64>,
    /// Any-hit invocations per ray (before merging duplicates).
    pub candidates_per_ray: f64,
    /// Device memory of the hit slots (rays x slots per ray x record bytes),
    /// and per returned hit: what a fixed-capacity buffer costs.
    #[serde(default)]
    pub hit_bytes: u64,
    #[serde(default)]
    pub bytes_per_hit: f64,
    /// Rays the tie probe revisited after culling (N-th hit within the
    /// merge tolerance of the committed t).
    pub tied_rays: usize,
    /// Epsilon re-trace's step as a fraction of the scene's diagonal.
    pub retrace_eps_rel: Option<f64>,
    /// Against the CPU reference (None when not checked).
    pub accuracy: Option<Accuracy>,
}

impl BenchRow {
    pub fn exact_percent(&self) -> Option<f64> {
        self.accuracy.map(|a| a.exact_percent)
    }
}

/// Traces `rays` with `query` under `protocol` and summarises it; returns
/// the last frame's hits too (for heatmaps). With a reference, that frame
/// is also checked against it.
pub fn measure(
    scene: &Scene,
    tracer: &Tracer,
    rays: &Rays,
    query: &Query,
    protocol: Protocol,
    reference: Option<&ReferenceSample>,
) -> Result<(BenchRow, HitList)> {
    // The first frame is a warm-up (lavapipe compiles some shaders on first
    // use); a slow configuration is then timed from one more frame.
    let (mut hits, mut times) = tracer.trace_frames(rays, query, 0, 1)?;
    let first_ms = times.first().map_or(0.0, |t| t.total_ms());
    if first_ms > protocol.slow_ms {
        (hits, times) = tracer.trace_frames(rays, query, 0, 1)?;
    } else if protocol.warmup + protocol.frames > 1 {
        let warmup = protocol.warmup.saturating_sub(1);
        (hits, times) = tracer.trace_frames(rays, query, warmup, protocol.frames)?;
    }
    let accuracy = reference.map(|r| r.check(scene, &hits, query));
    let mut row = summarise(
        &scene.name,
        scene.instance_triangle_count(),
        query,
        &hits,
        &times,
    );
    row.accuracy = accuracy;
    if let (Method::EpsRetrace, Some(e)) = (query.method, query.retrace_eps) {
        let (lo, hi) = scene.bounds();
        row.retrace_eps_rel = Some(e as f64 / (hi - lo).length().max(f64::MIN_POSITIVE));
    }
    Ok((row, hits))
}

/// Device bytes of a trace's hit slots: rays x slots per ray for fixed
/// output; the scanned total (each ray's candidates, at most N) for exact.
fn slot_bytes(query: &Query, hits: &HitList) -> u64 {
    let slots = match query.output {
        multihit::query::Output::Fixed => hits.len() as u64 * query.slots_per_ray() as u64,
        multihit::query::Output::Exact => hits
            .stats
            .iter()
            .map(|s| match query.max_hits {
                MaxHits::N(n) => s.candidates.min(n) as u64,
                MaxHits::All => s.candidates as u64,
            })
            .sum::<u64>()
            .max(1),
    };
    slots * query.record_size()
}

/// The sort's SIMD utilisation over a set of rays (see `SortSimd`).
pub fn sort_simd(stats: &[RayStats]) -> Option<f64> {
    let groups: f64 = stats.iter().map(|s| s.simd.groups as f64).sum();
    let full: f64 = stats.iter().map(|s| s.simd.full as f64).sum();
    (groups > 0.0).then(|| full / groups)
}

fn summarise(
    scene: &str,
    triangles: usize,
    query: &Query,
    hits: &HitList,
    times: &[PassTimes],
) -> BenchRow {
    let col = |f: fn(&PassTimes) -> f64| Spread::of(&times.iter().map(f).collect::<Vec<_>>());
    let total_ms = col(PassTimes::total_ms);
    let n = hits.len().max(1) as f64;
    let sum = |f: fn(&RayStats) -> u32| hits.stats.iter().map(|s| f(s) as f64).sum::<f64>();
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
        readback_ms: times.last().map_or(0.0, |t| t.readback_ms),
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
        sort_steps_per_ray: sum(|s| s.simd.steps) / n,
        sort_simd: sort_simd(&hits.stats),
        candidates_per_ray: sum(|s| s.candidates) / n,
        hit_bytes: slot_bytes(query, hits),
        bytes_per_hit: if hits.hits.is_empty() {
            0.0
        } else {
            slot_bytes(query, hits) as f64 / hits.hits.len() as f64
        },
        count_ms: col(|t| t.count_ms),
        tied_rays: hits
            .stats
            .iter()
            .filter(|s| s.flags & multihit::hits::RAY_TIED != 0)
            .count(),
        retrace_eps_rel: None,
        accuracy: None,
    }
}
