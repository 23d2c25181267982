//! Host sorting ([`SortMode::Host`]): the kernel appends each ray's
//! candidates as they arrive; here, as they are read back, each ray's are
//! put in ray order, repeats dropped and duplicate crossings merged by the
//! rules the device's insertion applies (`same_crossing` and
//! `same_report` in shaders/include/insert.glsl; docs/semantics.md), so the
//! hits are those of the progressive sort.

use super::*;
use glam::DVec3;

/// What merging a launch's candidates needs: its rays (in launch order),
/// the scene the keys name, and the query's merge rules as the kernel had
/// them (its push constants' flags and tolerance).
pub(super) struct HostMerge<'a> {
    pub rays: &'a [crate::Ray],
    pub scene: &'a Scene,
    /// `FLAG_MERGE`: duplicate crossings are merged.
    pub merge: bool,
    /// `FLAG_REPEATS`: a triangle may be reported twice (spatial splits).
    pub repeats: bool,
    pub eps: f32,
}

/// Whether `a` comes before `b` in the library's order.
fn before(a: &Hit, b: &Hit) -> bool {
    a.t < b.t || (a.t == b.t && (a.inst, a.geom, a.prim) < (b.inst, b.geom, b.prim))
}

/// `hits` in the library's order: t, then (instance, geometry, primitive),
/// the records' key order, by an insertion sort: traversal meets a ray's
/// candidates roughly near to far (on m35 at 512x512, 331,108 inversions
/// among 364,900 candidates of rays with two or more). Returns how many
/// records it moved (the sort's swaps). Sorting by t alone and then each
/// run of equal t by ids took 1.3x the time.
fn sort_hits(hits: &mut [Hit]) -> u32 {
    let mut moves = 0;
    for i in 1..hits.len() {
        let h = hits[i];
        let mut j = i;
        while j > 0 && before(&h, &hits[j - 1]) {
            hits[j] = hits[j - 1];
            j -= 1;
        }
        moves += (i - j) as u32;
        hits[j] = h;
    }
    moves
}

fn same_report(a: &Hit, b: &Hit) -> bool {
    a.t == b.t && (a.inst, a.geom, a.prim) == (b.inst, b.geom, b.prim)
}

fn max_abs(p: DVec3) -> f64 {
    p.abs().max_element()
}

