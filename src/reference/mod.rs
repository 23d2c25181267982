//! The exact CPU reference, independent of everything GPU: world-space
//! triangles in f64, its own BVH, the watertight test, every crossing of
//! every ray, merged and ordered by the same rules the library documents.
//!
//! Each crossing also says whether f32 arithmetic must find it (`required`):
//! a ray passing within `eps_pos` of a triangle's boundary, or grazing it,
//! may be decided either way by any correct f32 intersector, so such a
//! crossing may be present or absent, but nothing else may differ.

mod bvh;
mod compare;
mod triangle;

pub use compare::{compare, compare_ray, CompareOptions, Comparison, RayDiff};
pub use triangle::{intersect, Candidate, PreparedRay};

use crate::rays::{Ray, Rays};
use crate::scene::Scene;
use glam::DVec3;

/// One triangle in world space with its ids and welded vertex indices.
#[derive(Debug, Clone, Copy)]
struct RefTriangle {
    v: [DVec3; 3],
    vi: [u32; 3],
    inst: u32,
    geom: u32,
    prim: u32,
}

/// One crossing of one surface: the triangles of one geometry that the ray
/// meets at (nearly) one t at a shared edge or vertex.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Crossing {
    /// t of the lowest-id member (the one the library reports when merging).
    pub t: f64,
    pub inst: u32,
    pub geom: u32,
    /// The lowest member primitive id.
    pub prim: u32,
    /// Every member primitive, ascending.
    pub members: Vec<u32>,
    /// False where f32 may legitimately miss it (near an edge, grazing, at tmin/tmax).
    pub required: bool,
    /// |Δt| allowed against this crossing.
    pub tol: f64,
    /// Every pair of members shares a vertex (an edge or vertex of a clean
    /// mesh). When false the members only chain through neighbours (slivers
    /// in CAD meshes); greedy merging in any-hit order may then keep more
    /// than one of them, each a distinct member.
    pub clique: bool,
    /// Its members' t lie within merge_eps of each other by a margin f32
    /// rounding cannot close (`Reference::eps_round`). When false, an f32
    /// intersector may see two members farther apart than merge_eps (a
    /// grazing member's t moves by eps_round / cos) and keep both.
    pub merge_certain: bool,
}

/// The reference for one scene.
pub struct Reference {
    tris: Vec<RefTriangle>,
    bvh: bvh::Bvh,
    /// Distance within which f32 may misjudge inside/outside.
    pub eps_pos: f64,
    /// Same-surface merge tolerance in t (the library's default).
    pub merge_eps: f64,
    /// Rounding of a world-space coordinate in f32 (4 ulps of the largest):
    /// moves a triangle's t by eps_round / cos, which decides whether two
    /// members of a crossing are within merge_eps on the GPU.
    pub eps_round: f64,
}

impl Reference {
    pub fn new(scene: &Scene) -> Self {
        let scale = scene.scale();
        let mut tris = Vec::with_capacity(scene.instance_triangle_count());
        for (ii, inst) in scene.instances.iter().enumerate() {
            for (gi, g) in scene.meshes[inst.mesh].geometries.iter().enumerate() {
                let world: Vec<DVec3> = g
                    .positions
                    .iter()
                    .map(|p| {
                        inst.transform
                            .transform_point3(DVec3::from(p.map(f64::from)))
                    })
                    .collect();
                for (pi, t) in g.triangles.iter().enumerate() {
                    tris.push(RefTriangle {
                        v: t.map(|i| world[i as usize]),
                        vi: *t,
                        inst: ii as u32,
                        geom: gi as u32,
                        prim: pi as u32,
                    });
                }
            }
        }
        // f32 position error: relative to the scene's size, plus the
        // rounding of coordinates at their magnitude (2^-24 relative, with
        // room for the few operations of a ray/triangle test).
        let (lo, hi) = scene.bounds();
        let magnitude = lo.abs().max(hi.abs()).max_element();
        let eps_pos = (hi - lo).length() * (-17f64).exp2() + magnitude * (-20f64).exp2();
        let boxes: Vec<_> = tris
            .iter()
            .map(|t| {
                (
                    t.v[0].min(t.v[1]).min(t.v[2]),
                    t.v[0].max(t.v[1]).max(t.v[2]),
                )
            })
            .collect();
        let bvh = bvh::Bvh::new(&boxes, 2.0 * eps_pos);
        Self {
            tris,
            bvh,
            eps_pos,
            eps_round: magnitude * (-21f64).exp2(),
            // The GPU default, rounded to f32 as the GPU sees it.
            merge_eps: (scale * (-17f64).exp2()) as f32 as f64,
        }
    }

