//! Benchmark measurements: GPU time from timestamp queries (after warm-up,
//! median of repetitions) and the per-ray counts the shaders kept, for one
//! scene, ray set and configuration.

use multihit::error::Result;
use multihit::hits::{HitList, RayStats};
use multihit::query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};
use multihit::rays::Rays;
use multihit::scene::{BlasMode, BuildOptions, BuildOrder, Scene};
use multihit::tracer::{PassTimes, Tracer};
use multihit::verify::{n_closest_queries, Accuracy, ReferenceSample};
use multihit::vk::Context;
use std::sync::Arc;

/// How long and how often to measure.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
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
        Profile::Quick.protocol()
    }
}

/// Named benchmark settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// Every built-in scene at 64x64, 1 warm-up + 3 frames: minutes on
    /// lavapipe with 2 cores.
    Quick,
    /// The paper's protocol: 1024x1024, one ray per pixel, 100 frames,
    /// every scene.
    Paper,
}

impl Profile {
    pub fn protocol(self) -> Protocol {
        match self {
            Self::Quick => Protocol {
                warmup: 1,
                frames: 3,
                slow_ms: 1000.0,
            },
            Self::Paper => Protocol {
                warmup: 3,
                frames: 100,
                // Every frame timed (finite: JSON has no infinity).
                slow_ms: 1e12,
            },
        }
    }

    pub fn resolution(self) -> (u32, u32) {
        match self {
            Self::Quick => (64, 64),
            Self::Paper => (1024, 1024),
        }
    }

    /// Rays checked against the CPU reference (an even sample beyond this).
    pub fn reference_rays(self) -> usize {
        match self {
            Self::Quick => 1 << 14,
            Self::Paper => 1 << 15,
        }
    }
}

/// Median, minimum and maximum of a sample.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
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

/// The default benchmark: the paper's baselines (first-hit, unsorted
/// all-hit), each backend's first-hit kernel, AoS/SoA x progressive/post-pass x N in {4, all} on each
/// backend, and keep-N vs culling for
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
        // Each backend's first-hit kernel (none in WGSL).
        push(Query {
            backend,
            ..Query::first_hit()
        });
        for layout in [HitLayout::Aos, HitLayout::Soa] {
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
        for q in n_closest_queries(backend, &[1, 4, 16]) {
            push(q);
        }
        // Exact-size output next to the fixed-capacity rows it replaces.
        for max_hits in [MaxHits::N(4), MaxHits::All] {
            push(Query {
                backend,
                max_hits,
                output: multihit::query::Output::Exact,
                ..Query::default()
            });
        }
    }
    out
}

/// Re-trace epsilons of the speed-against-accuracy sweep, as fractions of
/// the scene's diagonal.
pub const RETRACE_EPS_SWEEP: [f64; 6] = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7];

/// The inexact settings of the speed-against-accuracy chart, for one
/// scene: epsilon re-trace (N = 16) at every [`RETRACE_EPS_SWEEP`] step
/// on `backend`, and all-hit gathering into buffers capped below the
/// scene's deepest ray (`max_hits` crossings), which drop the farthest hits.
pub fn accuracy_queries(backend: Backend, diagonal: f64, max_hits: usize) -> Vec<Query> {
    let mut out = Vec::new();
    for frac in RETRACE_EPS_SWEEP {
        out.push(Query {
            backend,
            method: Method::EpsRetrace,
            max_hits: MaxHits::N(16),
            retrace_eps: Some((frac * diagonal) as f32),
            ..Query::default()
        });
    }
    let mut caps: Vec<u32> = [max_hits / 2, max_hits / 4]
        .iter()
        .map(|&k| k.max(1) as u32)
        .filter(|&k| (k as usize) < max_hits)
        .collect();
    caps.dedup();
    for capacity in caps {
        out.push(Query {
            backend,
            capacity,
            ..Query::default()
        });
    }
    out.retain(|q| q.validate().is_ok());
    out
}

/// One way of building a scene's acceleration structures, measured: the
/// build, then first-hit and all-hit traces on one backend.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BuildRow {
    pub scene: String,
    /// `ORDER/BLAS` as requested, or `presorted` (the scene's triangles
    /// pre-sorted on the host, built in that file order).
    pub variant: String,
    pub order: String,
    /// The BLAS mode used, BLAS count and TLAS instances.
    pub blas: String,
    pub blas_count: usize,
    pub tlas_instances: usize,
    /// Host ms computing the order, and building BLASes + TLAS (host clock
    /// around the device work).
    pub order_ms: f64,
    pub build_ms: f64,
    pub backend: Backend,
    /// Median GPU ms and rates of first-hit (the backend's closest-hit
    /// kernel; WGSL: N = 1 with culling) and of all-hit gathering
    /// (AoS, progressive sort).
    pub first_hit_ms: f64,
    pub first_hit_mrays_per_s: f64,
    pub all_hit_ms: f64,
    pub all_hit_mhits_per_s: f64,
    /// The lower of the two traces' exact share against the reference.
    pub exact_percent: Option<f64>,
}

