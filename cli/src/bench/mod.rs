//! Benchmark measurements: GPU time from timestamp queries (after warm-up,
//! median of repetitions) and the per-ray counts the shaders kept, for one
//! scene, ray set and configuration. By job: `measure` (one configuration's
//! row), `queries` (what a run measures), `builds` (acceleration structure
//! build variants), `end_to_end` (wall clock and memory of whole calls),
//! `peer` (Embree on the same rays), `doc` (results.json and results.csv), `summary` (the ratio tables, rows
//! found by typed keys).

mod builds;
mod doc;
mod end_to_end;
mod measure;
mod peer;
mod queries;
mod summary;

pub use builds::{build_variants, measure_builds, BuildRow};
pub use doc::{to_csv, BenchDoc, TIMED};
pub use end_to_end::{fresh_process, warm_tracer, EndToEndRow};
pub use measure::{measure, sort_simd, BenchRow};
pub use peer::{peer_queries, peer_rows, PeerRow};
pub use queries::{accuracy_queries, default_queries, RETRACE_EPS_SWEEP};
pub use summary::{summaries, Key};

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

#[cfg(test)]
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
