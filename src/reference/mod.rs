//! The exact CPU reference, independent of everything GPU: world-space
//! triangles in f64, its own BVH, the watertight test, every crossing of
//! every ray, in the library's order. Where a ray passes through an edge or
//! vertex that triangles share, how many crossings it makes there is decided
//! from the geometry around it (`features`), never by the GPU's merge rule.
//!
//! Each crossing also says whether f32 arithmetic must find it (`required`):
//! a ray passing within `eps_pos` of a triangle's boundary, or grazing it,
//! may be decided either way by any correct f32 intersector, so such a
//! crossing may be present or absent, but nothing else may differ.

mod bvh;
mod compare;
mod features;
pub mod parity;
mod triangle;

pub use compare::{compare, compare_ray, CompareOptions, Comparison, RayDiff};
pub use parity::{Parity, ParityOracle, RayParity};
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

/// One crossing of one surface as the world counts it (see `features`):
/// the triangles of one geometry, all facing the ray one way, that the ray
/// meets at (nearly) one t where it passes through an edge or vertex they
/// share, or a single triangle.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Crossing {
    /// t of the lowest-id member (the one the library reports when merging).
    pub t: f64,
    pub inst: u32,
    pub geom: u32,
    /// The lowest member primitive id.
    pub prim: u32,
    /// Every member primitive, ascending, and each one's t: members near
    /// an edge that the ray grazes may meet it some way apart.
    pub members: Vec<u32>,
    pub member_t: Vec<f64>,
    /// False where f32 may legitimately miss it (near an edge, grazing, at
    /// tmin/tmax, a silhouette touch).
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
    /// The ray meets the members' front (d·n < 0, n by the winding: glTF's
    /// counter-clockwise front face points out of a closed mesh).
    pub entering: bool,
    /// A silhouette touch: the ray grazes an edge or vertex between front
    /// and back faces, and every ray displaced across it meets both or
    /// neither. The two crossings with the same id come back together or
    /// not at all (0 or 2 hits, never 1).
    pub touch: Option<u32>,
}

impl Crossing {
    /// t at which member `prim` meets the ray, if it is a member.
    pub fn t_of(&self, prim: u32) -> Option<f64> {
        let i = self.members.binary_search(&prim).ok()?;
        Some(self.member_t[i])
    }

    /// The last of its members' t.
    pub fn t_last(&self) -> f64 {
        self.member_t.iter().copied().fold(self.t, f64::max)
    }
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
        let cands: Vec<features::Cand> = cands
            .into_iter()
            .map(|(tri, c, tol)| {
                let n = (tri.v[1] - tri.v[0]).cross(tri.v[2] - tri.v[0]);
                features::Cand {
                    tri,
                    c,
                    tol,
                    entering: n.dot(d) < 0.0,
                }
            })
            .collect();
        features::crossings(
            o,
            d,
            &cands,
            &features::Scales {
                eps_pos: self.eps_pos,
                merge_eps: self.merge_eps,
                eps_round: self.eps_round,
                link: 2.0 * self.eps_pos + self.merge_eps * dl,
                tmin,
                tmax,
                dl,
            },
        )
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