/// Distance from the line through `o` along the unit vector `dn` to the
/// segment [p, q] (insert.glsl's `line_segment_distance`). The reference
/// has its own (src/reference/features.rs): the oracle shares no code with
/// the path it checks.
fn line_segment_distance(o: DVec3, dn: DVec3, p: DVec3, q: DVec3) -> f64 {
    let (w, u) = (p - o, q - p);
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

impl HostMerge<'_> {
    /// Whether hits `e` and `h` of `ray` are one crossing of one surface:
    /// insert.glsl's `same_crossing` (there in f32, here in f64 from the
    /// same f32 data; the tolerance's f32 rounding term covers the gap).
    fn same_crossing(&self, ray: &crate::Ray, e: &Hit, h: &Hit) -> bool {
        if !self.merge || (e.t - h.t).abs() > self.eps {
            return false;
        }
        if (e.inst, e.geom) != (h.inst, h.geom) {
            return false;
        }
        let Some(inst) = self.scene.instances.get(h.inst as usize) else {
            return false;
        };
        let Some(g) = self.scene.meshes[inst.mesh].geometries.get(h.geom as usize) else {
            return false;
        };
        let (Some(a), Some(b)) = (
            g.triangles.get(e.prim as usize),
            g.triangles.get(h.prim as usize),
        ) else {
            return false;
        };
        // a's corners that b has too.
        let both = a.map(|v| b.contains(&v));
        if !both.iter().any(|&s| s) {
            return false;
        }
        let world = |v: u32| {
            let p = g.positions[v as usize];
            inst.transform
                .transform_point3(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        };
        let (a0, a1, a2) = (world(a[0]), world(a[1]), world(a[2]));
        let (b0, b1, b2) = (world(b[0]), world(b[1]), world(b[2]));
        let dir = DVec3::new(ray.dir[0] as f64, ray.dir[1] as f64, ray.dir[2] as f64);
        let org = DVec3::new(
            ray.origin[0] as f64,
            ray.origin[1] as f64,
            ray.origin[2] as f64,
        );
        let fa = dir.dot((a1 - a0).cross(a2 - a0));
        let fb = dir.dot((b1 - b0).cross(b2 - b0));
        if fa == 0.0 || fb == 0.0 || (fa < 0.0) != (fb < 0.0) {
            return false;
        }
        if both.iter().all(|&s| s) {
            return true;
        }
        // The shared feature: from a's first shared corner to its last.
        let corners = [a0, a1, a2];
        let first = both.iter().position(|&s| s).expect("a shared corner");
        let last = both.iter().rposition(|&s| s).expect("a shared corner");
        let (p, q) = (corners[first], corners[last]);
        let dl = dir.length();
        let dist = line_segment_distance(org, dir / dl, p, q);
        let mag = max_abs(org).max(max_abs(p)).max(max_abs(q));
        dist <= self.eps as f64 * dl + mag * 9.5367431640625e-7
    }

    /// Ray `ray`'s candidates in `hits`, in arrival order, become its hits:
    /// sorted, repeats dropped, each crossing's reports merged into its
    /// lowest (instance, geometry, primitive) report, in `hits[..n]`;
    /// returns n and the records the sort moved. In ray order every
    /// stored hit lies at or before the candidate, so the merge looks back
    /// only (the device's insertion looks both ways, as its candidates
    /// arrive in any order).
    pub fn merge_ray(&self, ray: &crate::Ray, hits: &mut [Hit]) -> (usize, u32) {
        // Most rays: candidates met in ray order, each more than eps past
        // the one before, so no repeat, no tie and no merge.
        if hits.windows(2).all(|w| w[1].t - w[0].t > self.eps) {
            return (hits.len(), 0);
        }
        let moves = sort_hits(hits);
        let mut n = 1;
        let mut prev = hits[0];
        for i in 1..hits.len() {
            let h = hits[i];
            let repeat = self.repeats && same_report(&prev, &h);
            prev = h;
            if repeat {
                continue;
            }
            // Past every stored hit by more than eps: no crossing to join.
            if h.t - hits[n - 1].t > self.eps {
                hits[n] = h;
                n += 1;
                continue;
            }
            // The stored hit of h's crossing: within eps before it.
            let mut m = None;
            for k in (0..n).rev() {
                if hits[k].t < h.t - self.eps {
                    break;
                }
                if self.same_crossing(ray, &hits[k], &h) {
                    m = Some(k);
                    break;
                }
            }
            if let Some(k) = m {
                // Keep the lowest primitive id's record, as the device
                // does; h (the later in ray order) then goes last.
                if hits[k].prim <= h.prim {
                    continue;
                }
                hits.copy_within(k + 1..n, k);
                n -= 1;
            }
            hits[n] = h;
            n += 1;
        }
        (n, moves)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Geometry, Instance, Mesh};

    /// The unit square at z = 0 as two triangles sharing the diagonal from
    /// (0, 0) to (1, 1), facing +z; a third at z = -1; and the second's
    /// back face (its vertices in the other order: a wall of no thickness).
    fn square() -> Scene {
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, -1.0],
            [1.0, 1.0, -1.0],
            [1.0, 0.0, -1.0],
        ];
        let tris = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [0, 3, 2]];
        Scene::new(
            "square",
            vec![Mesh {
                name: "square".into(),
                geometries: vec![Geometry::new(&p, &tris).unwrap()],
            }],
            vec![Instance {
                name: "square".into(),
                mesh: 0,
                transform: glam::DAffine3::IDENTITY,
            }],
        )
        .unwrap()
    }

    fn hit(t: f32, prim: u32) -> Hit {
        Hit {
            t,
            prim,
            geom: 0,
            inst: 0,
            bary: [0.25, prim as f32],
        }
    }

    fn merged(scene: &Scene, ray: crate::Ray, cands: &[Hit], merge: bool) -> Vec<Hit> {
        let rays = [ray];
        let m = HostMerge {
            rays: &rays,
            scene,
            merge,
            repeats: true,
            eps: 1e-4,
        };
        let mut v = cands.to_vec();
        let (n, _) = m.merge_ray(&rays[0], &mut v);
        v.truncate(n);
        v
    }

    #[test]
    fn the_reports_of_one_crossing_of_a_shared_edge_become_its_lowest_id() {
        let scene = square();
        // Down through the diagonal: both triangles report the crossing,
        // in either order, the second one twice (a split triangle's
        // repeat); the third triangle is a separate crossing further on.
        let ray = crate::Ray::new([0.5, 0.5, 1.0], [0.0, 0.0, -1.0]);
        for cands in [
            [hit(2.0, 2), hit(1.0, 1), hit(1.0, 0), hit(1.0, 1)],
            [hit(1.0, 0), hit(1.0, 1), hit(1.0, 1), hit(2.0, 2)],
            [hit(1.0, 1), hit(2.0, 2), hit(1.0, 1), hit(1.00001, 0)],
        ] {
            let got = merged(&scene, ray, &cands, true);
            let ids: Vec<(f32, u32)> = got.iter().map(|h| (h.t, h.prim)).collect();
            let first_t = cands.iter().find(|h| h.prim == 0).unwrap().t;
            assert_eq!(ids, vec![(first_t, 0), (2.0, 2)], "{cands:?}");
            // The kept record is the lowest id's own, barycentrics and all.
            assert_eq!(got[0].bary, [0.25, 0.0]);
        }
        // Without merging every report stays, repeats still dropped, in
        // the library's order (t, then the ids).
        let got = merged(
            &scene,
            ray,
            &[hit(2.0, 2), hit(1.0, 1), hit(1.0, 0), hit(1.0, 1)],
            false,
        );
        let ids: Vec<(f32, u32)> = got.iter().map(|h| (h.t, h.prim)).collect();
        assert_eq!(ids, vec![(1.0, 0), (1.0, 1), (2.0, 2)]);
    }

    #[test]
    fn reports_far_from_their_shared_feature_or_facing_apart_stay_apart() {
        let scene = square();
        // Through (0.9, 0.1): inside triangle 0 only, far from the shared
        // diagonal; a report of triangle 1 within merge_eps in t (an f32
        // accident) is a crossing of its own.
        let ray = crate::Ray::new([0.9, 0.1, 1.0], [0.0, 0.0, -1.0]);
        let got = merged(&scene, ray, &[hit(1.0, 1), hit(1.0, 0)], true);
        assert_eq!(got.len(), 2);
        // The two faces of a wall share every vertex but face apart: an
        // entry and an exit, two crossings at one t.
        let ray = crate::Ray::new([0.2, 0.7, 1.0], [0.0, 0.0, -1.0]);
        let got = merged(&scene, ray, &[hit(1.0, 3), hit(1.0, 1)], true);
        let ids: Vec<u32> = got.iter().map(|h| h.prim).collect();
        assert_eq!(ids, vec![1, 3]);
        // And one face reported twice by two leaves is one crossing.
        let got = merged(&scene, ray, &[hit(1.0, 1), hit(1.0, 3), hit(1.0, 1)], true);
        assert_eq!(got.iter().map(|h| h.prim).collect::<Vec<_>>(), vec![1, 3]);
    }

    #[test]
    fn candidates_met_near_to_far_are_left_as_they_are() {
        let scene = square();
        let ray = crate::Ray::new([0.9, 0.1, 1.0], [0.0, 0.0, -1.0]);
        let rays = [ray];
        let m = HostMerge {
            rays: &rays,
            scene: &scene,
            merge: true,
            repeats: true,
            eps: 1e-4,
        };
        let mut v = vec![hit(1.0, 0), hit(2.0, 2)];
        assert_eq!(m.merge_ray(&ray, &mut v), (2, 0));
        let mut v = vec![hit(2.0, 2), hit(1.0, 0)];
        assert_eq!(m.merge_ray(&ray, &mut v), (2, 1));
        assert_eq!((v[0].prim, v[1].prim), (0, 2));
    }
}
