//! What multi-hit is for (the paper's authors built it for ballistic
//! shotlines and X-ray views of BRL-CAD models): a ray's sorted hits turned
//! into the segments it spends inside each closed part, and from those
//! radiographs ([`xray`]), shotlines and inside/outside tests ([`inside`]).
//! Built on the public API only: a [`Tracer`](crate::Tracer) trace with all
//! hits, sorted, and the scene's geometry in f64 on the host.
//!
//! # Pairing
//!
//! A part is a scene instance (a glTF node). Each hit is an entry or an
//! exit by the sign of the ray direction against the triangle's geometric
//! normal (its winding: counter-clockwise seen from outside, as glTF and
//! BRL-CAD exports have it). Per part, entries and exits nest: a segment
//! opens at an entry into a part the ray is not inside and closes at the
//! exit that leaves it again, so a part made of several shells, or shells
//! that overlap, gives the union of its insides. What real models contain:
//!
//! - **Touching parts** (coincident faces): one part's exit and the other's
//!   entry are separate hits (different instances are never merged), so the
//!   segments are adjacent, `t_out` of one equal to `t_in` of the next; no
//!   gap, no overlap.
//! - **Nested or interpenetrating parts**: each part gets its own segments;
//!   where segments of different parts overlap, [`RaySegments::overlaps`]
//!   counts it and [`RaySegments::material_length`] counts the overlap once.
//! - **A ray starting inside a part**: the part's first hit is an exit; the
//!   segment starts at the ray's origin (`t_in` = tmin, `from_origin`), and
//!   [`RaySegments::started_inside`] counts it. Only where the origin lies
//!   within the scene's bounds: from outside, a first exit is unmatched.
//! - **Open parts** (non-closed meshes, or inverted winding): an entry never
//!   closed ([`RaySegments::unmatched_entries`]) or an exit after the part's
//!   first hit with the ray outside it ([`RaySegments::unmatched_exits`])
//!   gives no segment and is counted, never guessed.
//! - **Grazing hits** (direction within 1e-9 of the surface plane) have no
//!   reliable side: they are skipped and counted ([`RaySegments::grazing`]).
//!
//! [`Pairing::Parity`] ignores normals and parts: every hit toggles inside
//! and outside (the first hit enters), as for sheets or triangle soups with
//! no consistent winding; an odd count leaves one unmatched entry.

pub mod inside;
pub mod xray;

use crate::hits::Hit;
use crate::rays::Ray;
use crate::scene::Scene;
use glam::DVec3;

/// How hits become segments; see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pairing {
    /// Entry or exit by the geometric normal, per part.
    #[default]
    Normals,
    /// Alternate entries and exits along the ray, whatever the part.
    Parity,
}

/// A stretch of the ray inside one part.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Segment {
    /// The part (scene instance); for [`Pairing::Parity`], the entry hit's.
    pub part: u32,
    /// Ray parameters of entry and exit, and the distance between them
    /// (`(t_out - t_in) * |dir|`).
    pub t_in: f64,
    pub t_out: f64,
    pub length: f64,
    /// Angle between the ray and the surface normal at entry and exit, in
    /// degrees (0: head on, 90: grazing); entry is NaN when `from_origin`.
    pub obliquity_in_deg: f64,
    pub obliquity_out_deg: f64,
    /// The ray started inside the part: the segment begins at its origin.
    pub from_origin: bool,
    /// The hits that opened and closed it (`entry` is None from the origin).
    pub entry: Option<Hit>,
    pub exit: Hit,
}

/// One ray's segments, in order of entry, and what could not be paired.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RaySegments {
    pub segments: Vec<Segment>,
    pub unmatched_entries: u32,
    pub unmatched_exits: u32,
    pub started_inside: u32,
    pub grazing: u32,
    /// Pairs of segments of different parts that overlap by more than
    /// rounding (nested or interpenetrating parts).
    pub overlaps: u32,
    /// Length of the union of the segments: material along the ray,
    /// overlaps counted once.
    pub material_length: f64,
}

impl RaySegments {
    /// Anything left unpaired or skipped.
    pub fn warnings(&self) -> u32 {
        self.unmatched_entries + self.unmatched_exits + self.grazing
    }

