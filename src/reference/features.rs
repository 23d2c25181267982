//! How many times a ray crosses a surface where it passes through (or
//! within f32 uncertainty of) an edge or vertex that triangles share,
//! decided from the geometry alone.
//!
//! Near a shared feature the driver may report every triangle there, or
//! some of them; the world counts what a ray displaced a little across
//! itself crosses. So the reference groups the candidates that the ray
//! meets near a feature they share (same instance and geometry, a shared
//! vertex index, the ray within `link` of the shared vertex or edge), then
//! casts displaced rays (16 directions at each of three radii up to
//! `eps_pos`, the distance within which f32 may decide either way) and
//! counts, per displaced ray, the group's triangles it meets from the front
//! and from the back. Per facing:
//! - never more than one: the facing's triangles are one crossing, required
//!   when every displaced ray meets one of them;
//! - sometimes two or more (a fold of one sheet over itself): each triangle
//!   is a crossing of its own, optional;
//! - a front and a back crossing that every displaced ray meets both or
//!   neither of are a silhouette touch: 0 or 2 hits, never 1 ([`Crossing::touch`]).
//!
//! Nothing here uses the GPU's merge rule: which reports the device folds
//! together is its business; the reference says what the world holds.

use super::triangle::{intersect, Candidate, PreparedRay};
use super::{Crossing, RefTriangle};
use glam::DVec3;

/// One candidate of one ray: the triangle, the test's result, its |Δt|
/// tolerance, and the ray meeting its front (d·n < 0 for the winding's
/// normal).
pub(super) struct Cand {
    pub tri: RefTriangle,
    pub c: Candidate,
    pub tol: f64,
    pub entering: bool,
}

/// Distances that decide grouping and sampling, and the ray's interval.
pub(super) struct Scales {
    pub eps_pos: f64,
    pub merge_eps: f64,
    pub eps_round: f64,
    /// Candidates closer than this to a shared feature are analysed
    /// together.
    pub link: f64,
    pub tmin: f64,
    pub tmax: f64,
    /// |d|.
    pub dl: f64,
}

/// Rays displaced by these fractions of `eps_pos`, in `DIRECTIONS` directions.
const RADII: [f64; 3] = [1.0 / 16.0, 0.25, 1.0];
const DIRECTIONS: usize = 16;
/// Below this |cos| a triangle is grazed: its facing and t are uncertain in f32.
const GRAZING_COS: f64 = 1e-3;

