//! The parity oracle: it needs no engine and no merge rule. Along a ray, a
//! closed shell (`scene::topology`) is entered and left in turn: its hits,
//! taken as entries or exits by the side of the triangle the ray meets,
//! alternate, and a ray whose interval runs to infinity ends outside.
//!
//! Hits of one shell whose t agree within the crossing tolerance (a touch:
//! entry and exit at one point; a thin wall) may come in either order, so
//! such a tie group only needs to be possible in some order. Where the
//! check fails on a shell that the reference says f32 may decide either
//! way on this ray (an optional crossing: near an edge, grazing, a touch),
//! the failure is counted as uncertain, not as an error.

use super::Crossing;
use crate::hits::{Hit, HitList};
use crate::query::MaxHits;
use crate::rays::{Ray, Rays};
use crate::scene::topology::MeshShells;
use crate::scene::Scene;
use glam::DVec3;
use std::borrow::Cow;

/// Parity over a set of rays.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Parity {
    /// Scene instances, and those whose mesh is a closed solid.
    pub parts: usize,
    pub closed_parts: usize,
    /// Closed shells, over all instances.
    pub closed_shells: usize,
    /// Rays with a complete result and a hit on a closed shell.
    pub rays_checked: usize,
    /// Rays where a closed shell's entries and exits do not alternate, and
    /// the reference is certain of every crossing of that shell.
    pub failures: usize,
    /// The same where the reference marks a crossing of that shell as
    /// within f32 uncertainty.
    pub uncertain: usize,
    /// Up to 5 failing rays, described for a person.
    pub examples: Vec<String>,
}

impl Parity {
    pub fn ok(&self) -> bool {
        self.failures == 0
    }
}

/// What one ray's check found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RayParity {
    pub checked: bool,
    pub failed: bool,
    pub uncertain: bool,
}

/// The closed shells of a scene and the tolerances of its ties.
pub struct ParityOracle<'a> {
    scene: &'a Scene,
    shells: Cow<'a, [MeshShells]>,
    eps_pos: f64,
    merge_eps: f64,
}

/// Every mesh's shells (`MeshShells`), for [`ParityOracle::with_shells`].
pub fn scene_shells(scene: &Scene) -> Vec<MeshShells> {
    scene.meshes.iter().map(MeshShells::new).collect()
}

impl<'a> ParityOracle<'a> {
    /// `eps_pos` and `merge_eps` as the reference has them.
    pub fn new(scene: &'a Scene, eps_pos: f64, merge_eps: f64) -> Self {
        Self {
            scene,
            shells: Cow::Owned(scene_shells(scene)),
            eps_pos,
            merge_eps,
        }
    }

    /// The same with the shells found once before (`scene_shells`).
    pub fn with_shells(
        scene: &'a Scene,
        shells: &'a [MeshShells],
        eps_pos: f64,
        merge_eps: f64,
    ) -> Self {
        Self {
            scene,
            shells: Cow::Borrowed(shells),
            eps_pos,
            merge_eps,
        }
    }

    /// Counts of parts and shells, with nothing checked yet.
    pub fn summary(&self) -> Parity {
        let mesh = |i: &crate::scene::Instance| &self.shells[i.mesh];
        Parity {
            parts: self.scene.instances.len(),
            closed_parts: self
                .scene
                .instances
                .iter()
                .filter(|i| mesh(i).is_closed())
                .count(),
            closed_shells: self
                .scene
                .instances
                .iter()
                .map(|i| mesh(i).closed_shells())
                .sum(),
            ..Default::default()
        }
    }

    /// The closed shell (instance, shell) a hit lies on, if any.
    fn shell(&self, inst: u32, geom: u32, prim: u32) -> Option<(u32, u32)> {
        let i = self.scene.instances.get(inst as usize)?;
        let s = self.shells[i.mesh].closed_shell(geom, prim)?;
        Some((inst, s))
    }

    /// Whether the ray goes into the shell's solid at this hit, and the
    /// hit's |Δt| tolerance (as the reference's: eps_pos (2 + 1/cos) / |d|
    /// + merge_eps).
    fn side(&self, d: DVec3, h: &Hit, shell: u32) -> Option<(bool, f64)> {
        let [a, b, c] = self.scene.world_triangle(h.inst, h.geom, h.prim)?;
        let n = (b - a).cross(c - a);
        let (nl, dl) = (n.length(), d.length());
        if nl == 0.0 {
            return None;
        }
        let i = &self.scene.instances[h.inst as usize];
        // The world winding faces out where the mesh's does and the
        // transform keeps handedness.
        let outward = self.shells[i.mesh].outward[shell as usize]
            == (i.transform.matrix3.determinant() > 0.0);
        let cos = (n.dot(d) / (nl * dl)).abs();
        let tol = self.eps_pos * (2.0 + 1.0 / cos.max(1e-3)) / dl + self.merge_eps;
        Some(((n.dot(d) < 0.0) == outward, tol))
    }

