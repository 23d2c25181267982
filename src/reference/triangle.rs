//! Watertight ray/triangle intersection in f64 (Woop, Benthin, Wald,
//! "Watertight Ray/Triangle Intersection", JCGT 2013), extended to report how
//! far inside the triangle the ray passes, so the comparison knows which
//! crossings f32 arithmetic may legitimately decide either way.

use glam::DVec3;

/// A ray prepared for the watertight test: permuted axes and shear.
pub struct PreparedRay {
    pub origin: DVec3,
    pub dir: DVec3,
    k: [usize; 3],
    shear: DVec3,
}

impl PreparedRay {
    pub fn new(origin: DVec3, dir: DVec3) -> Self {
        let a = dir.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        // Keep the winding of the permuted frame.
        if dir[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let shear = DVec3::new(dir[kx] / dir[kz], dir[ky] / dir[kz], 1.0 / dir[kz]);
        Self {
            origin,
            dir,
            k: [kx, ky, kz],
            shear,
        }
    }
}

/// One candidate crossing.
#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    pub t: f64,
    /// Signed distance (in the plane across the ray) from the ray to the
    /// nearest triangle edge: > 0 inside, < 0 outside.
    pub margin: f64,
    /// The exact watertight decision: all edge functions of one sign.
    pub inside: bool,
    /// Sign of the determinant (which face the ray sees).
    pub front: bool,
    /// |cos| of the angle between the ray and the triangle's normal.
    pub cos: f64,
}

/// Tests `ray` against triangle (a, b, c); returns candidates that are
/// inside, or outside by no more than `slack` (a distance).
pub fn intersect(ray: &PreparedRay, a: DVec3, b: DVec3, c: DVec3, slack: f64) -> Option<Candidate> {
    let [kx, ky, kz] = ray.k;
    let s = ray.shear;
    let (pa, pb, pc) = (a - ray.origin, b - ray.origin, c - ray.origin);
    let ax = pa[kx] - s.x * pa[kz];
    let ay = pa[ky] - s.y * pa[kz];
    let bx = pb[kx] - s.x * pb[kz];
    let by = pb[ky] - s.y * pb[kz];
    let cx = pc[kx] - s.x * pc[kz];
    let cy = pc[ky] - s.y * pc[kz];
    let u = cx * by - cy * bx;
    let v = ax * cy - ay * cx;
    let w = bx * ay - by * ax;
    let det = u + v + w;
    if det == 0.0 || !det.is_finite() {
        return None; // degenerate, or the ray lies in the triangle's plane
    }
    let inside = (u >= 0.0 && v >= 0.0 && w >= 0.0) || (u <= 0.0 && v <= 0.0 && w <= 0.0);
    let sign = det.signum();
    // Edge function / edge length = distance to that edge's line.
    let len = |x0: f64, y0: f64, x1: f64, y1: f64| ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
    let margin = [
        sign * u / len(bx, by, cx, cy),
        sign * v / len(cx, cy, ax, ay),
        sign * w / len(ax, ay, bx, by),
    ]
    .into_iter()
    .fold(f64::INFINITY, f64::min);
    if !inside && (margin.is_nan() || margin < -slack) {
        return None;
    }
    let t = (u * s.z * pa[kz] + v * s.z * pb[kz] + w * s.z * pc[kz]) / det;
    let n = (b - a).cross(c - a);
    let cos = (n.dot(ray.dir) / (n.length() * ray.dir.length())).abs();
    Some(Candidate {
        t,
        margin,
        inside,
        front: det > 0.0,
        cos: if cos.is_finite() { cos } else { 0.0 },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hits_inside_and_misses_outside() {
        let (a, b, c) = (
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        );
        let r = PreparedRay::new(DVec3::new(0.2, 0.2, 1.0), DVec3::new(0.0, 0.0, -2.0));
        let h = intersect(&r, a, b, c, 0.0).unwrap();
        assert!(h.inside && (h.t - 0.5).abs() < 1e-15 && (h.margin - 0.2).abs() < 1e-12);
        let r = PreparedRay::new(DVec3::new(0.6, 0.6, 1.0), DVec3::new(0.0, 0.0, -1.0));
        assert!(intersect(&r, a, b, c, 0.0).is_none());
        // Just outside the hypotenuse, within the slack: a candidate, not inside.
        let h = intersect(&r, a, b, c, 0.2).unwrap();
        assert!(!h.inside && h.margin < 0.0);
    }

    #[test]
    fn shared_edge_is_watertight() {
        // Two triangles sharing the diagonal; a ray exactly on it hits both.
        let p = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ];
        let r = PreparedRay::new(DVec3::new(0.5, 0.5, 1.0), DVec3::new(0.0, 0.0, -1.0));
        let h1 = intersect(&r, p[0], p[1], p[2], 0.0).unwrap();
        let h2 = intersect(&r, p[0], p[2], p[3], 0.0).unwrap();
        assert!(h1.inside && h2.inside && h1.margin == 0.0 && h2.margin == 0.0);
    }
}
