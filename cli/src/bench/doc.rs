//! The results document (results.json) and the flat table (results.csv).

use super::{BenchRow, BuildRow, Profile, Protocol};
use multihit::error::Result;

/// Everything a benchmark run measured: `results.json`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchDoc {
    pub multihit_version: String,
    pub device: multihit::DeviceInfo,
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
    /// Whole all-hit calls: fresh processes and warm tracers.
    #[serde(default)]
    pub end_to_end: Vec<super::EndToEndRow>,
    /// The compute rows against Embree on the same rays (`--peer embree`).
    #[serde(default)]
    pub peer: Vec<super::PeerRow>,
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
