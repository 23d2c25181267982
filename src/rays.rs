//! Rays: a pinhole camera with one ray per pixel centre, and ray lists from
//! the API or from a file (binary `RAY1` or CSV).
//!
//! Binary form, little-endian: `"RAY1"`, u32 version = 1, u32 count, u32 0,
//! then count x 6 f32 (ox oy oz dx dy dz); tmin = 0, tmax = infinity.
//! CSV: one ray a line, `ox,oy,oz,dx,dy,dz[,tmin,tmax]`; lines starting with
//! `#` and a header line starting with a letter are skipped.

use crate::error::{Error, Result};
use glam::DVec3;
use std::path::Path;

/// A pinhole camera: where a scene's default view is, and what
/// [`Rays::camera`] shoots through.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Camera {
    pub eye: [f64; 3],
    pub lookat: [f64; 3],
    pub up: [f64; 3],
    pub fov_y_deg: f64,
}

/// One ray as the GPU reads it: origin, tmin, dir, tmax (generated from
/// src/layout/shared.rs with `Ray` in the shaders).
pub use crate::layout::Ray;

impl Ray {
    pub fn new(origin: [f32; 3], dir: [f32; 3]) -> Self {
        Self {
            origin,
            tmin: 0.0,
            dir,
            tmax: f32::INFINITY,
        }
    }
}

/// See [`Rays::packet_spread`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct PacketSpread {
    /// Radians.
    pub angle: f64,
    /// Scene units.
    pub origin: f64,
}

impl PacketSpread {
    /// Whether packet traversal pays on a scene of size `size` (its
    /// diagonal, or more far from the origin: `Scene::scale`): the
    /// rays of a packet diverge by less than 0.006 rad, origins counted as
    /// their spread over the scene's size. Measured on lavapipe (README
    /// "Compute backend"): camera rays at 64x64 (spread 0.017) run 0.44-0.97x
    /// as fast with packets, at 128x128 (0.0086) 0.76-1.14x, at 256x256
    /// (0.0043) 0.98-1.52x and at 512x512 1.0-2.4x; random rays (2.2)
    /// 0.35-0.85x.
    pub fn suits_packets(&self, size: f64) -> bool {
        self.angle + self.origin / size.max(f64::MIN_POSITIVE) < 0.006
    }
}

/// Rays to trace, and the image shape when they come from a camera.
#[derive(Debug, Clone, Default)]
pub struct Rays {
    pub rays: Vec<Ray>,
    /// (width, height) for camera rays: ray index = y * width + x, row 0 at the top.
    pub image: Option<(u32, u32)>,
}

/// Rays in a `width` x `height` image, refusing empty and oversized ones.
fn check_resolution(width: u32, height: u32) -> Result<u64> {
    if width == 0 || height == 0 {
        return Err(Error::Rays(format!("resolution {width}x{height} is empty")));
    }
    let n = width as u64 * height as u64;
    if n > 1 << 28 {
        return Err(Error::Rays(format!(
            "resolution {width}x{height} ({n} rays) is more than 2^28 rays"
        )));
    }
    Ok(n)
}

impl Rays {
    /// Camera rays through pixel centres, computed in f64 and stored as f32.
    pub fn camera(cam: &Camera, width: u32, height: u32) -> Result<Self> {
        let n = check_resolution(width, height)?;
        let eye = DVec3::from(cam.eye);
        let f = (DVec3::from(cam.lookat) - eye).normalize();
        let r = f.cross(DVec3::from(cam.up)).normalize();
        let u = r.cross(f);
        if !(f.is_finite() && r.is_finite()) {
            return Err(Error::Rays(
                "camera eye, lookat and up are degenerate".into(),
            ));
        }
        let th = (cam.fov_y_deg.to_radians() * 0.5).tan();
        let (w, h) = (width as f64, height as f64);
        // Rows on all cores, into one zeroed allocation (fresh pages), each
        // column's offset computed once: no division per pixel (a third of
        // the time at 1024x1024).
        use rayon::prelude::*;
        let sxs: Vec<f64> = (0..width)
            .map(|x| (2.0 * (x as f64 + 0.5) / w - 1.0) * th * w / h)
            .collect();
        let origin = eye.as_vec3().to_array();
        let mut rays: Vec<Ray> = bytemuck::zeroed_vec(n as usize);
        rays.par_chunks_mut(width as usize)
            .enumerate()
            .for_each(|(y, row)| {
                let sy = (1.0 - 2.0 * (y as f64 + 0.5) / h) * th;
                for (ray, &sx) in row.iter_mut().zip(&sxs) {
                    let d = (f + sx * r + sy * u).normalize();
                    *ray = Ray::new(origin, d.as_vec3().to_array());
                }
            });
        Ok(Self {
            rays,
            image: Some((width, height)),
        })
    }