    /// Summed segment length per part, in part order.
    pub fn length_per_part(&self) -> Vec<(u32, f64)> {
        let mut out: Vec<(u32, f64)> = Vec::new();
        for s in &self.segments {
            match out.iter_mut().find(|(p, _)| *p == s.part) {
                Some((_, l)) => *l += s.length,
                None => out.push((s.part, s.length)),
            }
        }
        out.sort_by_key(|(p, _)| *p);
        out
    }
}

/// Angle between direction `d` and normal `n` (both unit), in degrees.
fn obliquity(d: DVec3, n: DVec3) -> f64 {
    d.dot(n).abs().min(1.0).acos().to_degrees()
}

/// A hit with its geometric normal and d.n (< 0: entering).
type Sided = (Hit, DVec3, f64);

/// Pairs rays' hits with one scene's normals (in f64).
pub struct Pairer<'a> {
    scene: &'a Scene,
    pairing: Pairing,
    /// The scene's bounds, grown by rounding: a ray starting outside them
    /// cannot start inside a closed part.
    lo: DVec3,
    hi: DVec3,
    /// One part's hits this close in t are a tie (the default merge_eps:
    /// scene scale x 2^-17).
    tie: f64,
}

impl<'a> Pairer<'a> {
    pub fn new(scene: &'a Scene, pairing: Pairing) -> Self {
        let (lo, hi) = scene.bounds();
        let pad = DVec3::splat(1e-6 * scene.scale());
        Self {
            scene,
            pairing,
            lo: lo - pad,
            hi: hi + pad,
            tie: scene.scale() * (-17f64).exp2(),
        }
    }

    /// The hits of each part in ray order, with (hit, normal, d.n), where
    /// a run of one part's hits whose t agree within `tie` (a touch: entry
    /// and exit at one point, which the library's order sorts by id) is
    /// put entries first where the ray is outside the part and exits first
    /// where it is inside, so pairing sees them as the ray meets them.
    /// Grazing hits (|d.n| < 1e-9) are left out and counted.
    fn tie_order(&self, hits: &[Hit], d: DVec3, grazing: &mut u32) -> Vec<Sided> {
        let mut by_part: Vec<(u32, Vec<Sided>)> = Vec::new();
        for h in hits {
            let n = self
                .scene
                .geometric_normal(h.inst, h.geom, h.prim)
                .unwrap_or(DVec3::ZERO);
            let c = d.dot(n);
            if c.abs() < 1e-9 {
                *grazing += 1;
                continue;
            }
            match by_part.iter_mut().find(|(p, _)| *p == h.inst) {
                Some((_, v)) => v.push((*h, n, c)),
                None => by_part.push((h.inst, vec![(*h, n, c)])),
            }
        }
        let mut out = Vec::with_capacity(hits.len());
        for (_, mut v) in by_part {
            let mut depth = 0i64;
            let mut s = 0;
            while s < v.len() {
                let mut e = s + 1;
                while e < v.len() && v[e].0.t as f64 - v[e - 1].0.t as f64 <= self.tie {
                    e += 1;
                }
                // Entries (d.n < 0) first from outside, exits first from inside.
                let outside = depth <= 0;
                v[s..e].sort_by_key(|x| (x.2 < 0.0) != outside);
                for x in &v[s..e] {
                    depth += if x.2 < 0.0 { 1 } else { -1 };
                }
                depth = depth.max(0);
                s = e;
            }
            out.extend(v);
        }
        out
    }

