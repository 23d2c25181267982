//! Inside/outside tests of points against the scene's closed parts, by
//! crossing parity: a ray from a point inside a closed part crosses its
//! surface an odd number of times. Parity along one direction is wrong where
//! the ray runs through an edge the merge rule misjudges, grazes a face,
//! or the part is not closed; so each point is tested along several
//! directions and the majority decides, and points where the directions
//! disagree are reported rather than hidden.

use crate::error::{Error, Result};
use crate::query::{MaxHits, Output, Query};
use crate::rays::{Ray, Rays};
use crate::scene::Scene;
use crate::tracer::Tracer;
use glam::DVec3;

/// What counts as inside along one direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum InsideRule {
    /// An odd number of the part's surfaces crossed: needs only closed
    /// surfaces, no winding; nested shells of one part alternate (a ball
    /// inside a ball of the same part is a cavity).
    #[default]
    Parity,
    /// Winding number: exits minus entries (by the geometric normal) > 0;
    /// needs consistent outward winding, and nested shells of one part are
    /// their union, an inward-wound inner shell a cavity.
    Winding,
}

/// One point's answer.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PointClass {
    pub point: [f64; 3],
    /// Parts (scene instances) the majority of directions puts the point in.
    pub inside: Vec<u32>,
    /// Per part crossed by any direction: how many directions put the point
    /// inside it, out of `directions`.
    pub votes: Vec<(u32, u32)>,
    pub directions: u32,
    /// Some part's directions did not all agree.
    pub disagree: bool,
}

/// `n` directions spread over the sphere (a Fibonacci spiral, turned so
/// that none lies along an axis or a diagonal of one).
pub fn directions(n: u32) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64 + 0.3;
            let d = DVec3::new(r * a.cos(), r * a.sin(), z);
            // A fixed irrational turn off the axes.
            glam::DQuat::from_axis_angle(DVec3::new(0.3, 0.5, 0.81).normalize(), 0.7) * d
        })
        .collect()
}

/// Classifies `points` along `n` directions (odd, so the vote cannot tie).
/// `scene` (the one `tracer` was made from) gives the normals the winding
/// rule needs.
pub fn classify(
    tracer: &Tracer,
    scene: &Scene,
    points: &[DVec3],
    n: u32,
    rule: InsideRule,
) -> Result<Vec<PointClass>> {
    if n == 0 || n % 2 == 0 {
        return Err(Error::Query(format!(
            "{n} directions: use an odd number, so the majority is never a tie"
        )));
    }
    if points.is_empty() {
        return Err(Error::Rays("no points to classify".into()));
    }
    if let Some(p) = points.iter().find(|p| !p.is_finite()) {
        return Err(Error::Rays(format!("point {p} is not finite")));
    }
    let dirs = directions(n);
    let rays: Vec<Ray> = points
        .iter()
        .flat_map(|p| {
            dirs.iter()
                .map(|d| Ray::new(p.as_vec3().to_array(), d.as_vec3().to_array()))
        })
        .collect();
    let query = Query {
        backend: tracer.default_backend(),
        max_hits: MaxHits::All,
        output: Output::Exact,
        ..Query::default()
    };
    let hits = tracer.trace(&Rays::from_list(rays)?, &query)?;
    Ok(points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut votes: Vec<(u32, u32)> = Vec::new();
            for (k, d) in dirs.iter().enumerate() {
                // Per part: crossings, and exits minus entries.
                let mut count: Vec<(u32, u32, i64)> = Vec::new();
                for h in hits.ray(i * n as usize + k) {
                    let exit = scene
                        .geometric_normal(h.inst, h.geom, h.prim)
                        .map_or(0, |nrm| match d.dot(nrm) {
                            c if c > 0.0 => 1,
                            c if c < 0.0 => -1,
                            _ => 0,
                        });
                    match count.iter_mut().find(|(part, _, _)| *part == h.inst) {
                        Some((_, c, w)) => {
                            *c += 1;
                            *w += exit;
                        }
                        None => count.push((h.inst, 1, exit)),
                    }
                }
                for (part, c, w) in count {
                    let yes = match rule {
                        InsideRule::Parity => c % 2 == 1,
                        InsideRule::Winding => w > 0,
                    } as u32;
                    match votes.iter_mut().find(|(q, _)| *q == part) {
                        Some((_, v)) => *v += yes,
                        None => votes.push((part, yes)),
                    }
                }
            }
            votes.sort_unstable();
            PointClass {
                point: p.to_array(),
                inside: votes
                    .iter()
                    .filter(|(_, v)| 2 * v > n)
                    .map(|(part, _)| *part)
                    .collect(),
                disagree: votes.iter().any(|&(_, v)| v != 0 && v != n),
                votes,
                directions: n,
            }
        })
        .collect())
}

/// Points from a file: one `x,y,z` a line (spaces also separate); lines
/// starting with `#` and a header starting with a letter are skipped.
pub fn read_points(path: &std::path::Path) -> Result<Vec<DVec3>> {
    let io = |message: String| Error::Io {
        path: path.display().to_string(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| io(e.to_string()))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') || (n == 0 && l.starts_with(char::is_alphabetic)) {
            continue;
        }
        let v: Vec<f64> = l
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| io(format!("line {}: {e}: {l:?}", n + 1)))?;
        if v.len() != 3 || !v.iter().all(|c| c.is_finite()) {
            return Err(io(format!(
                "line {}: expected three finite numbers x,y,z, got {l:?}",
                n + 1
            )));
        }
        out.push(DVec3::new(v[0], v[1], v[2]));
    }
    Ok(out)
}
