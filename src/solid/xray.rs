//! Radiograph-style images: a parallel beam through the scene, per pixel
//! the path length through material (the union of the ray's segments), or
//! the transmitted fraction exp(-sum of mu x length) with one attenuation
//! coefficient per part.

use super::{Pairer, Pairing, RaySegments};
use crate::error::{Error, Result};
use crate::hits::HitList;
use crate::query::{MaxHits, Output, Query};
use crate::rays::Rays;
use crate::scene::Scene;
use crate::tracer::Tracer;
use glam::DVec3;
use std::collections::HashMap;
use std::path::Path;

/// Where the beam comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum View {
    /// Along the scene camera's viewing direction.
    Camera,
    /// Along this direction (need not be unit).
    Along(DVec3),
}

/// Attenuation coefficients per part, by part name (glTF node name, or mesh
/// name), in 1/length units of the scene; parts not named get `default`.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Attenuation {
    #[serde(default)]
    pub default: f64,
    #[serde(default)]
    pub parts: HashMap<String, f64>,
}

impl Attenuation {
    /// Reads `{"default": mu, "parts": {"name": mu, ...}}`.
    pub fn read(path: &Path) -> Result<Self> {
        let io = |message: String| Error::Io {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| io(e.to_string()))?;
        let a: Self = serde_json::from_str(&text).map_err(|e| {
            io(format!(
                "not an attenuation file ({{\"default\": mu, \"parts\": {{name: mu}}}}): {e}"
            ))
        })?;
        if let Some((name, mu)) = std::iter::once(("default", &a.default))
            .chain(a.parts.iter().map(|(k, v)| (k.as_str(), v)))
            .find(|(_, mu)| !(mu.is_finite() && **mu >= 0.0))
        {
            return Err(io(format!(
                "mu of {name:?} is {mu}: it must be finite and >= 0"
            )));
        }
        Ok(a)
    }

    /// mu of instance `inst`: by node name, then mesh name, then default.
    pub fn of(&self, scene: &Scene, inst: u32) -> f64 {
        let Some(i) = scene.instances.get(inst as usize) else {
            return self.default;
        };
        let mesh = scene.meshes.get(i.mesh).map(|m| m.name.as_str());
        self.parts
            .get(&i.name)
            .or_else(|| mesh.and_then(|m| self.parts.get(m)))
            .copied()
            .unwrap_or(self.default)
    }
}

/// What pairing could not resolve, summed over the image.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct XrayWarnings {
    pub unmatched_entries: u64,
    pub unmatched_exits: u64,
    pub started_inside: u64,
    pub grazing: u64,
    pub overlaps: u64,
    /// Rays whose hits did not all fit (0 with exact-size output).
    pub overflowed_rays: u64,
}

/// An X-ray image and what it was made from.
pub struct Xray {
    pub image: (u32, u32),
    pub pairing: Pairing,
    pub rays: Rays,
    pub hits: HitList,
    /// Per pixel (row-major, row 0 at the top): material path length.
    pub path_length: Vec<f64>,
    /// Per pixel: exp(-sum mu x length), with attenuation.
    pub transmission: Option<Vec<f64>>,
    pub warnings: XrayWarnings,
}