    /// Every crossing of one ray, in (t, inst, geom, prim) order.
    pub fn trace_ray(&self, ray: &Ray) -> Vec<Crossing> {
        let o = DVec3::from(ray.origin.map(f64::from));
        let d = DVec3::from(ray.dir.map(f64::from));
        let (tmin, tmax) = (ray.tmin as f64, ray.tmax as f64);
        let pr = PreparedRay::new(o, d);
        let dl = d.length();
        let mut cands: Vec<(RefTriangle, Candidate, f64)> = Vec::new();
        let slack = self.eps_pos;
        let far = if tmax.is_finite() {
            tmax + 1e3 * slack / dl
        } else {
            f64::INFINITY
        };
        self.bvh
            .visit(o, d, (tmin - 1e3 * slack / dl).max(0.0), far, |i| {
                let tri = self.tris[i as usize];
                if let Some(c) = intersect(&pr, tri.v[0], tri.v[1], tri.v[2], slack) {
                    // t error of f32 grows as the ray grazes the plane.
                    let tol = self.eps_pos * (2.0 + 1.0 / c.cos.max(1e-3)) / dl;
                    if c.t > tmin - tol && c.t < tmax + tol {
                        cands.push((tri, c, tol));
                    }
                }
            });
        cands.sort_by(|a, b| {
            a.1.t
                .total_cmp(&b.1.t)
                .then((a.0.inst, a.0.geom, a.0.prim).cmp(&(b.0.inst, b.0.geom, b.0.prim)))
        });
        // Group same-surface duplicates: same instance and geometry, sharing a
        // vertex, |Δt| <= merge_eps (union-find over a sliding window).
        let n = cands.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(p: &mut [usize], mut i: usize) -> usize {
            while p[i] != i {
                p[i] = p[p[i]];
                i = p[i];
            }
            i
        }
        for i in 0..n {
            for j in i + 1..n {
                if cands[j].1.t - cands[i].1.t > self.merge_eps {
                    break;
                }
                let (a, b) = (&cands[i].0, &cands[j].0);
                if a.inst == b.inst && a.geom == b.geom && a.vi.iter().any(|v| b.vi.contains(v)) {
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
        let mut out: Vec<Crossing> = groups
            .into_iter()
            .map(|g| {
                let lowest = *g.iter().min_by_key(|&&i| cands[i].0.prim).unwrap();
                let robust = |i: usize| {
                    let (_, c, tol) = &cands[i];
                    c.inside
                        && c.margin > self.eps_pos
                        && c.cos > 1e-3
                        && c.t > tmin + tol
                        && c.t < tmax - tol
                };
                // At a shared edge or vertex inside the surface, a watertight
                // intersector must report at least one member: test that rays
                // moved a little across the ray in eight directions all still
                // hit a member (false on the mesh's boundary, at folds and
                // silhouettes, and on triangles smaller than the offset).
                let covered = g
                    .iter()
                    .any(|&i| cands[i].1.inside && cands[i].1.cos > 1e-3)
                    && g.iter().all(|&i| {
                        cands[i].1.t > tmin + cands[i].2 && cands[i].1.t < tmax - cands[i].2
                    })
                    && self.surrounded(o, d, g.iter().map(|&i| &cands[i].0));
                let required = g.iter().any(|&i| robust(i)) || covered;
                let mut members: Vec<u32> = g.iter().map(|&i| cands[i].0.prim).collect();
                members.sort_unstable();
                let tol = g.iter().map(|&i| cands[i].2).fold(0.0, f64::max) + self.merge_eps;
                let clique = g.iter().all(|&i| {
                    g.iter()
                        .all(|&j| cands[i].0.vi.iter().any(|v| cands[j].0.vi.contains(v)))
                });
                // f32 error of each member's t (vertex rounding, amplified
                // as the ray grazes), against the group's spread in t.
                let dt_f32 = g
                    .iter()
                    .map(|&i| self.eps_round * (1.0 + 1.0 / cands[i].1.cos.max(1e-3)) / dl)
                    .fold(0.0, f64::max);
                let (t_lo, t_hi) = g
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &i| {
                        (a.min(cands[i].1.t), b.max(cands[i].1.t))
                    });
                let merge_certain = g.len() == 1 || t_hi - t_lo + 2.0 * dt_f32 <= self.merge_eps;
                Crossing {
                    t: cands[lowest].1.t,
                    inst: cands[lowest].0.inst,
                    geom: cands[lowest].0.geom,
                    prim: cands[lowest].0.prim,
                    members,
                    required,
                    tol,
                    clique,
                    merge_certain,
                }
            })
            .collect();
        out.sort_by(|a, b| {
            a.t.total_cmp(&b.t)
                .then((a.inst, a.geom, a.prim).cmp(&(b.inst, b.geom, b.prim)))
        });
        out
    }

    /// Whether rays offset by 4 eps_pos across `d`, in eight directions, each
    /// pass inside one of `members`.
    fn surrounded<'a>(
        &self,
        o: DVec3,
        d: DVec3,
        members: impl Iterator<Item = &'a RefTriangle>,
    ) -> bool {
        let members: Vec<&RefTriangle> = members.collect();
        let n = d.normalize();
        let u = n.any_orthonormal_vector();
        let v = n.cross(u);
        (0..8).all(|k| {
            let a = (k as f64 + 0.5) * std::f64::consts::FRAC_PI_4;
            let off = (u * a.cos() + v * a.sin()) * (4.0 * self.eps_pos);
            let pr = PreparedRay::new(o + off, d);
            members
                .iter()
                .any(|t| intersect(&pr, t.v[0], t.v[1], t.v[2], 0.0).is_some_and(|c| c.inside))
        })
    }

    /// Every ray's crossings, on all cores.
    pub fn trace(&self, rays: &Rays) -> Vec<Vec<Crossing>> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let chunk = rays.rays.len().div_ceil(threads).max(1);
        let mut out = vec![Vec::new(); rays.rays.len()];
        std::thread::scope(|s| {
            for (rs, os) in rays.rays.chunks(chunk).zip(out.chunks_mut(chunk)) {
                s.spawn(move || {
                    for (r, o) in rs.iter().zip(os.iter_mut()) {
                        *o = self.trace_ray(r);
                    }
                });
            }
        });
        out
    }
}