/// The build options `bench` compares on a scene: every order with one
/// BLAS per mesh, every order merged where the scene has meshes to merge.
pub fn build_variants(scene: &Scene) -> Vec<BuildOptions> {
    let orders = [
        BuildOrder::File,
        BuildOrder::Morton,
        BuildOrder::Median,
        BuildOrder::Sah,
    ];
    let mut uses = vec![0usize; scene.meshes.len()];
    for i in &scene.instances {
        uses[i.mesh] += 1;
    }
    let mergeable = uses.iter().filter(|&&u| u == 1).count() >= 2;
    let mut out = Vec::new();
    for blas in [BlasMode::PerMesh, BlasMode::Merged] {
        if blas == BlasMode::Merged && !mergeable {
            continue;
        }
        for order in orders {
            out.push(BuildOptions {
                order,
                blas,
                ..Default::default()
            });
        }
    }
    out
}

/// Builds `scene` each way of [`build_variants`] (and pre-sorted by hand,
/// built in file order) and times first-hit and all-hit traces of `rays`
/// on each backend. `progress` is told each variant.
pub fn measure_builds(
    ctx: &Arc<Context>,
    scene: &Scene,
    rays: &Rays,
    backends: &[Backend],
    protocol: Protocol,
    reference: Option<&ReferenceSample>,
    mut progress: impl FnMut(&str),
) -> Result<Vec<BuildRow>> {
    let presorted = scene.presorted(BuildOptions::default().order);
    let mut variants: Vec<(String, &Scene, BuildOptions)> = build_variants(scene)
        .into_iter()
        .map(|o| (format!("{}/{}", o.order.name(), o.blas.name()), scene, o))
        .collect();
    variants.push((
        "presorted".into(),
        &presorted,
        BuildOptions {
            order: BuildOrder::File,
            ..BuildOptions::default()
        },
    ));
    let mut rows = Vec::new();
    for (variant, s, options) in variants {
        progress(&variant);
        let tracer = Tracer::with_options(ctx, s, options)?;
        let b = tracer.build_stats().clone();
        for &backend in backends {
            // WGSL has no first-hit kernel: N = 1 with culling is the
            // closest hit there.
            let first = if backend != Backend::Wgsl {
                Query {
                    backend,
                    ..Query::first_hit()
                }
            } else {
                Query {
                    backend,
                    method: Method::Cull,
                    max_hits: MaxHits::N(1),
                    ..Query::default()
                }
            };
            let all = Query {
                backend,
                ..Query::default()
            };
            // Pre-sorted scenes number triangles their own way: not checked.
            let check = if std::ptr::eq(s, scene) {
                reference
            } else {
                None
            };
            let (f, _) = measure(s, &tracer, rays, &first, protocol, check)?;
            let (a, _) = measure(s, &tracer, rays, &all, protocol, check)?;
            let exact = match (f.exact_percent(), a.exact_percent()) {
                (Some(x), Some(y)) => Some(x.min(y)),
                _ => None,
            };
            rows.push(BuildRow {
                scene: scene.name.clone(),
                variant: variant.clone(),
                order: b.order.clone(),
                blas: b.blas_mode.clone(),
                blas_count: b.blas_count,
                tlas_instances: b.tlas_instance_count,
                order_ms: b.order_ms,
                build_ms: b.accel.build_ms,
                backend,
                first_hit_ms: f.total_ms.median,
                first_hit_mrays_per_s: f.mrays_per_s,
                all_hit_ms: a.total_ms.median,
                all_hit_mhits_per_s: a.mhits_per_s,
                exact_percent: exact,
            });
        }
    }
    Ok(rows)
}

/// Everything a benchmark run measured: `results.json`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchDoc {
    pub multihit_version: String,
    pub device: multihit::vk::DeviceInfo,
    pub profile: Option<Profile>,
    pub protocol: Protocol,
    /// Camera resolution (one ray per pixel), or the ray file traced.
    pub resolution: Option<(u32, u32)>,
    pub rays_file: Option<String>,
    /// At most this many rays per scene were checked against the reference
    /// (an even sample of larger traces); each row says how many it had.
    pub reference_rays: Option<usize>,
    /// Which backend's sort the SIMD heatmaps show (the first whose sort
    /// stage has subgroup ballots).
    pub heatmap_backend: Option<multihit::query::Backend>,
    /// Wall-clock seconds of the whole run.
    pub seconds: f64,
    pub rows: Vec<BenchRow>,
    /// Files written next to results.json, relative to it.
    pub charts: Vec<String>,
    pub heatmaps: Vec<String>,
    /// The stability report on the stress scenes (`--stress`).
    #[serde(default)]
    pub stability: Vec<multihit::verify::stress::StabilityRow>,
    /// Acceleration-structure build options compared per scene.
    #[serde(default)]
    pub builds: Vec<BuildRow>,
}

