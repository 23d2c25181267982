//! The CPU reference on a scene's rays (all of them, or an even sample of
//! a large trace) and one number set per checked result: hit-by-hit
//! exactness and parity on closed shells. Shared by the stress report,
//! the benchmark's accuracy columns and tests.

use super::ReferenceRun;
use crate::hits::HitList;
use crate::query::{MaxHits, Query, SortMode};
use crate::rays::Rays;
use crate::reference::parity::scene_shells;
use crate::reference::{compare, CompareOptions, ParityOracle};
use crate::scene::topology::MeshShells;
use crate::scene::Scene;

/// How a result compares with the CPU reference on the checked rays.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct Accuracy {
    /// Rays compared (all, or an even sample; see [`ReferenceSample`]).
    pub checked_rays: usize,
    /// Rays whose hit list equals the reference's exactly.
    pub exact_percent: f64,
    /// Required crossings missing, hits the reference does not have, hits
    /// out of order, over the checked rays.
    pub missed: u64,
    pub extra: u64,
    pub out_of_order: u64,
    /// Largest |t - t_ref| of a matched hit.
    pub max_dt: f64,
    /// Parity on closed shells (all-hit queries): rays checked, rays where
    /// entries and exits do not alternate though the reference is certain,
    /// and those next to a crossing f32 may decide either way
    /// (`reference::parity`).
    #[serde(default)]
    pub parity_checked: usize,
    #[serde(default)]
    pub parity_failures: usize,
    #[serde(default)]
    pub parity_uncertain: usize,
}

/// The CPU reference for a scene's rays, on all of them or an even sample.
pub struct ReferenceSample {
    /// The checked rays' indices; `None`: every ray.
    pub indices: Option<Vec<usize>>,
    /// The checked rays.
    pub rays: Rays,
    pub run: ReferenceRun,
    /// The scene's shells, for the parity oracle.
    pub shells: Vec<MeshShells>,
}

impl ReferenceSample {
    /// Traces the reference for at most `max_rays` rays, evenly spaced.
    pub fn new(scene: &Scene, rays: &Rays, max_rays: usize) -> Self {
        let n = rays.len();
        let shells = scene_shells(scene);
        if n <= max_rays.max(1) {
            return Self {
                indices: None,
                rays: rays.clone(),
                run: ReferenceRun::new(scene, rays),
                shells,
            };
        }
        let k = max_rays.max(1);
        let indices: Vec<usize> = (0..k).map(|i| i * n / k).collect();
        let sample = Rays {
            rays: indices.iter().map(|&i| rays.rays[i]).collect(),
            image: None,
        };
        Self {
            run: ReferenceRun::new(scene, &sample),
            rays: sample,
            indices: Some(indices),
            shells,
        }
    }

    pub fn checked_rays(&self) -> usize {
        self.run.crossings.len()
    }

    /// Largest number of reference crossings of a checked ray.
    pub fn max_crossings(&self) -> usize {
        self.run.crossings.iter().map(Vec::len).max().unwrap_or(0)
    }

    /// Compares with every crossing: for all-hit queries a ray that
    /// overflowed its buffer counts the dropped hits as missed (the
    /// library's overflow rule keeps the closest, but the question here is
    /// what the caller got against what is there).
    pub fn check(&self, scene: &Scene, hits: &HitList, query: &Query) -> Accuracy {
        let opts = CompareOptions {
            merge: query.merge,
            sorted: query.method.always_sorted() || query.sort != SortMode::None,
        };
        let mut checked = match &self.indices {
            None => hits.clone(),
            Some(ix) => hits.select(ix),
        };
        if checked.max_hits == Some(MaxHits::All) {
            checked.capacity = u32::MAX;
            for s in &mut checked.stats {
                s.flags &= !crate::hits::RAY_OVERFLOWED;
            }
        }
        let c = compare(&checked, &self.run.crossings, opts);
        let oracle =
            ParityOracle::with_shells(scene, &self.shells, self.run.eps_pos, self.run.merge_eps);
        let p = oracle.check(&self.rays, &checked, Some(&self.run.crossings));
        Accuracy {
            checked_rays: c.rays,
            exact_percent: c.exact_percent(),
            missed: c.missed,
            extra: c.extra,
            out_of_order: c.order_errors,
            max_dt: c.max_dt,
            parity_checked: p.rays_checked,
            parity_failures: p.failures,
            parity_uncertain: p.uncertain,
        }
    }
}