/// Distance from the line through `o` along the unit vector `dn` to the
/// segment [p, q] (p == q: to the point).
pub(super) fn line_segment_distance(o: DVec3, dn: DVec3, p: DVec3, q: DVec3) -> f64 {
    let w = p - o;
    let u = q - p;
    let wp = w - w.dot(dn) * dn;
    let up = u - u.dot(dn) * dn;
    let uu = up.dot(up);
    let s = if uu > 0.0 {
        (-wp.dot(up) / uu).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (wp + s * up).length()
}

/// The crossings of one ray from its candidates (sorted by t, then ids).
pub(super) fn crossings(o: DVec3, d: DVec3, cands: &[Cand], s: &Scales) -> Vec<Crossing> {
    let n = cands.len();
    let dn = d / s.dl;
    let near: Vec<bool> = cands
        .iter()
        .map(|k| !(k.c.inside && k.c.margin > s.link))
        .collect();
    // Union-find over near candidates meeting at a feature they share.
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for i in 0..n {
        if !near[i] {
            continue;
        }
        for j in i + 1..n {
            let (a, b) = (&cands[i].tri, &cands[j].tri);
            if !near[j] || a.inst != b.inst || a.geom != b.geom {
                continue;
            }
            let shared: Vec<usize> = (0..3).filter(|&k| b.vi.contains(&a.vi[k])).collect();
            if shared.is_empty() {
                continue;
            }
            let dist = if shared.len() == 3 {
                0.0
            } else {
                let v = a.v;
                line_segment_distance(o, dn, v[shared[0]], v[*shared.last().unwrap()])
            };
            if dist <= s.link {
                let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                parent[ri.max(rj)] = ri.min(rj);
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut group_of = vec![usize::MAX; n];
    for i in 0..n {
        let r = find(&mut parent, i);
        if group_of[r] == usize::MAX {
            group_of[r] = groups.len();
            groups.push(Vec::new());
        }
        groups[group_of[r]].push(i);
    }
    let mut out = Vec::new();
    let mut touches = 0u32;
    for g in &groups {
        if g.len() == 1 && !near[g[0]] {
            out.push(crossing(cands, g, true, s));
            continue;
        }
        // Per displaced ray: how many of the group's triangles it meets
        // from the front and from the back.
        let (u, v) = dn.any_orthonormal_pair();
        let mut counts = Vec::with_capacity(RADII.len() * DIRECTIONS);
        for r in RADII {
            for k in 0..DIRECTIONS {
                let a = (k as f64 + 0.5) * std::f64::consts::TAU / DIRECTIONS as f64;
                let off = (u * a.cos() + v * a.sin()) * (r * s.eps_pos);
                let pr = PreparedRay::new(o + off, d);
                let (mut front, mut back) = (0u32, 0u32);
                for &i in g {
                    let t = &cands[i].tri;
                    if intersect(&pr, t.v[0], t.v[1], t.v[2], 0.0).is_some_and(|c| c.inside) {
                        if cands[i].entering {
                            front += 1;
                        } else {
                            back += 1;
                        }
                    }
                }
                counts.push((front, back));
            }
        }
        let grazed = g.iter().any(|&i| cands[i].c.cos <= GRAZING_COS);
        let mut classes = Vec::new();
        for entering in [true, false] {
            let members: Vec<usize> = g
                .iter()
                .copied()
                .filter(|&i| cands[i].entering == entering)
                .collect();
            if members.is_empty() {
                continue;
            }
            let pick = |c: &(u32, u32)| if entering { c.0 } else { c.1 };
            let lo = counts.iter().map(pick).min().unwrap_or(0);
            let hi = counts.iter().map(pick).max().unwrap_or(0);
            if hi >= 2 {
                // A fold: which triangle is which crossing is not ours to say.
                for &i in &members {
                    let mut c = crossing(cands, &[i], false, s);
                    c.merge_certain = false;
                    out.push(c);
                }
                continue;
            }
            classes.push(out.len());
            out.push(crossing(cands, &members, lo >= 1, s));
        }
        // A silhouette touch: front and back met together or not at all.
        // Only where each side is one clean crossing: where f32 may keep
        // members apart, or they only chain through neighbours, the device
        // is not held to it.
        let clean = classes
            .iter()
            .all(|&ci| out[ci].clique && out[ci].merge_certain);
        if classes.len() == 2 && !grazed && clean {
            let both_seen = counts.iter().any(|c| c.0 == 1);
            if both_seen && counts.iter().all(|c| c.0 == c.1) {
                for &ci in &classes {
                    out[ci].touch = Some(touches);
                }
                touches += 1;
            }
        }
    }
    out.sort_by(|a, b| {
        a.t.total_cmp(&b.t)
            .then((a.inst, a.geom, a.prim).cmp(&(b.inst, b.geom, b.prim)))
    });
    out
}

/// One crossing with `members` (indices into `cands`, all one facing);
/// `met`: every displaced ray meets one of them (or the ray passes well
/// inside a lone triangle).
fn crossing(cands: &[Cand], members: &[usize], met: bool, s: &Scales) -> Crossing {
    let lowest = *members
        .iter()
        .min_by_key(|&&i| cands[i].tri.prim)
        .expect("a crossing has members");
    let interval = |i: usize| {
        let k = &cands[i];
        k.c.t > s.tmin + k.tol && k.c.t < s.tmax - k.tol
    };
    let required = met
        && members.iter().all(|&i| interval(i))
        && members
            .iter()
            .any(|&i| cands[i].c.inside && cands[i].c.cos > GRAZING_COS);
    let mut prims: Vec<(u32, f64)> = members
        .iter()
        .map(|&i| (cands[i].tri.prim, cands[i].c.t))
        .collect();
    prims.sort_by_key(|p| p.0);
    prims.dedup_by_key(|p| p.0);
    let tol = members.iter().map(|&i| cands[i].tol).fold(0.0, f64::max) + s.merge_eps;
    let clique = members.iter().all(|&i| {
        members
            .iter()
            .all(|&j| cands[i].tri.vi.iter().any(|v| cands[j].tri.vi.contains(v)))
    });
    // f32 error of each member's t (vertex rounding, amplified as the ray
    // grazes), against the members' spread in t: where it can exceed
    // merge_eps, the device may keep two members apart.
    let dt_f32 = members
        .iter()
        .map(|&i| s.eps_round * (1.0 + 1.0 / cands[i].c.cos.max(GRAZING_COS)) / s.dl)
        .fold(0.0, f64::max);
    let (t_lo, t_hi) = members
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &i| {
            (a.min(cands[i].c.t), b.max(cands[i].c.t))
        });
    let merge_certain = members.len() == 1 || t_hi - t_lo + 2.0 * dt_f32 <= s.merge_eps;
    let k = &cands[lowest];
    Crossing {
        t: k.c.t,
        inst: k.tri.inst,
        geom: k.tri.geom,
        prim: k.tri.prim,
        members: prims.iter().map(|p| p.0).collect(),
        member_t: prims.iter().map(|p| p.1).collect(),
        required,
        tol,
        clique,
        merge_certain,
        entering: k.entering,
        touch: None,
    }
}
