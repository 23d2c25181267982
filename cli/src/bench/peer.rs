//! `bench --peer embree`: the same rays through Embree 3 on the same CPU,
//! beside the compute backend's rows: first hit, all hits (multihit
//! sorted, Embree unsorted) and the N closest with culling. Embree is an
//! optional peer (the `embree` feature, libembree-dev): without it the
//! rows say so.

use super::{BenchRow, Protocol};
use multihit::peer::PeerQuery;
use multihit::query::{Backend, HitLayout, MaxHits, Method, Query, SortMode};
use multihit::rays::Rays;
use multihit::scene::Scene;

/// One compute row against Embree doing the same job.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PeerRow {
    pub scene: String,
    /// multihit's configuration (its row in `rows`).
    pub config: String,
    /// What Embree was asked: `first hit`, `all hits (unsorted)`, `N=4 closest, culled`.
    pub peer_query: String,
    /// multihit's median total GPU time, ms.
    pub multihit_ms: f64,
    /// Embree's median wall time on `threads` threads, ms; None when this
    /// multihit was built without Embree.
    pub embree_ms: Option<f64>,
    pub embree_threads: Option<usize>,
    /// Hits Embree reported (all hits: every candidate its filter saw).
    pub embree_hits: Option<u64>,
    /// Embree's time / multihit's: multihit's speed as a fraction of
    /// Embree's (above 1: faster).
    pub speed_vs_embree: Option<f64>,
}

/// The compute-backend queries the peer table needs, for a run to add.
pub fn peer_queries() -> Vec<Query> {
    let compute = |q: Query| Query {
        backend: Backend::Compute,
        ..q
    };
    vec![
        compute(Query::first_hit()),
        compute(Query {
            max_hits: MaxHits::All,
            ..Query::default()
        }),
        compute(Query {
            method: Method::Cull,
            max_hits: MaxHits::N(4),
            ..Query::default()
        }),
        compute(Query {
            method: Method::Cull,
            max_hits: MaxHits::N(1),
            ..Query::default()
        }),
    ]
}

/// The job Embree is given for a multihit query, if it has one.
fn peer_job(q: &Query) -> Option<(String, PeerQuery)> {
    if q.backend != Backend::Compute || q.layout != HitLayout::Aos {
        return None;
    }
    match (q.method, q.max_hits) {
        (Method::FirstHit, _) => Some(("first hit".into(), PeerQuery::FirstHit)),
        // Sorted on the device: host sorting's GPU time leaves its sort
        // out (its whole calls are in the end-to-end table).
        (Method::Gather, MaxHits::All)
            if matches!(q.sort, SortMode::Progressive | SortMode::PostPass)
                && q.retrace_eps.is_none() =>
        {
            Some(("all hits (unsorted)".into(), PeerQuery::AllHits))
        }
        (Method::Cull, MaxHits::N(n)) => {
            Some((format!("N={n} closest, culled"), PeerQuery::Closest(n)))
        }
        _ => None,
    }
}

/// Embree's rows for this scene's compute rows (`rows` may hold other
/// scenes), timed under the run's protocol on every core.
pub fn peer_rows(
    scene: &Scene,
    rays: &Rays,
    rows: &[BenchRow],
    protocol: Protocol,
) -> anyhow::Result<Vec<PeerRow>> {
    let mine: Vec<(&BenchRow, String, PeerQuery)> = rows
        .iter()
        .filter(|r| r.scene == scene.name)
        .filter_map(|r| peer_job(&r.query).map(|(name, job)| (r, name, job)))
        .collect();
    let timings = time_embree(scene, rays, &mine, protocol)?;
    Ok(mine
        .iter()
        .zip(timings)
        .map(|((r, name, _), t)| PeerRow {
            scene: scene.name.clone(),
            config: r.config.clone(),
            peer_query: name.clone(),
            multihit_ms: r.total_ms.median,
            embree_ms: t.map(|t| t.0),
            embree_threads: t.map(|t| t.1),
            embree_hits: t.map(|t| t.2),
            speed_vs_embree: t
                .filter(|_| r.total_ms.median > 0.0)
                .map(|t| t.0 / r.total_ms.median),
        })
        .collect())
}

type Timed = Option<(f64, usize, u64)>;

#[cfg(feature = "embree")]
fn time_embree(
    scene: &Scene,
    rays: &Rays,
    jobs: &[(&BenchRow, String, PeerQuery)],
    protocol: Protocol,
) -> anyhow::Result<Vec<Timed>> {
    use anyhow::Context as _;
    use multihit::peer::embree::Embree;
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let e = Embree::new(scene).with_context(|| format!("Embree, {}", scene.name))?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    // One timing per distinct job: several traversals share Embree's.
    let mut done: Vec<(String, (f64, usize, u64))> = Vec::new();
    let mut out = Vec::new();
    for (_, name, job) in jobs {
        if let Some((_, t)) = done.iter().find(|(n, _)| n == name) {
            out.push(Some(*t));
            continue;
        }
        let t = e.time(rays, *job, threads, protocol.warmup.max(1), protocol.frames)?;
        let t = (super::Spread::of(&t.frames_ms).median, t.threads, t.hits);
        done.push((name.clone(), t));
        out.push(Some(t));
    }
    Ok(out)
}

#[cfg(not(feature = "embree"))]
fn time_embree(
    _scene: &Scene,
    _rays: &Rays,
    jobs: &[(&BenchRow, String, PeerQuery)],
    _protocol: Protocol,
) -> anyhow::Result<Vec<Timed>> {
    Ok(vec![None; jobs.len()])
}