    /// Parallel rays along `dir` on a `width` x `height` grid of square
    /// pixels `pixel` apart, centred on `center` (the middle pixel of an odd
    /// size passes through it exactly), starting `back` before it: a
    /// radiograph's parallel beam. Row 0 is at the top (towards `up`).
    pub fn orthographic(
        center: DVec3,
        dir: DVec3,
        up: DVec3,
        pixel: f64,
        back: f64,
        (width, height): (u32, u32),
    ) -> Result<Self> {
        let n = check_resolution(width, height)?;
        let f = dir.normalize_or_zero();
        let mut r = f.cross(up).normalize_or_zero();
        if r == DVec3::ZERO {
            // `up` along the view: any perpendicular will do.
            r = f.any_orthonormal_vector();
        }
        let u = r.cross(f);
        if f == DVec3::ZERO || !(pixel > 0.0 && pixel.is_finite() && back.is_finite()) {
            return Err(Error::Rays(
                "orthographic view: direction, pixel size or distance is degenerate".into(),
            ));
        }
        let mut rays = Vec::with_capacity(n as usize);
        for y in 0..height {
            for x in 0..width {
                let sx = (x as f64 + 0.5 - width as f64 / 2.0) * pixel;
                let sy = (height as f64 / 2.0 - y as f64 - 0.5) * pixel;
                let o = center + sx * r + sy * u - back * f;
                rays.push(Ray::new(o.as_vec3().to_array(), f.as_vec3().to_array()));
            }
        }
        Ok(Self {
            rays,
            image: Some((width, height)),
        })
    }

    /// A ray list, checked.
    pub fn from_list(rays: Vec<Ray>) -> Result<Self> {
        let r = Self { rays, image: None };
        r.validate()?;
        Ok(r)
    }

    pub fn len(&self) -> usize {
        self.rays.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rays.is_empty()
    }

    /// How far apart the rays are that packet traversal walks together (the
    /// 4x2 blocks of a launch `launch_width` rays wide): over up to
    /// `SPREAD_BLOCKS` blocks spread through the launch, the median of
    /// (largest angle between a ray's direction and the block's mean, in
    /// radians) and (largest distance of an origin from the block's mean
    /// origin). Camera rays at 128x128 spread 0.0086 rad, at 512x512
    /// 0.0021; random directions 2.2.
    pub fn packet_spread(&self, launch_width: u32) -> PacketSpread {
        self.span().packet_spread(launch_width)
    }

    /// All the rays, borrowed.
    pub(crate) fn span(&self) -> RaySpan<'_> {
        RaySpan {
            rays: &self.rays,
            image: self.image,
        }
    }

    /// Rays `start..end`, borrowed; camera rays keep their image width
    /// (tiles of whole rows keep the 2D launch shape).
    pub(crate) fn tile(&self, start: usize, end: usize) -> RaySpan<'_> {
        RaySpan {
            rays: &self.rays[start..end],
            image: self
                .image
                .map(|(w, _)| (w, ((end - start) as u32).div_ceil(w))),
        }
    }
}

/// Blocks `packet_spread` samples: a median needs no more, and each block
/// far from the last is a few cache misses (4096 of them were 1 ms of a
/// 60 ms Python call on truck at 512x512, on one core; 1024 were 0.26-0.43
/// ms of one on m35).
const SPREAD_BLOCKS: usize = 256;

/// Consecutive rays of a [`Rays`], borrowed: one launch's tile, uploaded
/// without a copy of its own (m35 at 1024x1024: 32 MB copied less).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RaySpan<'a> {
    pub rays: &'a [Ray],
    pub image: Option<(u32, u32)>,
}