    /// Pairs one ray's hits (sorted in ray order, as a trace with a sort
    /// returns them) into segments.
    pub fn pair(&self, ray: &Ray, hits: &[Hit]) -> RaySegments {
        let (scene, pairing, pairer) = (self.scene, self.pairing, self);
        let dir = DVec3::from(ray.dir.map(f64::from));
        let origin = DVec3::from(ray.origin.map(f64::from)) + dir * ray.tmin as f64;
        let may_start_inside = origin.cmpge(pairer.lo).all() && origin.cmple(pairer.hi).all();
        let len = dir.length();
        let d = dir / len;
        let mut out = RaySegments::default();
        let normal = |h: &Hit| {
            scene
                .geometric_normal(h.inst, h.geom, h.prim)
                .unwrap_or(DVec3::ZERO)
        };
        match pairing {
            Pairing::Parity => {
                let mut open: Option<&Hit> = None;
                for h in hits {
                    match open.take() {
                        None => open = Some(h),
                        Some(e) => out.segments.push(Segment {
                            part: e.inst,
                            t_in: e.t as f64,
                            t_out: h.t as f64,
                            length: (h.t as f64 - e.t as f64) * len,
                            obliquity_in_deg: obliquity(d, normal(e)),
                            obliquity_out_deg: obliquity(d, normal(h)),
                            from_origin: false,
                            entry: Some(*e),
                            exit: *h,
                        }),
                    }
                }
                out.unmatched_entries = open.is_some() as u32;
            }
            Pairing::Normals => {
                // Per part: depth inside it, the hit that opened the current
                // segment, and whether the part was hit before on this ray.
                struct State {
                    depth: u32,
                    open: Option<Hit>,
                    seen: bool,
                }
                let mut parts: Vec<(u32, State)> = Vec::new();
                for (h, n, c) in pairer.tie_order(hits, d, &mut out.grazing) {
                    let h = &h;
                    let k = match parts.iter().position(|(p, _)| *p == h.inst) {
                        Some(k) => k,
                        None => {
                            parts.push((
                                h.inst,
                                State {
                                    depth: 0,
                                    open: None,
                                    seen: false,
                                },
                            ));
                            parts.len() - 1
                        }
                    };
                    let s = &mut parts[k].1;
                    let first = !s.seen;
                    s.seen = true;
                    if c < 0.0 {
                        // Entering (against the outward normal).
                        if s.depth == 0 {
                            s.open = Some(*h);
                        }
                        s.depth += 1;
                    } else if s.depth > 0 {
                        s.depth -= 1;
                        if s.depth == 0 {
                            let e = s.open.take().expect("an open segment at depth 1");
                            // A tie taken entry first (tie_order) may have
                            // its exit's f32 t a hair before the entry's:
                            // a touch, of length 0.
                            let t_out = (h.t as f64).max(e.t as f64);
                            out.segments.push(Segment {
                                part: h.inst,
                                t_in: e.t as f64,
                                t_out,
                                length: (t_out - e.t as f64) * len,
                                obliquity_in_deg: obliquity(d, normal(&e)),
                                obliquity_out_deg: obliquity(d, n),
                                from_origin: false,
                                entry: Some(e),
                                exit: *h,
                            });
                        }
                    } else if first && may_start_inside {
                        out.started_inside += 1;
                        out.segments.push(Segment {
                            part: h.inst,
                            t_in: ray.tmin as f64,
                            t_out: h.t as f64,
                            length: (h.t as f64 - ray.tmin as f64) * len,
                            obliquity_in_deg: f64::NAN,
                            obliquity_out_deg: obliquity(d, n),
                            from_origin: true,
                            entry: None,
                            exit: *h,
                        });
                    } else {
                        out.unmatched_exits += 1;
                    }
                }
                out.unmatched_entries = parts.iter().map(|(_, s)| s.depth).sum();
            }
        }
        out.segments
            .sort_by(|a, b| a.t_in.total_cmp(&b.t_in).then(a.part.cmp(&b.part)));
        // Overlaps between parts, and the union's length.
        let slack = |t: f64| 1e-6 * t.abs().max(1.0);
        for (i, a) in out.segments.iter().enumerate() {
            for b in &out.segments[i + 1..] {
                if b.t_in >= a.t_out - slack(a.t_out) {
                    break;
                }
                // By more than rounding: a touch (a segment of length 0)
                // inside another part's overlaps nothing.
                if a.part != b.part && a.t_out.min(b.t_out) - b.t_in > slack(a.t_out) {
                    out.overlaps += 1;
                }
            }
        }
        let mut end = f64::NEG_INFINITY;
        for s in &out.segments {
            let from = s.t_in.max(end);
            if s.t_out > from {
                out.material_length += (s.t_out - from) * len;
            }
            end = end.max(s.t_out);
        }
        out
    }
}