/// The parallel beam for `view`: square pixels, the image framing the
/// scene's bounding box as seen along the beam (2% margin), the rays
/// starting outside the box.
pub fn beam(scene: &Scene, view: View, image: (u32, u32)) -> Result<Rays> {
    let (lo, hi) = scene.bounds();
    let radius = ((hi - lo).length() * 0.5).max(1e-9);
    let cam = &scene.camera;
    let (dir, up) = match view {
        View::Camera => (
            DVec3::from(cam.lookat) - DVec3::from(cam.eye),
            DVec3::from(cam.up),
        ),
        View::Along(d) => {
            let up = if d.normalize_or_zero().cross(DVec3::Y).length() < 1e-6 {
                DVec3::Z
            } else {
                DVec3::Y
            };
            (d, up)
        }
    };
    // The box's corners on the image plane's axes (as Rays::orthographic
    // makes them).
    let f = dir.normalize_or_zero();
    let mut r = f.cross(up).normalize_or_zero();
    if r == DVec3::ZERO {
        r = f.any_orthonormal_vector();
    }
    let u = r.cross(f);
    let (mut rx, mut ry) = (
        (f64::INFINITY, f64::NEG_INFINITY),
        (f64::INFINITY, f64::NEG_INFINITY),
    );
    for k in 0..8 {
        let c = DVec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        );
        rx = (rx.0.min(c.dot(r)), rx.1.max(c.dot(r)));
        ry = (ry.0.min(c.dot(u)), ry.1.max(c.dot(u)));
    }
    let mid = (lo + hi) * 0.5;
    let center =
        mid + r * ((rx.0 + rx.1) * 0.5 - mid.dot(r)) + u * ((ry.0 + ry.1) * 0.5 - mid.dot(u));
    let pixel = ((rx.1 - rx.0) / image.0 as f64)
        .max((ry.1 - ry.0) / image.1 as f64)
        .max(radius * 1e-9)
        * 1.02;
    Rays::orthographic(center, dir, up, pixel, 2.0 * radius, image)
}

/// Traces the beam (all hits, sorted, exact-size output so no ray drops
/// any) and pairs every ray's hits.
pub fn xray(
    tracer: &Tracer,
    scene: &Scene,
    rays: Rays,
    pairing: Pairing,
    attenuation: Option<&Attenuation>,
) -> Result<Xray> {
    let image = rays
        .image
        .ok_or_else(|| Error::Rays("an X-ray image needs an image of rays".into()))?;
    let query = Query {
        backend: tracer.default_backend(),
        max_hits: MaxHits::All,
        output: Output::Exact,
        ..Query::default()
    };
    let hits = tracer.trace(&rays, &query)?;
    let mut warnings = XrayWarnings {
        overflowed_rays: hits.overflowed_rays() as u64,
        ..Default::default()
    };
    let mut path_length = Vec::with_capacity(rays.len());
    let mut transmission = attenuation.map(|_| Vec::with_capacity(rays.len()));
    let pairer = Pairer::new(scene, pairing);
    for (i, ray) in rays.rays.iter().enumerate() {
        let s = pairer.pair(ray, hits.ray(i));
        add(&mut warnings, &s);
        path_length.push(s.material_length);
        if let (Some(t), Some(a)) = (transmission.as_mut(), attenuation) {
            let tau: f64 = s
                .length_per_part()
                .iter()
                .map(|&(p, l)| a.of(scene, p) * l)
                .sum();
            t.push((-tau).exp());
        }
    }
    Ok(Xray {
        image,
        pairing,
        rays,
        hits,
        path_length,
        transmission,
        warnings,
    })
}

fn add(w: &mut XrayWarnings, s: &RaySegments) {
    w.unmatched_entries += s.unmatched_entries as u64;
    w.unmatched_exits += s.unmatched_exits as u64;
    w.started_inside += s.started_inside as u64;
    w.grazing += s.grazing as u64;
    w.overlaps += s.overlaps as u64;
}

impl Xray {
    /// The segments of pixel (x, y).
    pub fn pixel(&self, scene: &Scene, x: u32, y: u32) -> Result<RaySegments> {
        let (w, h) = self.image;
        if x >= w || y >= h {
            return Err(Error::Rays(format!(
                "pixel {x},{y} is outside the {w}x{h} image"
            )));
        }
        let i = (y * w + x) as usize;
        Ok(Pairer::new(scene, self.pairing).pair(&self.rays.rays[i], self.hits.ray(i)))
    }

    /// The values drawn: absorbed fraction 1 - transmission with
    /// attenuation, else path length; and the largest.
    pub fn values(&self) -> (&'static str, Vec<f64>, f64) {
        match &self.transmission {
            Some(t) => (
                "absorbed fraction",
                t.iter().map(|v| 1.0 - v).collect(),
                1.0,
            ),
            None => {
                let max = self.path_length.iter().copied().fold(0.0, f64::max);
                ("path length (scene units)", self.path_length.clone(), max)
            }
        }
    }
}
