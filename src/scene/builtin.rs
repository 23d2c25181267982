//! Built-in scenes: deterministic procedural ones, and the BRL-CAD models
//! shipped in `scenes/` (see `scenes/README.md` for their attribution).

use super::{Geometry, Instance, Mesh, Scene};
use crate::error::{Error, Result};
use glam::{DAffine3, DQuat, DVec3, Vec3};

/// Names accepted after `builtin:`.
pub fn builtin_names() -> &'static [&'static str] {
    &[
        "shells", "sheets", "soup", "grid", "m35", "ktank", "truck", "tank_car", "havoc",
    ]
}

const BRLCAD: &[&str] = &["m35", "ktank", "truck", "tank_car", "havoc"];

/// The `scenes/` folder: next to the executable's crate, or `MULTIHIT_SCENES`.
fn scenes_dir() -> std::path::PathBuf {
    if let Ok(d) = std::env::var("MULTIHIT_SCENES") {
        return d.into();
    }
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes")
}

pub fn builtin_scene(name: &str) -> Result<Scene> {
    match name {
        "shells" => shells(16, 18),
        "sheets" => sheets(16, 85),
        "soup" => soup(100_000, 0x5eed),
        "grid" => grid(),
        n if n.starts_with("stress-") => Ok(super::stress::stress_case(n)?.scene),
        n if BRLCAD.contains(&n) => {
            let path = scenes_dir().join("brlcad").join(format!("{n}.glb"));
            let mut s = super::gltf_load::load(&path)?;
            s.name = n.to_string();
            Ok(s)
        }
        _ => Err(Error::Scene(format!(
            "unknown built-in scene {name:?}; built-ins: {}, and {}",
            builtin_names().join(", "),
            super::stress::stress_names().join(", ")
        ))),
    }
}

/// splitmix64: a small deterministic generator, so scenes are the same everywhere.
pub(crate) struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// An icosphere whose 20 faces are each split into n*n triangles.
pub(crate) fn icosphere(radius: f64, n: u32) -> Geometry {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let v = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .map(DVec3::from_array);
    let faces = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let mut positions = Vec::new();
    let mut tris = Vec::new();
    for f in faces {
        let mut rows = Vec::new();
        for i in 0..=n {
            let mut row = Vec::new();
            for j in 0..=(n - i) {
                // Sum the weighted corners in corner-index order, so a point on
                // an edge shared by two faces comes out bit-identical in both
                // (and welds).
                let mut terms = [(f[0], n - i - j), (f[1], i), (f[2], j)];
                terms.sort();
                let p = terms.iter().fold(DVec3::ZERO, |acc, &(k, w)| {
                    acc + v[k] * (w as f64 / n as f64)
                });
                let p = p.normalize() * radius;
                row.push(positions.len() as u32);
                positions.push(p.as_vec3().to_array());
            }
            rows.push(row);
        }
        for i in 0..n as usize {
            for j in 0..(n as usize - i) {
                tris.push([rows[i][j], rows[i + 1][j], rows[i][j + 1]]);
                if j + 1 < n as usize - i {
                    tris.push([rows[i][j + 1], rows[i + 1][j], rows[i + 1][j + 1]]);
                }
            }
        }
    }
    // Welding joins the shared face edges.
    Geometry::new(&positions, &tris).expect("icosphere is finite")
}

/// `count` nested spheres, one geometry each, in one mesh and one instance.
fn shells(count: u32, n: u32) -> Result<Scene> {
    let geometries = (0..count)
        .map(|i| icosphere(0.3 + 0.7 * i as f64 / (count - 1).max(1) as f64, n))
        .collect();
    let mesh = Mesh {
        name: "shells".into(),
        geometries,
    };
    let inst = Instance {
        name: "shells".into(),
        mesh: 0,
        transform: DAffine3::IDENTITY,
    };
    Scene::new("shells", vec![mesh], vec![inst])
}

/// `count` wavy sheets: one mesh, instanced `count` times, each layer turned
/// about z and moved along z.
fn sheets(count: u32, n: u32) -> Result<Scene> {
    let mut positions = Vec::new();
    let mut tris = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            let x = -1.0 + 2.0 * i as f32 / n as f32;
            let y = -1.0 + 2.0 * j as f32 / n as f32;
            let z = 0.03 * (3.0 * x).sin() * (2.0 * y).cos();
            positions.push(Vec3::new(x, y, z).to_array());
        }
    }
    let at = |i: u32, j: u32| i * (n + 1) + j;
    for i in 0..n {
        for j in 0..n {
            tris.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            tris.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    let mesh = Mesh {
        name: "sheet".into(),
        geometries: vec![Geometry::new(&positions, &tris)?],
    };
    let instances = (0..count)
        .map(|k| Instance {
            name: format!("sheet{k}"),
            mesh: 0,
            transform: DAffine3::from_rotation_translation(
                DQuat::from_rotation_z((7.0 * k as f64).to_radians()),
                DVec3::new(0.0, 0.0, -0.75 + 1.5 * k as f64 / (count - 1).max(1) as f64),
            ),
        })
        .collect();
    let mut s = Scene::new("sheets", vec![mesh], instances)?;
    s.camera = s.framing_camera(DVec3::new(0.35, 0.25, 1.0), DVec3::Y);
    Ok(s)
}

/// Quads of a flat n x n grid over [-1, 1]^2 at height z, each split along
/// one diagonal (`flip` picks which). Every coordinate is a multiple of 1/n
/// (n a power of two), so rays can be aimed exactly at vertices and edges.
pub(crate) fn flat_grid(n: u32, z: f32, flip: bool) -> Geometry {
    let mut positions = Vec::new();
    let mut tris = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let c = |k: u32| -1.0 + 2.0 * k as f32 / n as f32;
            positions.push([c(i), c(j), z]);
        }
    }
    let at = |i: u32, j: u32| j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            if flip {
                tris.push([a, b, d]);
                tris.push([b, c, d]);
            } else {
                tris.push([a, b, c]);
                tris.push([a, c, d]);
            }
        }
    }
    Geometry::new(&positions, &tris).expect("grid is finite")
}