impl BenchDoc {
    pub fn read(path: &std::path::Path) -> Result<Self> {
        let io = |message: String| multihit::Error::Io {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| io(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| io(format!("not a multihit results.json: {e}")))
    }
}

/// What the timings cover, for reports.
pub const TIMED: &str = "GPU timestamps around each pass of a frame: traversal with gathering \
(and the progressive sort), culling's tie probe, the post-pass sort; total = their sum, and \
Mrays/s and Mhits/s are over it. Readback (copy to the host and unpacking) is timed apart on \
the host clock, once per configuration. Uploads and acceleration structure builds are not timed.";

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

/// CSV header and rows, one line per configuration (empty cells: not
/// measured).
pub fn to_csv(rows: &[BenchRow]) -> String {
    type Col = (&'static str, fn(&BenchRow) -> String);
    let cols: &[Col] = &[
        ("scene", |r| r.scene.clone()),
        ("triangles", |r| r.triangles.to_string()),
        ("config", |r| r.config.clone()),
        ("backend", |r| format!("{:?}", r.query.backend)),
        ("method", |r| format!("{:?}", r.query.method)),
        ("rays", |r| r.rays.to_string()),
        ("frames", |r| r.frames.to_string()),
        ("trace_ms", |r| format!("{:.4}", r.trace_ms.median)),
        ("probe_ms", |r| format!("{:.4}", r.probe_ms.median)),
        ("sort_ms", |r| format!("{:.4}", r.sort_ms.median)),
        ("count_ms", |r| format!("{:.4}", r.count_ms.median)),
        ("total_ms", |r| format!("{:.4}", r.total_ms.median)),
        ("total_ms_min", |r| format!("{:.4}", r.total_ms.min)),
        ("total_ms_max", |r| format!("{:.4}", r.total_ms.max)),
        ("readback_ms", |r| format!("{:.4}", r.readback_ms)),
        ("mrays_per_s", |r| format!("{:.4}", r.mrays_per_s)),
        ("mhits_per_s", |r| format!("{:.4}", r.mhits_per_s)),
        ("hits", |r| r.hits.to_string()),
        ("hits_per_ray", |r| format!("{:.4}", r.hits_per_ray)),
        ("max_hits_per_ray", |r| r.max_hits_per_ray.to_string()),
        ("overflowed_rays", |r| r.overflowed_rays.to_string()),
        ("swaps_per_ray", |r| format!("{:.4}", r.swaps_per_ray)),
        ("sort_steps_per_ray", |r| {
            format!("{:.4}", r.sort_steps_per_ray)
        }),
        ("sort_simd", |r| {
            r.sort_simd.map_or(String::new(), |x| format!("{x:.4}"))
        }),
        ("candidates_per_ray", |r| {
            format!("{:.4}", r.candidates_per_ray)
        }),
        ("hit_bytes", |r| r.hit_bytes.to_string()),
        ("bytes_per_hit", |r| format!("{:.2}", r.bytes_per_hit)),
        ("tied_rays", |r| r.tied_rays.to_string()),
        ("retrace_eps_rel", |r| {
            r.retrace_eps_rel
                .map_or(String::new(), |x| format!("{x:.1e}"))
        }),
        ("checked_rays", |r| {
            r.accuracy
                .map_or(String::new(), |a| a.checked_rays.to_string())
        }),
        ("exact_percent", |r| {
            r.accuracy
                .map_or(String::new(), |a| format!("{:.3}", a.exact_percent))
        }),
        ("missed", |r| {
            r.accuracy.map_or(String::new(), |a| a.missed.to_string())
        }),
        ("extra", |r| {
            r.accuracy.map_or(String::new(), |a| a.extra.to_string())
        }),
        ("out_of_order", |r| {
            r.accuracy
                .map_or(String::new(), |a| a.out_of_order.to_string())
        }),
        ("parity_checked", |r| {
            r.accuracy
                .map_or(String::new(), |a| a.parity_checked.to_string())
        }),
        ("parity_failures", |r| {
            r.accuracy
                .map_or(String::new(), |a| a.parity_failures.to_string())
        }),
        ("parity_uncertain", |r| {
            r.accuracy
                .map_or(String::new(), |a| a.parity_uncertain.to_string())
        }),
    ];
    let mut s = cols.iter().map(|c| c.0).collect::<Vec<_>>().join(",");
    s.push('\n');
    for r in rows {
        s += &cols.iter().map(|c| (c.1)(r)).collect::<Vec<_>>().join(",");
        s.push('\n');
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
