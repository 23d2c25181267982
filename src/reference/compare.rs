//! Hit-by-hit comparison of a GPU result with the reference.
//!
//! A GPU hit matches a reference crossing when instance and geometry agree,
//! its primitive is one of the crossing's members and |Δt| is within the
//! crossing's tolerance. Then:
//! - extra: a GPU hit matching no crossing (or a second hit for one crossing
//!   when merging, unless its members only chain through neighbours or f32
//!   may put them farther apart than merge_eps: `Crossing::merge_certain`);
//! - missed: a required crossing no GPU hit matched, among those the ray
//!   should have returned (all of them, or those clearly before the last
//!   returned hit when the ray's N slots are full), or one crossing of a
//!   silhouette touch without the other (`Crossing::touch`);
//! - order: consecutive GPU hits out of the library's order, or matched to
//!   crossings whose reference t go backwards by more than the tolerance.
//!   Crossings whose t agree within tolerance form a tie group in which
//!   f32 and f64 may order differently; that is not an error.

use super::Crossing;
use crate::hits::{Hit, HitList};
use crate::query::MaxHits;

/// How the GPU result was produced.
#[derive(Debug, Clone, Copy)]
pub struct CompareOptions {
    /// Merged edge/vertex duplicates (one hit per crossing).
    pub merge: bool,
    /// Hits are in ray order.
    pub sorted: bool,
}

/// Differences on one ray.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RayDiff {
    pub missed: u32,
    pub extra: u32,
    pub order: u32,
    pub max_dt: f64,
}

impl RayDiff {
    pub fn exact(&self) -> bool {
        self.missed == 0 && self.extra == 0 && self.order == 0
    }
}

/// Totals over all rays.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Comparison {
    pub rays: usize,
    pub exact_rays: usize,
    pub missed: u64,
    pub extra: u64,
    pub order_errors: u64,
    pub max_dt: f64,
    pub overflowed_rays: usize,
    pub gpu_hits: u64,
    /// Reference crossings, and how many of them f32 may decide either way.
    pub ref_crossings: u64,
    pub optional_crossings: u64,
    /// Crossings whose members f32 may keep apart when merging.
    pub uncertain_merges: u64,
    /// Up to 5 rays that differ, described for a person.
    pub examples: Vec<String>,
}

impl Comparison {
    pub fn exact(&self) -> bool {
        self.exact_rays == self.rays
    }

    pub fn exact_percent(&self) -> f64 {
        if self.rays == 0 {
            100.0
        } else {
            100.0 * self.exact_rays as f64 / self.rays as f64
        }
    }
}

/// Compares one ray. `full`: the GPU filled every slot the ray had, so only
/// crossings before its last hit are owed.
pub fn compare_ray(
    gpu: &[Hit],
    reference: &[Crossing],
    full: bool,
    opts: CompareOptions,
) -> RayDiff {
    let mut d = RayDiff::default();
    let mut used = vec![0u32; reference.len()];
    let mut seen_prims: Vec<(usize, u32)> = Vec::new();
    // Per GPU hit: the crossing it matched, and its member's t there.
    let mut matched: Vec<Option<(usize, f64)>> = Vec::with_capacity(gpu.len());
    for h in gpu {
        let member_t = |c: &Crossing| {
            if c.inst != h.inst || c.geom != h.geom {
                return None;
            }
            c.t_of(h.prim).filter(|t| (h.t as f64 - t).abs() <= c.tol)
        };
        let m = reference.iter().position(|c| member_t(c).is_some());
        match m {
            Some(ci)
                if (opts.merge
                    && used[ci] > 0
                    && reference[ci].clique
                    && reference[ci].merge_certain)
                    || seen_prims.contains(&(ci, h.prim)) =>
            {
                d.extra += 1;
                matched.push(None);
            }
            Some(ci) => {
                used[ci] += 1;
                seen_prims.push((ci, h.prim));
                let t = member_t(&reference[ci]).expect("matched");
                d.max_dt = d.max_dt.max((h.t as f64 - t).abs());
                matched.push(Some((ci, t)));
            }
            None => {
                d.extra += 1;
                matched.push(None);
            }
        }
    }
    let cut = if full {
        gpu.iter()
            .map(|h| h.t as f64)
            .fold(f64::NEG_INFINITY, f64::max)
    } else {
        f64::INFINITY
    };
    for (ci, c) in reference.iter().enumerate() {
        if c.required && used[ci] == 0 && c.t_last() < cut - c.tol {
            d.missed += 1;
        }
    }
    // A silhouette touch comes back as both of its crossings or neither:
    // one alone is an entry without its exit (or the reverse).
    for (ci, c) in reference.iter().enumerate() {
        let Some(id) = c.touch else { continue };
        let Some(cj) = (ci + 1..reference.len()).find(|&j| reference[j].touch == Some(id)) else {
            continue;
        };
        let owed = c.t_last().max(reference[cj].t_last()) < cut - c.tol.max(reference[cj].tol);
        if owed && (used[ci] > 0) != (used[cj] > 0) {
            d.missed += 1;
        }
    }
    if opts.sorted {
        for i in 1..gpu.len() {
            if gpu[i].less(&gpu[i - 1]) {
                d.order += 1;
                continue;
            }
            if let (Some((a, ta)), Some((b, tb))) = (matched[i - 1], matched[i]) {
                if tb < ta - (reference[a].tol + reference[b].tol) {
                    d.order += 1;
                }
            }
        }
    }
    d
}

/// Compares every ray of `gpu` with `reference`.
pub fn compare(gpu: &HitList, reference: &[Vec<Crossing>], opts: CompareOptions) -> Comparison {
    let mut c = Comparison {
        rays: gpu.len(),
        ..Default::default()
    };
    let none = Vec::new();
    for i in 0..gpu.len() {
        let hits = gpu.ray(i);
        // A ray the reference lacks has no crossings.
        let crossings = reference.get(i).unwrap_or(&none);
        let full = match gpu.max_hits {
            Some(MaxHits::N(n)) => hits.len() as u32 >= n,
            _ => gpu.overflowed(i),
        };
        let d = compare_ray(hits, crossings, full, opts);
        c.gpu_hits += hits.len() as u64;
        c.ref_crossings += crossings.len() as u64;
        c.optional_crossings += crossings.iter().filter(|x| !x.required).count() as u64;
        c.uncertain_merges += crossings.iter().filter(|x| !x.merge_certain).count() as u64;
        c.missed += d.missed as u64;
        c.extra += d.extra as u64;
        c.order_errors += d.order as u64;
        c.max_dt = c.max_dt.max(d.max_dt);
        c.overflowed_rays += gpu.overflowed(i) as usize;
        if d.exact() {
            c.exact_rays += 1;
        } else if c.examples.len() < 5 {
            let show = |h: &Hit| format!("(t={:.7} i{} g{} p{})", h.t, h.inst, h.geom, h.prim);
            let showc = |x: &Crossing| {
                format!(
                    "(t={:.7} i{} g{} p{:?}{})",
                    x.t,
                    x.inst,
                    x.geom,
                    x.members,
                    if x.required { "" } else { " optional" }
                )
            };
            c.examples.push(format!(
                "ray {i}: missed {} extra {} order {}\n  gpu: {}\n  ref: {}",
                d.missed,
                d.extra,
                d.order,
                hits.iter().map(show).collect::<Vec<_>>().join(" "),
                crossings.iter().map(showc).collect::<Vec<_>>().join(" ")
            ));
        }
    }
    c
}