/// The stress scene: tessellated grids where the driver reports shared edges
/// and vertices twice, a coincident copy (two geometries at identical t), a
/// finer layer, all instanced twice. Meant for [`grid_stress_rays`].
fn grid() -> Result<Scene> {
    let mesh = Mesh {
        name: "grid".into(),
        geometries: vec![
            flat_grid(16, 0.0, false),
            flat_grid(16, 0.0, false), // coincident with geometry 0
            flat_grid(16, 0.5, true),
            flat_grid(32, 1.0, false),
        ],
    };
    let instances = (0..2)
        .map(|k| Instance {
            name: format!("grid{k}"),
            mesh: 0,
            transform: DAffine3::from_translation(DVec3::new(0.0, 0.0, 2.0 * k as f64)),
        })
        .collect();
    let mut s = Scene::new("grid", vec![mesh], instances)?;
    s.camera = s.framing_camera(DVec3::new(0.3, 0.2, -1.0), DVec3::Y);
    Ok(s)
}

/// Rays aimed exactly at the vertices, edge midpoints and quad centres of
/// `builtin:grid` (every multiple of 1/64 across it), straight down the z
/// axis and along two oblique directions whose steps per layer are also
/// multiples of 1/64, so they cross every layer exactly at an edge or vertex.
pub fn grid_stress_rays() -> Vec<crate::rays::Ray> {
    let n = 64;
    let mut rays = Vec::new();
    let dirs = [
        [0.0, 0.0, 1.0],
        [1.0 / 16.0, 1.0 / 32.0, 1.0],
        [-1.0 / 8.0, 1.0 / 64.0, 1.0],
    ];
    for dir in dirs {
        for j in 0..=n {
            for i in 0..=n {
                let x = -1.0 + 2.0 * i as f32 / n as f32;
                let y = -1.0 + 2.0 * j as f32 / n as f32;
                // Start at z = -1 so the first layer (z = 0) is reached at t = 1.
                let o = [x - dir[0], y - dir[1], -1.0];
                rays.push(crate::rays::Ray::new(o, dir));
            }
        }
    }
    rays
}

/// `count` random triangles in the unit cube, in random order.
fn soup(count: u32, seed: u64) -> Result<Scene> {
    let mut rng = Rng::new(seed);
    let mut positions = Vec::with_capacity(count as usize * 3);
    let mut tris = Vec::with_capacity(count as usize);
    for t in 0..count {
        let c = DVec3::new(rng.unit(), rng.unit(), rng.unit());
        for _ in 0..3 {
            let o = DVec3::new(rng.unit(), rng.unit(), rng.unit()) * 0.05 - 0.025;
            positions.push((c + o).as_vec3().to_array());
        }
        tris.push([3 * t, 3 * t + 1, 3 * t + 2]);
    }
    let mesh = Mesh {
        name: "soup".into(),
        geometries: vec![Geometry::new(&positions, &tris)?],
    };
    let inst = Instance {
        name: "soup".into(),
        mesh: 0,
        transform: DAffine3::IDENTITY,
    };
    Scene::new("soup", vec![mesh], vec![inst])
}

/// An axis-aligned box from `lo` to `hi` as a closed mesh: 8 vertices, 12
/// triangles wound counter-clockwise seen from outside (outward normals).
pub fn box_geometry(lo: [f32; 3], hi: [f32; 3]) -> Result<Geometry> {
    let p = |i: usize| {
        [
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ]
    };
    let positions: Vec<[f32; 3]> = (0..8).map(p).collect();
    // Faces as corner quads (a, b, c, d) counter-clockwise from outside.
    let quads = [
        [0, 4, 6, 2], // -x
        [1, 3, 7, 5], // +x
        [0, 1, 5, 4], // -y
        [2, 6, 7, 3], // +y
        [0, 2, 3, 1], // -z
        [4, 5, 7, 6], // +z
    ];
    let tris: Vec<[u32; 3]> = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    Geometry::new(&positions, &tris)
}

/// A torus around the z axis (ring radius `big`, tube radius `small`) as a
/// closed mesh of `n` x `m` quads, outward normals.
pub fn torus_geometry(big: f64, small: f64, n: u32, m: u32) -> Result<Geometry> {
    let mut positions = Vec::with_capacity((n * m) as usize);
    for i in 0..n {
        let u = std::f64::consts::TAU * i as f64 / n as f64;
        for j in 0..m {
            let v = std::f64::consts::TAU * j as f64 / m as f64;
            let r = big + small * v.cos();
            positions.push(
                DVec3::new(r * u.cos(), r * u.sin(), small * v.sin())
                    .as_vec3()
                    .to_array(),
            );
        }
    }
    let at = |i: u32, j: u32| (i % n) * m + (j % m);
    let mut tris = Vec::with_capacity((2 * n * m) as usize);
    for i in 0..n {
        for j in 0..m {
            let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            tris.push([a, b, c]);
            tris.push([a, c, d]);
        }
    }
    Geometry::new(&positions, &tris)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn icosphere_is_closed_and_welded() {
        let g = icosphere(1.0, 4);
        assert_eq!(g.triangles.len(), 20 * 16);
        // Euler: V - E + F = 2 for a closed sphere, E = 3F/2.
        let f = g.triangles.len() as i64;
        assert_eq!(g.positions.len() as i64 - 3 * f / 2 + f, 2);
    }
}