impl RaySpan<'_> {
    pub fn len(&self) -> usize {
        self.rays.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rays.is_empty()
    }

    /// [`Rays::packet_spread`] of these rays.
    pub fn packet_spread(&self, launch_width: u32) -> PacketSpread {
        let w = launch_width.max(1) as usize;
        let n = self.rays.len();
        let rows = n.div_ceil(w);
        let blocks = (w.div_ceil(4) * rows.div_ceil(2)).max(1);
        let step = blocks.div_ceil(SPREAD_BLOCKS).max(1);
        let sampled = blocks.div_ceil(step);
        let (mut angles, mut dists) = (Vec::with_capacity(sampled), Vec::with_capacity(sampled));
        let dir = |r: &Ray| DVec3::from(r.dir.map(f64::from)).normalize_or_zero();
        let org = |r: &Ray| DVec3::from(r.origin.map(f64::from));
        for b in (0..blocks).step_by(step) {
            let (bx, by) = (b % w.div_ceil(4) * 4, b / w.div_ceil(4) * 2);
            // The block's rays on the stack and one acos per block: this
            // runs on every trace whose kernel `auto` picks (512x512
            // camera rays: 1.7 ms with a Vec per block and an acos per
            // ray, 0.8 ms so).
            let mut members = [(DVec3::ZERO, DVec3::ZERO); 8];
            let mut k = 0;
            for l in 0..8 {
                let (x, y) = (bx + l % 4, by + l / 4);
                if x < w && y * w + x < n {
                    let r = &self.rays[y * w + x];
                    members[k] = (dir(r), org(r));
                    k += 1;
                }
            }
            if k == 0 {
                continue;
            }
            let members = &members[..k];
            let mean_dir = members
                .iter()
                .map(|m| m.0)
                .sum::<DVec3>()
                .normalize_or_zero();
            let mean_org = members.iter().map(|m| m.1).sum::<DVec3>() / k as f64;
            // The largest angle is the acos of the smallest cosine.
            let cos = members
                .iter()
                .map(|m| m.0.dot(mean_dir).clamp(-1.0, 1.0))
                .fold(1.0, f64::min);
            angles.push(cos.acos());
            dists.push(
                members
                    .iter()
                    .map(|m| m.1.distance(mean_org))
                    .fold(0.0, f64::max),
            );
        }
        let median = |v: &mut Vec<f64>| {
            if v.is_empty() {
                return 0.0;
            }
            let m = v.len() / 2;
            *v.select_nth_unstable_by(m, f64::total_cmp).1
        };
        PacketSpread {
            angle: median(&mut angles),
            origin: median(&mut dists),
        }
    }
}

impl Rays {
    /// Rejects what Vulkan leaves undefined: non-finite origins or
    /// directions, zero directions, negative tmin, tmax < tmin.
    pub fn validate(&self) -> Result<()> {
        // On all cores, in runs scanned one after the other (a search per
        // ray checks a shared flag per ray: 4x slower on a million); the
        // first bad ray (lowest index) is the one named.
        use rayon::prelude::*;
        const RUN: usize = 1 << 14;
        let bad = self
            .rays
            .par_chunks(RUN)
            .position_first(|run| !run.iter().fold(true, |ok, r| ok & plausible(r)));
        let Some(run) = bad else { return Ok(()) };
        let first = run * RUN;
        match self.rays[first..]
            .iter()
            .enumerate()
            .find_map(|(k, r)| problem(first + k, r))
        {
            Some(m) => Err(Error::Rays(m)),
            None => Ok(()),
        }
    }

    /// Reads a ray file: binary `RAY1` by magic, otherwise CSV.
    pub fn read_file(path: &Path) -> Result<Self> {
        let io = |e: std::io::Error| Error::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let bytes = std::fs::read(path).map_err(io)?;
        let rays = if bytes.starts_with(b"RAY1") {
            parse_binary(&bytes).map_err(|m| Error::Rays(format!("{}: {m}", path.display())))?
        } else {
            let text = String::from_utf8(bytes).map_err(|_| {
                Error::Rays(format!("{}: neither RAY1 nor UTF-8 CSV", path.display()))
            })?;
            parse_csv(&text).map_err(|m| Error::Rays(format!("{}: {m}", path.display())))?
        };
        if rays.is_empty() {
            return Err(Error::Rays(format!("{}: no rays", path.display())));
        }
        Self::from_list(rays)
    }