    /// Checks one ray's hits (any order; complete, unless `complete` is
    /// false, when only alternation is checked). `reference`: its
    /// crossings, to tell uncertain failures from errors.
    pub fn check_ray(
        &self,
        ray: &Ray,
        hits: &[Hit],
        complete: bool,
        reference: Option<&[Crossing]>,
    ) -> RayParity {
        let d = DVec3::from(ray.dir.map(f64::from));
        // (shell, t, into, tol) for hits on closed shells.
        let mut on: Vec<((u32, u32), f64, bool, f64)> = hits
            .iter()
            .filter_map(|h| {
                let s = self.shell(h.inst, h.geom, h.prim)?;
                let (into, tol) = self.side(d, h, s.1)?;
                Some((s, h.t as f64, into, tol))
            })
            .collect();
        if on.is_empty() {
            return RayParity::default();
        }
        on.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let ends_outside = complete && ray.tmax.is_infinite();
        let mut out = RayParity {
            checked: true,
            ..Default::default()
        };
        let mut failed_shells = Vec::new();
        let mut s = 0;
        while s < on.len() {
            let mut e = s + 1;
            while e < on.len() && on[e].0 == on[s].0 {
                e += 1;
            }
            if !alternates(&on[s..e], ends_outside) {
                failed_shells.push(on[s].0);
            }
            s = e;
        }
        if failed_shells.is_empty() {
            return out;
        }
        // A crossing f32 may miss, or report by two members that it may
        // keep apart (see `Crossing::merge_certain`, `clique`).
        let uncertain = reference.is_some_and(|r| {
            r.iter().any(|c| {
                (!c.required || !c.merge_certain || !c.clique)
                    && c.members.iter().any(|&p| {
                        self.shell(c.inst, c.geom, p)
                            .is_some_and(|s| failed_shells.contains(&s))
                    })
            })
        });
        out.failed = !uncertain;
        out.uncertain = uncertain;
        out
    }

    /// Checks every complete ray of `hits` (all hits, not overflowed).
    pub fn check(
        &self,
        rays: &Rays,
        hits: &HitList,
        reference: Option<&[Vec<Crossing>]>,
    ) -> Parity {
        let mut p = self.summary();
        if hits.max_hits != Some(MaxHits::All) {
            return p;
        }
        for i in 0..hits.len().min(rays.rays.len()) {
            if hits.overflowed(i) {
                continue;
            }
            let r = self.check_ray(
                &rays.rays[i],
                hits.ray(i),
                true,
                reference.and_then(|x| x.get(i)).map(Vec::as_slice),
            );
            p.rays_checked += r.checked as usize;
            p.failures += r.failed as usize;
            p.uncertain += r.uncertain as usize;
            if r.failed && p.examples.len() < 5 {
                let show = |h: &Hit| format!("(t={:.7} i{} g{} p{})", h.t, h.inst, h.geom, h.prim);
                p.examples.push(format!(
                    "ray {i}: {}",
                    hits.ray(i).iter().map(show).collect::<Vec<_>>().join(" ")
                ));
            }
        }
        p
    }

    /// The reference's own crossings as hits (every crossing once, at its
    /// t), checked the same way: a self-test of the reference, which must
    /// alternate wherever it is certain.
    pub fn check_reference(&self, rays: &Rays, reference: &[Vec<Crossing>]) -> Parity {
        let mut p = self.summary();
        for (i, cs) in reference.iter().enumerate().take(rays.rays.len()) {
            let hits: Vec<Hit> = cs
                .iter()
                .map(|c| Hit {
                    t: c.t as f32,
                    prim: c.prim,
                    geom: c.geom,
                    inst: c.inst,
                    bary: [0.0; 2],
                })
                .collect();
            let r = self.check_ray(&rays.rays[i], &hits, true, Some(cs));
            p.rays_checked += r.checked as usize;
            p.failures += r.failed as usize;
            p.uncertain += r.uncertain as usize;
            if r.failed && p.examples.len() < 5 {
                p.examples.push(format!("ray {i}: {cs:?}"));
            }
        }
        p
    }
}

/// One shell's hits along the ray, sorted by t: whether some order of
/// each tie group (t within tolerance) alternates into and out of the
/// solid, from either side, ending outside when `ends_outside`.
fn alternates(hits: &[((u32, u32), f64, bool, f64)], ends_outside: bool) -> bool {
    // Possible states: [outside, inside].
    let mut can = [true, true];
    let mut s = 0;
    while s < hits.len() {
        let mut e = s + 1;
        while e < hits.len() && hits[e].1 - hits[e - 1].1 <= hits[e].3.max(hits[e - 1].3) {
            e += 1;
        }
        let into = hits[s..e].iter().filter(|h| h.2).count();
        let out = e - s - into;
        let mut next = [false, false];
        // From outside: into, out, into, ...: as many in as out, or one more.
        if can[0] {
            if into == out {
                next[0] = true;
            } else if into == out + 1 {
                next[1] = true;
            }
        }
        if can[1] {
            if out == into {
                next[1] = true;
            } else if out == into + 1 {
                next[0] = true;
            }
        }
        can = next;
        if !can[0] && !can[1] {
            return false;
        }
        s = e;
    }
    !ends_outside || can[0]
}

#[cfg(test)]
mod tests {
    use super::alternates;

    fn seq(s: &[(f64, bool)]) -> Vec<((u32, u32), f64, bool, f64)> {
        s.iter().map(|&(t, into)| ((0, 0), t, into, 0.01)).collect()
    }

    #[test]
    fn alternation_with_ties_and_ends() {
        assert!(alternates(&seq(&[(1.0, true), (2.0, false)]), true));
        // Starting inside: an exit first, fine.
        assert!(alternates(&seq(&[(1.0, false)]), true));
        // Two entries in a row, or ending inside.
        assert!(!alternates(
            &seq(&[(1.0, true), (2.0, true), (3.0, false)]),
            true
        ));
        assert!(!alternates(&seq(&[(1.0, true)]), true));
        assert!(alternates(&seq(&[(1.0, true)]), false));
        // A touch whose exit sorts first (equal t) still alternates.
        assert!(alternates(
            &seq(&[(1.0, false), (1.0, true), (2.0, true), (3.0, false)]),
            true
        ));
        // A touch's entry alone, before a wall: entry, entry, exit.
        assert!(!alternates(
            &seq(&[(1.0, true), (2.0, true), (3.0, false), (4.0, false)]),
            true
        ));
    }
}
