//! The stress runs behind the stability report: every method on every stress scene
//! (`builtin:stress-*`), against the reference, with parity checks on
//! closed shells (`reference::parity`). Exact methods must be exact; ε re-trace and capped
//! buffers show where they break.

use super::{n_closest_queries, Accuracy, ReferenceSample};
use crate::error::Result;
use crate::query::{Backend, MaxHits, Query, SortMode};
use crate::scene::StressCase;
use crate::tracer::Tracer;

/// One method on one stress scene.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StabilityRow {
    pub scene: String,
    pub config: String,
    pub query: Query,
    pub rays: usize,
    pub accuracy: Accuracy,
    pub overflowed_rays: usize,
    /// Rays whose hits on a closed shell were checked (all-hit rows that did
    /// not overflow), and on how many of them a shell's entries and exits
    /// did not alternate where the reference is certain of its crossings
    /// (`reference::parity`).
    pub parity_checked: usize,
    pub parity_errors: usize,
    /// Whether this method promises the reference's answer here.
    pub must_be_exact: bool,
}

impl StabilityRow {
    pub fn ok(&self) -> bool {
        !self.must_be_exact || (self.accuracy.exact_percent == 100.0 && self.parity_errors == 0)
    }
}

/// The methods the report runs on a stress scene whose deepest ray has
/// `deepest` crossings: all-hit gathering with room for every hit
/// (progressive and post-pass), keep-N, culling and next-hit for N in
/// {1, 16} on each backend, the first-hit baseline, and the inexact ones:
/// ε re-trace (N = 16) and an all-hit buffer capped at half the deepest ray.
pub fn stress_queries(backends: &[Backend], deepest: usize) -> Vec<Query> {
    let room = (deepest as u32 + 1)
        .next_power_of_two()
        .max(Query::default().capacity);
    let mut out = vec![Query::first_hit()];
    let mut push = |q: Query| {
        if q.validate().is_ok() && !out.contains(&q) {
            out.push(q);
        }
    };
    for &backend in backends {
        for sort in [SortMode::Progressive, SortMode::PostPass] {
            push(Query {
                backend,
                sort,
                capacity: room,
                ..Query::default()
            });
        }
        // Host sorting's slots hold candidates: every report of a crossing
        // at a shared vertex, up to a fan's worth each.
        push(Query {
            backend,
            sort: SortMode::Host,
            capacity: room.saturating_mul(8).min(crate::query::MAX_SLOTS_PER_RAY),
            ..Query::default()
        });
        for q in n_closest_queries(backend, &[1, 16]) {
            push(q);
        }
        if deepest >= 2 {
            push(Query {
                backend,
                capacity: (deepest / 2) as u32,
                ..Query::default()
            });
        }
    }
    out
}

/// Runs `queries` on one stress case; `each` is told every configuration
/// before it runs (progress).
pub fn run_case(
    tracer: &Tracer,
    case: &StressCase,
    reference: &ReferenceSample,
    queries: &[Query],
    mut each: impl FnMut(&Query),
) -> Result<Vec<StabilityRow>> {
    let mut rows = Vec::with_capacity(queries.len());
    for q in queries {
        each(q);
        let hits = tracer.trace(&case.rays, q)?;
        let accuracy = reference.check(&case.scene, &hits, q);
        let capped =
            q.max_hits == MaxHits::All && (q.capacity as usize) < reference.max_crossings();
        rows.push(StabilityRow {
            scene: case.scene.name.clone(),
            config: q.label(),
            query: q.clone(),
            rays: hits.len(),
            accuracy,
            overflowed_rays: hits.overflowed_rays(),
            parity_checked: accuracy.parity_checked,
            parity_errors: accuracy.parity_failures,
            must_be_exact: q.method.is_exact() && !capped,
        });
    }
    Ok(rows)
}