    /// Writes the binary `RAY1` form (tmin/tmax are not stored).
    pub fn write_binary(&self, path: &Path) -> Result<()> {
        let mut out = Vec::with_capacity(16 + self.rays.len() * 24);
        out.extend_from_slice(b"RAY1");
        out.extend_from_slice(&1u32.to_le_bytes());
        out.extend_from_slice(&(self.rays.len() as u32).to_le_bytes());
        out.extend_from_slice(&0u32.to_le_bytes());
        for r in &self.rays {
            for c in r.origin.iter().chain(&r.dir) {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        std::fs::write(path, out).map_err(|e| Error::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

fn parse_binary(b: &[u8]) -> std::result::Result<Vec<Ray>, String> {
    if b.len() < 16 {
        return Err("truncated header".into());
    }
    let word = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    let (version, count) = (word(4), word(8) as usize);
    if version != 1 {
        return Err(format!("unsupported RAY1 version {version}"));
    }
    if b.len() != 16 + count * 24 {
        return Err(format!(
            "header says {count} rays ({} bytes) but the file has {} bytes",
            16 + count * 24,
            b.len()
        ));
    }
    let f = |i: usize| f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    Ok((0..count)
        .map(|k| {
            let o = 16 + k * 24;
            Ray::new(
                [f(o), f(o + 4), f(o + 8)],
                [f(o + 12), f(o + 16), f(o + 20)],
            )
        })
        .collect())
}

fn parse_csv(text: &str) -> std::result::Result<Vec<Ray>, String> {
    let mut rays = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if rays.is_empty() && line.starts_with(|c: char| c.is_ascii_alphabetic()) {
            continue; // header
        }
        let v: Vec<f32> = line
            .split(',')
            .map(|s| s.trim().parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| format!("line {}: {e}", n + 1))?;
        if v.len() != 6 && v.len() != 8 {
            return Err(format!(
                "line {}: expected 6 or 8 numbers (ox,oy,oz,dx,dy,dz[,tmin,tmax]), got {}",
                n + 1,
                v.len()
            ));
        }
        let mut r = Ray::new([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
        if v.len() == 8 {
            r.tmin = v[6];
            r.tmax = v[7];
        }
        rays.push(r);
    }
    Ok(rays)
}

/// What is wrong with ray `i`, if anything.
/// `problem` finds nothing in `r`, without making its message. Free of
/// branches (`&`, bit tests), so a run of rays is one straight loop: the
/// short-circuiting form took 1.7x the time (512x512 rays, one core).
#[inline]
fn plausible(r: &Ray) -> bool {
    let finite = |c: f32| (c.to_bits() & 0x7f80_0000) != 0x7f80_0000;
    let ([ox, oy, oz], [dx, dy, dz]) = (r.origin, r.dir);
    // A zero direction: each component +0 or -0.
    let moves = (dx.to_bits() | dy.to_bits() | dz.to_bits()) & 0x7fff_ffff != 0;
    finite(ox)
        & finite(oy)
        & finite(oz)
        & finite(dx)
        & finite(dy)
        & finite(dz)
        & moves
        & (r.tmin >= 0.0)
        & (r.tmax >= r.tmin)
}

fn problem(i: usize, r: &Ray) -> Option<String> {
    let finite = r.origin.iter().chain(&r.dir).all(|c| c.is_finite());
    if !finite || r.tmin.is_nan() || r.tmax.is_nan() {
        Some(format!("ray {i} is not finite: {r:?}"))
    } else if r.dir == [0.0; 3] {
        Some(format!("ray {i} has a zero direction"))
    } else if r.tmin < 0.0 || r.tmax < r.tmin {
        Some(format!(
            "ray {i} has tmin {} and tmax {}: need 0 <= tmin <= tmax",
            r.tmin, r.tmax
        ))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_the_first_bad_ray_across_runs() {
        let good = Ray::new([0.0; 3], [0.0, 0.0, 1.0]);
        let mut rays = Rays {
            rays: vec![good; 50_000],
            image: None,
        };
        assert!(rays.validate().is_ok());
        // Bad rays in two runs and at the end of one: the lowest is named.
        rays.rays[49_999].dir = [f32::NAN, 0.0, 1.0];
        rays.rays[33_000].tmax = -1.0;
        rays.rays[20_001].dir = [0.0; 3];
        let err = |r: &Rays| r.validate().unwrap_err().to_string();
        assert!(
            err(&rays).contains("ray 20001 has a zero direction"),
            "{}",
            err(&rays)
        );
        rays.rays[20_001] = good;
        assert!(
            err(&rays).contains("ray 33000 has tmin 0 and tmax -1"),
            "{}",
            err(&rays)
        );
        rays.rays[33_000] = good;
        assert!(
            err(&rays).contains("ray 49999 is not finite"),
            "{}",
            err(&rays)
        );
        rays.rays[49_999].dir = [0.0, 0.0, 1.0];
        rays.rays[7].tmin = f32::NAN;
        assert!(err(&rays).contains("ray 7 is not finite"), "{}", err(&rays));
        rays.rays[7].tmin = 0.5;
        rays.rays[7].tmax = 0.25;
        assert!(err(&rays).contains("ray 7 has tmin 0.5"), "{}", err(&rays));
    }

    /// The branch-free test against `problem`'s plain one, for each
    /// special value in each field (and each pair of direction fields, so
    /// signed-zero directions are met).
    #[test]
    fn the_quick_check_agrees_with_the_message_on_special_values() {
        let special = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            1e-45,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        let fields = |r: &mut Ray, k: usize, v: f32| match k {
            0..=2 => r.origin[k] = v,
            3..=5 => r.dir[k - 3] = v,
            6 => r.tmin = v,
            _ => r.tmax = v,
        };
        let base = Ray::new([1.0, 2.0, 3.0], [0.0, 0.0, 1.0]);
        let mut checked = 0;
        for k in 0..8 {
            for &v in &special {
                let mut r = base;
                fields(&mut r, k, v);
                assert_eq!(plausible(&r), problem(0, &r).is_none(), "{r:?}");
                for &w in &special {
                    let mut z = r;
                    z.dir = [v, w, 0.0];
                    assert_eq!(plausible(&z), problem(0, &z).is_none(), "{z:?}");
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 8 * 9 * 9);
    }

    #[test]
    fn camera_centre_ray_points_at_lookat() {
        let cam = Camera {
            eye: [0.0, 0.0, 5.0],
            lookat: [0.0; 3],
            up: [0.0, 1.0, 0.0],
            fov_y_deg: 40.0,
        };
        let r = Rays::camera(&cam, 3, 3).unwrap();
        let c = r.rays[4];
        assert_eq!(c.dir, [0.0, 0.0, -1.0]);
        // Row 0 is the top: its rays point up.
        assert!(r.rays[0].dir[1] > 0.0 && r.rays[0].dir[0] < 0.0);
    }

    #[test]
    fn packet_spread_tells_coherent_rays_from_scattered_ones() {
        let cam = Camera {
            eye: [0.0, 0.0, 5.0],
            lookat: [0.0; 3],
            up: [0.0, 1.0, 0.0],
            fov_y_deg: 40.0,
        };
        let spread = |w: u32| Rays::camera(&cam, w, w).unwrap().packet_spread(w);
        // A 4x2 block spans about 3 pixels: 3 x 40 deg / w.
        let s512 = spread(512);
        assert!(
            (s512.angle - (3.0 * 40f64 / 512.0).to_radians() / 2.0).abs() < 1e-3,
            "{s512:?}"
        );
        assert_eq!(s512.origin, 0.0);
        assert!(s512.suits_packets(1.0) && spread(256).suits_packets(1.0));
        assert!(!spread(64).suits_packets(1.0));
        // Parallel rays: origins a pixel apart count against the scene size.
        let beam = |px: f64| {
            Rays::orthographic(DVec3::ZERO, DVec3::Z, DVec3::Y, px, 1.0, (64, 64))
                .unwrap()
                .packet_spread(64)
        };
        assert!(beam(1e-4).angle < 1e-9 && beam(1e-4).suits_packets(1.0));
        assert!(!beam(0.1).suits_packets(1.0));
        // Scattered directions from one point (a pseudo-random walk).
        let mut x = 1u64;
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        let list: Vec<Ray> = (0..4096)
            .map(|_| Ray::new([0.0; 3], [next(), next(), next() + 1e-3]))
            .collect();
        let scattered = Rays::from_list(list).unwrap().packet_spread(4096);
        assert!(
            scattered.angle > 0.5 && !scattered.suits_packets(1.0),
            "{scattered:?}"
        );
    }

    #[test]
    fn binary_and_csv_round_trip() {
        let rays = Rays::from_list(vec![
            Ray::new([1.0, 2.0, 3.0], [0.0, 0.0, -1.0]),
            Ray::new([-1.0, 0.5, 0.0], [1.0, 0.0, 0.0]),
        ])
        .unwrap();
        let dir = std::env::temp_dir().join(format!("multihit-rays-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bin = dir.join("r.bin");
        rays.write_binary(&bin).unwrap();
        assert_eq!(Rays::read_file(&bin).unwrap().rays, rays.rays);
        let csv = dir.join("r.csv");
        std::fs::write(&csv, "ox,oy,oz,dx,dy,dz\n1,2,3,0,0,-1\n-1,0.5,0,1,0,0\n").unwrap();
        assert_eq!(Rays::read_file(&csv).unwrap().rays, rays.rays);
        std::fs::write(&csv, "1,2,3,0,0\n").unwrap();
        assert!(Rays::read_file(&csv).is_err());
        std::fs::write(&csv, "1,2,3,0,0,0\n").unwrap();
        assert!(Rays::read_file(&csv).is_err());
    }
}
