//! What a benchmark run measures: the paper's configurations per backend
//! and the speed-against-accuracy sweep.

use multihit::query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};
use multihit::verify::n_closest_queries;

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
            for sort in [SortMode::Progressive, SortMode::PostPass, SortMode::Host] {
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
