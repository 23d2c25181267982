//! The ratio tables printed after a run. Rows are found by a typed key
//! (backend, method, layout, sort, N) on the query itself, never by label
//! text, and every key the tables use is one `default_queries` measures
//! (a test holds them together), so a renamed label cannot blank a column.

use super::BenchRow;
use multihit::query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};

/// Which measured configuration a table cell reads: the default query
/// with these fields set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Key {
    pub backend: Backend,
    pub method: Method,
    pub layout: HitLayout,
    pub sort: SortMode,
    pub max_hits: MaxHits,
}

impl Key {
    const fn new(backend: Backend, method: Method, sort: SortMode, max_hits: MaxHits) -> Self {
        Self {
            backend,
            method,
            layout: HitLayout::Aos,
            sort,
            max_hits,
        }
    }

    /// The query the key names (everything else at its default).
    pub fn query(&self) -> Query {
        Query {
            backend: self.backend,
            method: self.method,
            layout: self.layout,
            sort: self.sort,
            max_hits: self.max_hits,
            ..Query::default()
        }
    }

    fn find<'a>(&self, rows: &'a [BenchRow], scene: &str) -> Option<&'a BenchRow> {
        let q = self.query();
        rows.iter().find(|r| r.scene == scene && r.query == q)
    }
}

use Backend::{Pipeline, RayQuery, Wgsl};
use Method::{Cull, Gather, NextHit};
use SortMode::{PostPass, Progressive};

const fn keep(b: Backend, n: u32) -> Key {
    Key::new(b, Gather, Progressive, MaxHits::N(n))
}
const fn cull(b: Backend, n: u32) -> Key {
    Key::new(b, Cull, Progressive, MaxHits::N(n))
}
const fn next(b: Backend, n: u32) -> Key {
    Key::new(b, NextHit, Progressive, MaxHits::N(n))
}
const fn all(b: Backend, sort: SortMode) -> Key {
    Key::new(b, Gather, sort, MaxHits::All)
}

/// The speed-up table: (heading, slower, faster); > 1 means the second is
/// faster.
pub const SPEEDUPS: [(&str, Key, Key); 10] = [
    ("cull N=1", keep(Pipeline, 1), cull(Pipeline, 1)),
    ("N=4", keep(Pipeline, 4), cull(Pipeline, 4)),
    ("N=16", keep(Pipeline, 16), cull(Pipeline, 16)),
    ("rq cull1", keep(RayQuery, 1), cull(RayQuery, 1)),
    ("N=4", keep(RayQuery, 4), cull(RayQuery, 4)),
    ("N=16", keep(RayQuery, 16), cull(RayQuery, 16)),
    (
        "rq/pipe",
        all(Pipeline, Progressive),
        all(RayQuery, Progressive),
    ),
    (
        "prog/post",
        all(Pipeline, PostPass),
        all(Pipeline, Progressive),
    ),
    // > 1: WGSL (naga) faster than the GLSL ray query, same algorithm.
    (
        "wgsl/rq",
        all(RayQuery, Progressive),
        all(Wgsl, Progressive),
    ),
    ("wgsl cl1", cull(RayQuery, 1), cull(Wgsl, 1)),
];

/// Exact next-hit against keep-N; < 1 means next-hit is slower.
pub const NEXT_HIT: [(&str, Key, Key); 6] = [
    ("N=1", keep(Pipeline, 1), next(Pipeline, 1)),
    ("N=4", keep(Pipeline, 4), next(Pipeline, 4)),
    ("N=16", keep(Pipeline, 16), next(Pipeline, 16)),
    ("rq N=1", keep(RayQuery, 1), next(RayQuery, 1)),
    ("N=4", keep(RayQuery, 4), next(RayQuery, 4)),
    ("N=16", keep(RayQuery, 16), next(RayQuery, 16)),
];

fn table(rows: &[BenchRow], title: &str, cells: &[(&str, Key, Key)]) -> String {
    use std::fmt::Write as _;
    let mut scenes: Vec<&str> = rows.iter().map(|r| r.scene.as_str()).collect();
    scenes.dedup();
    let mut s = format!("\n{title}\n{:<9}", "scene");
    for (h, _, _) in cells {
        let _ = write!(s, " {h:>9}");
    }
    s.push('\n');
    for sc in scenes {
        let _ = write!(s, "{sc:<9}");
        for (_, slow, fast) in cells {
            let ms = |k: &Key| k.find(rows, sc).map(|r| r.total_ms.median);
            let cell = match (ms(slow), ms(fast)) {
                (Some(a), Some(b)) if b > 0.0 => format!("{:.2}x", a / b),
                // Not measured here (a backend the device lacks).
                _ => "-".into(),
            };
            let _ = write!(s, " {cell:>9}");
        }
        s.push('\n');
    }
    s
}

/// The speed-up and next-hit tables.
pub fn summaries(rows: &[BenchRow]) -> String {
    table(
        rows,
        "speed-up (ratio of median GPU times; > 1: the second is faster):",
        &SPEEDUPS,
    ) + &table(
        rows,
        "exact next-hit vs keep-N (GPU time ratio; < 1: next-hit is slower):",
        &NEXT_HIT,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every cell reads a configuration the default run measures.
    #[test]
    fn every_key_is_measured_by_default() {
        let measured = super::super::default_queries(&[Pipeline, RayQuery, Wgsl, Backend::Compute]);
        for (h, a, b) in SPEEDUPS.iter().chain(&NEXT_HIT) {
            for k in [a, b] {
                assert!(
                    measured.contains(&k.query()),
                    "{h}: {} is not measured",
                    k.query().label()
                );
            }
        }
    }
}
