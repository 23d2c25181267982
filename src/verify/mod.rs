//! Verification: trace a ray set with every requested configuration and
//! compare each result with the CPU reference, hit by hit, and check
//! parity on closed shells; `stress` runs every method on the stress
//! scenes, `sample` checks one result on a reference sample.

mod sample;
pub mod stress;

pub use sample::{Accuracy, ReferenceSample};

use crate::error::Result;
use crate::hits::HitList;
use crate::query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};
use crate::rays::Rays;
use crate::reference::{
    compare, CompareOptions, Comparison, Crossing, Parity, ParityOracle, Reference,
};
use crate::scene::Scene;
use crate::tracer::Tracer;

/// Which configurations to run: the first-hit baseline plus every
/// combination of layout x sort x max hits.
#[derive(Debug, Clone)]
pub struct Configurations {
    pub backends: Vec<Backend>,
    /// Gather methods (`Gather`, `Cull`); the first-hit baseline is `first_hit`.
    pub methods: Vec<Method>,
    pub layouts: Vec<HitLayout>,
    pub sorts: Vec<SortMode>,
    pub max_hits: Vec<MaxHits>,
    /// The first-hit baseline: the pipeline's, and the closest-hit kernel
    /// of every other backend in `backends` that has one (not WGSL).
    pub first_hit: bool,
    /// Per-ray slots for `MaxHits::All`.
    pub capacity: u32,
    pub merge: bool,
    /// Epsilon re-trace's step (None: the tracer's default).
    pub retrace_eps: Option<f32>,
    /// Hit buffer sizing; exact applies to gathering, the rest stay fixed.
    pub output: crate::query::Output,
}

impl Default for Configurations {
    fn default() -> Self {
        Self {
            backends: vec![Backend::Pipeline],
            methods: vec![Method::Gather],
            layouts: vec![HitLayout::Aos, HitLayout::Soa],
            sorts: vec![
                SortMode::Progressive,
                SortMode::PostPass,
                SortMode::None,
                SortMode::Host,
            ],
            max_hits: vec![MaxHits::N(1), MaxHits::N(4), MaxHits::N(16), MaxHits::All],
            first_hit: true,
            capacity: Query::default().capacity,
            merge: true,
            retrace_eps: None,
            output: crate::query::Output::Fixed,
        }
    }
}

impl Configurations {
    pub fn queries(&self) -> Vec<Query> {
        let mut out = Vec::new();
        if self.first_hit {
            out.push(Query {
                merge: self.merge,
                ..Query::first_hit()
            });
            // Ray queries and the compute backend: their closest-hit kernel.
            for &backend in &self.backends {
                let q = Query {
                    backend,
                    merge: self.merge,
                    ..Query::first_hit()
                };
                if backend != Backend::Pipeline && q.validate().is_ok() {
                    out.push(q);
                }
            }
        }
        for &backend in &self.backends {
            for &method in &self.methods {
                for &layout in &self.layouts {
                    for &sort in &self.sorts {
                        for &max_hits in &self.max_hits {
                            let mut q = Query {
                                method,
                                backend,
                                layout,
                                sort,
                                max_hits,
                                capacity: self.capacity,
                                merge: self.merge,
                                retrace_eps: self.retrace_eps,
                                output: self.output,
                                ..Query::default()
                            };
                            if q.validate().is_err() {
                                q.output = crate::query::Output::Fixed;
                            }
                            // Culling needs an N; FirstHit is the baseline above;
                            // one-hit-per-traversal methods have no sort modes.
                            let dup = out.iter().any(|o: &Query| o.label() == q.label());
                            if q.validate().is_ok() && method != Method::FirstHit && !dup {
                                out.push(q);
                            }
                        }
                    }
                }
            }
        }
        out
    }
}

/// One configuration's outcome on one scene and ray set.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VerifyRow {
    pub scene: String,
    /// What the rays were: `camera 128x128`, `grid stress`, a file name.
    pub rays: String,
    pub config: String,
    pub query: Query,
    /// Tolerances: |dt| <= eps_pos * (2 + 1/cos) / |d| + merge_eps.
    pub eps_pos: f64,
    pub merge_eps: f64,
    #[serde(flatten)]
    pub comparison: Comparison,
    /// Entries and exits alternating on closed shells (all-hit queries).
    pub parity: Option<Parity>,
}

impl VerifyRow {
    /// Hit by hit as the reference, and parity kept wherever the reference
    /// is certain.
    pub fn exact(&self) -> bool {
        self.comparison.exact() && self.parity.as_ref().map_or(true, Parity::ok)
    }

    /// Whether this row's method must be exact (epsilon re-trace need not).
    pub fn must_be_exact(&self) -> bool {
        self.query.method.is_exact()
    }
}

/// Reference crossings of one scene's rays, traced once and shared by
/// every configuration.
pub struct ReferenceRun {
    pub crossings: Vec<Vec<Crossing>>,
    /// The position tolerance (scene scale x 2^-17) and merge tolerance used.
    pub eps_pos: f64,
    pub merge_eps: f64,
}

impl ReferenceRun {
    pub fn new(scene: &Scene, rays: &Rays) -> Self {
        let r = Reference::new(scene);
        Self {
            crossings: r.trace(rays),
            eps_pos: r.eps_pos,
            merge_eps: r.merge_eps,
        }
    }
}

/// Traces `rays` with `query` and compares the result with the reference,
/// and, for all-hit queries, checks parity on the closed shells.
pub fn verify_one(
    tracer: &Tracer,
    rays: &Rays,
    reference: &ReferenceRun,
    oracle: &ParityOracle,
    query: &Query,
) -> Result<(Comparison, Option<Parity>)> {
    let hits = tracer.trace(rays, query)?;
    Ok(check_one(rays, &hits, reference, oracle, query))
}

/// `hits` (of `rays` traced at `query`) against the reference, and the
/// parity oracle for all-hit queries.
pub fn check_one(
    rays: &Rays,
    hits: &HitList,
    reference: &ReferenceRun,
    oracle: &ParityOracle,
    query: &Query,
) -> (Comparison, Option<Parity>) {
    let comparison = compare(
        hits,
        &reference.crossings,
        CompareOptions {
            merge: query.merge,
            sorted: query.method.always_sorted() || query.sort != SortMode::None,
        },
    );
    let parity = (query.max_hits == MaxHits::All)
        .then(|| oracle.check(rays, hits, Some(&reference.crossings)));
    (comparison, parity)
}

/// The N-closest methods compared at each of `ns` (keep-N, culling, exact
/// next-hit), then epsilon re-trace at N = 16, on one backend.
pub fn n_closest_queries(backend: Backend, ns: &[u32]) -> Vec<Query> {
    let mut out = Vec::new();
    for method in [Method::Gather, Method::Cull, Method::NextHit] {
        for &n in ns {
            out.push(Query {
                backend,
                method,
                max_hits: MaxHits::N(n),
                ..Query::default()
            });
        }
    }
    out.push(Query {
        backend,
        method: Method::EpsRetrace,
        max_hits: MaxHits::N(16),
        ..Query::default()
    });
    out
}
