//! Stress scenes (`builtin:stress-*`): procedural, deterministic, each with
//! rays aimed where ray tracers are weakest. `verify --stress` traces them
//! with every method; the docs say what the reference expects of each.

use super::builtin::{flat_grid, icosphere, Rng};
use super::{Geometry, Instance, Mesh, Scene};
use crate::error::{Error, Result};
use crate::rays::{Ray, Rays};
use glam::{DAffine3, DMat3, DVec3};

/// One stress scene and its rays.
pub struct StressCase {
    pub scene: Scene,
    pub rays: Rays,
    /// Geometries `(instance, geometry)` that are closed surfaces: a ray
    /// from outside to infinity crosses each an even number of times.
    pub closed: Vec<(u32, u32)>,
    /// What the reference expects of these rays, and why.
    pub about: &'static str,
}

/// Names accepted after `builtin:`, each also a scene with a camera.
pub fn stress_names() -> &'static [&'static str] {
    &[
        "stress-edges",
        "stress-coplanar",
        "stress-layers",
        "stress-grazing",
        "stress-deep",
        "stress-far",
        "stress-far-1e3",
        "stress-degenerate",
    ]
}

pub fn stress_case(name: &str) -> Result<StressCase> {
    match name {
        "stress-edges" => edges(),
        "stress-coplanar" => coplanar(),
        "stress-layers" => layers(),
        "stress-grazing" => grazing(),
        "stress-deep" => deep(10_000),
        "stress-far" => far("stress-far", 1e6),
        "stress-far-1e3" => far("stress-far-1e3", 1e3),
        "stress-degenerate" => degenerate(),
        _ => Err(Error::Scene(format!(
            "unknown stress scene {name:?}; stress scenes: {}",
            stress_names().join(", ")
        ))),
    }
}

fn one_instance(name: &str, geometries: Vec<Geometry>, transforms: &[DAffine3]) -> Result<Scene> {
    let mesh = Mesh {
        name: name.into(),
        geometries,
    };
    let instances = transforms
        .iter()
        .enumerate()
        .map(|(k, &transform)| Instance {
            name: format!("{name}{k}"),
            mesh: 0,
            transform,
        })
        .collect();
    let mut s = Scene::new(name, vec![mesh], instances)?;
    s.camera = s.framing_camera(DVec3::new(0.3, 0.2, 1.0), DVec3::Y);
    Ok(s)
}

fn rays(list: Vec<Ray>) -> Result<Rays> {
    Rays::from_list(list)
}

/// A fine grid (axis edges, diagonals, vertices where six triangles meet)
/// and two closed meshes, an icosphere and a cube, with rays aimed exactly
/// at grid vertices and edge midpoints and through the closed meshes'
/// vertices and edge midpoints from outside.
fn edges() -> Result<StressCase> {
    let sphere = icosphere(0.5, 3);
    let cube = cube(0.4);
    let mut geoms = vec![flat_grid(32, 0.0, false)];
    // The sphere at z = 2, the cube at z = 8 (moved vertices, not instances,
    // so one instance holds everything); rays aimed at one start outside both.
    geoms.push(shifted(&sphere, DVec3::new(0.0, 0.0, 2.0)));
    geoms.push(shifted(&cube, DVec3::new(0.0, 0.0, 8.0)));
    let scene = one_instance("stress-edges", geoms, &[DAffine3::IDENTITY])?;
    let mut list = Vec::new();
    // Grid vertices and edge midpoints: every multiple of 1/64, straight down.
    let n = 64;
    for j in (0..=n).step_by(2) {
        for i in 0..=n {
            let p = [
                -1.0 + 2.0 * i as f32 / n as f32,
                -1.0 + 2.0 * j as f32 / n as f32,
            ];
            // tmax stops short of the closed meshes above the grid.
            list.push(Ray {
                tmax: 1.5,
                ..Ray::new([p[0], p[1], -1.0], [0.0, 0.0, 1.0])
            });
        }
    }
    // Through every sphere vertex and edge midpoint, aimed at the centre.
    let g = &scene.meshes[0].geometries;
    for (gi, centre) in [
        (1usize, DVec3::new(0.0, 0.0, 2.0)),
        (2, DVec3::new(0.0, 0.0, 8.0)),
    ] {
        let geo = &g[gi];
        let mut targets: Vec<DVec3> = geo
            .positions
            .iter()
            .map(|p| DVec3::from(p.map(f64::from)))
            .collect();
        for t in geo.triangles.iter().take(200) {
            let a = DVec3::from(geo.positions[t[0] as usize].map(f64::from));
            let b = DVec3::from(geo.positions[t[1] as usize].map(f64::from));
            targets.push((a + b) * 0.5);
        }
        for p in targets.into_iter().take(700) {
            let dir = (centre - p).normalize();
            let o = p - dir * 1.5;
            list.push(Ray::new(o.as_vec3().to_array(), dir.as_vec3().to_array()));
        }
    }
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![(0, 1), (0, 2)],
        about: "every ray aimed at a grid vertex or edge must get exactly one crossing of \
                the grid (a watertight test reports at least one triangle there; merging keeps \
                the lowest primitive); rays through the sphere's and the cube's vertices and \
                edges cross each exactly twice (parity)",
    })
}

/// Coplanar duplicates: a grid, the same grid as a second geometry of the
/// mesh, and the mesh instanced twice at the same place: four crossings at
/// one t per ray, told apart only by geometry and instance ids.
fn coplanar() -> Result<StressCase> {
    let scene = one_instance(
        "stress-coplanar",
        vec![flat_grid(8, 0.0, false), flat_grid(8, 0.0, true)],
        &[DAffine3::IDENTITY, DAffine3::IDENTITY],
    )?;
    let mut rng = Rng::new(0xc0);
    let list = (0..1024)
        .map(|_| {
            let x = (rng.unit() * 2.0 - 1.0) as f32 * 0.99;
            let y = (rng.unit() * 2.0 - 1.0) as f32 * 0.99;
            Ray::new([x, y, 1.0], [0.0, 0.0, -1.0])
        })
        .collect();
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![],
        about: "four crossings at the same t (2 geometries x 2 instances), ordered by \
                (inst, geom); the second geometry is split along the other diagonal, so its \
                duplicates at shared edges differ from the first's",
    })
}

/// Separations of the coincident layers, as fractions of the scene size.
pub const LAYER_GAPS: [f64; 5] = [1e-3, 1e-4, 1e-5, 1e-6, 1e-7];

/// Pairs of parallel layers at separations from 1e-3 down to 1e-7 of the
/// scene size, one pair per band of x; rays straight through each band.
fn layers() -> Result<StressCase> {
    let mut geoms = Vec::new();
    for (k, gap) in LAYER_GAPS.iter().enumerate() {
        let x0 = -1.0 + 0.4 * k as f32;
        let quad = |z: f32| {
            Geometry::new(
                &[
                    [x0, -1.0, z],
                    [x0 + 0.4, -1.0, z],
                    [x0 + 0.4, 1.0, z],
                    [x0, 1.0, z],
                ],
                &[[0, 1, 2], [0, 2, 3]],
            )
        };
        geoms.push(quad(0.0)?);
        geoms.push(quad(*gap as f32 * 2.0)?);
    }
    let scene = one_instance("stress-layers", geoms, &[DAffine3::IDENTITY])?;
    let mut rng = Rng::new(0x1a);
    let list = (0..1000)
        .map(|i| {
            let band = i % LAYER_GAPS.len();
            let x = -1.0 + 0.4 * band as f32 + 0.02 + 0.36 * rng.unit() as f32;
            let y = (rng.unit() * 1.9 - 0.95) as f32;
            Ray::new([x, y, -1.0], [0.0, 0.0, 1.0])
        })
        .collect();
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![],
        about: "two crossings per ray, near layer first; below f32 resolution of t (about \
                1e-7 of the distance) the two t come out equal and the order falls back to the \
                geometry id, which is also near-first, so the order stays right",
    })
}

/// Rays nearly parallel to a grid (1e-2 to 1e-6 rad) and rays starting
/// exactly on it.
fn grazing() -> Result<StressCase> {
    let scene = one_instance(
        "stress-grazing",
        vec![flat_grid(16, 0.0, false)],
        &[DAffine3::IDENTITY],
    )?;
    let mut rng = Rng::new(0x9a);
    let mut list = Vec::new();
    for k in 0..500 {
        let angle = 10f64.powf(-2.0 - 4.0 * (k % 5) as f64 / 4.0);
        let az = rng.unit() * std::f64::consts::TAU;
        let d = DVec3::new(az.cos() * angle.cos(), az.sin() * angle.cos(), -angle.sin());
        // Cross z = 0 at a random interior point, from 1 unit away along d.
        let p = DVec3::new(rng.unit() * 1.6 - 0.8, rng.unit() * 1.6 - 0.8, 0.0);
        list.push(Ray::new(
            (p - d).as_vec3().to_array(),
            d.as_vec3().to_array(),
        ));
    }
    for _ in 0..200 {
        // Origins on the grid plane: leaving it, or along it.
        let p = [
            (rng.unit() * 1.6 - 0.8) as f32,
            (rng.unit() * 1.6 - 0.8) as f32,
            0.0,
        ];
        let up = rng.unit() < 0.5;
        list.push(Ray::new(
            p,
            if up {
                [0.0, 0.3, 1.0]
            } else {
                [0.0, 0.3, -1.0]
            },
        ));
    }
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![],
        about: "grazing rays cross the grid once; below about 1e-3 rad the crossing is \
                optional where f32 may decide either way (near edges), and t tolerances widen \
                as 1/cos; rays starting on the grid may or may not report it at t = 0 (a hit \
                within f32 tolerance of tmin is optional)",
    })
}

/// `n` parallel layers: depth complexity n (overflow of capped buffers,
/// long any-hit chains).
fn deep(n: u32) -> Result<StressCase> {
    let mut positions = Vec::with_capacity(4 * n as usize);
    let mut tris = Vec::with_capacity(2 * n as usize);
    for k in 0..n {
        let z = k as f32 / n as f32;
        let b = 4 * k;
        positions.extend([
            [-1.0, -1.0, z],
            [1.0, -1.0, z],
            [1.0, 1.0, z],
            [-1.0, 1.0, z],
        ]);
        tris.push([b, b + 1, b + 2]);
        tris.push([b, b + 2, b + 3]);
    }
    let scene = one_instance(
        "stress-deep",
        vec![Geometry::new(&positions, &tris)?],
        &[DAffine3::IDENTITY],
    )?;
    let mut rng = Rng::new(0xdee9);
    let list = (0..16)
        .map(|_| {
            let x = (rng.unit() * 1.6 - 0.8) as f32;
            let y = (rng.unit() * 1.6 - 0.8) as f32;
            Ray::new([x, y, -1.0], [0.03, -0.02, 1.0])
        })
        .collect();
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![],
        about: "every ray crosses all 10,000 layers in z order; all-hit needs capacity >= \
                10,000 (smaller buffers keep the closest and count the ray as overflowed)",
    })
}

/// An icosphere over a grid, `distance` scene sizes from the origin.
fn far(name: &str, distance: f64) -> Result<StressCase> {
    let off = DVec3::new(1.0, -1.0, 1.0) * distance;
    let scene = one_instance(
        name,
        vec![
            shifted(&icosphere(0.5, 4), off),
            shifted(&flat_grid(16, 0.0, false), off + DVec3::new(0.0, 0.0, -1.0)),
        ],
        &[DAffine3::IDENTITY],
    )?;
    let mut rng = Rng::new(0xfa5);
    let list = (0..1000)
        .map(|_| {
            let p = off + DVec3::new(rng.unit() - 0.5, rng.unit() - 0.5, 0.0) * 0.9;
            let o = p + DVec3::new(0.0, 0.0, 3.0);
            Ray::new(o.as_vec3().to_array(), [0.0, 0.0, -1.0])
        })
        .collect();
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![(0, 0)],
        about: if distance >= 1e5 {
            "1e6 scene sizes from the origin f32 coordinates are 1/16 apart: the sphere of \
             radius 0.5 has 3 bits of position left and its f32 vertices are the scene. Every \
             crossing lies within f32 uncertainty (the reference's position tolerance grows \
             as 2^-20 of the coordinates' magnitude), so all are optional: what is checked is \
             that nothing is returned that the reference does not have, in order, without \
             overflow or error; parity cannot be checked"
        } else {
            "1e3 scene sizes from the origin f32 keeps 13 bits for the scene: crossings away \
             from edges are required, and the sphere is crossed exactly twice (parity) where \
             they are"
        },
    })
}

/// Zero-area triangles (repeated and collinear vertices) among a grid's
/// triangles, and the grid instanced with a mirroring transform.
fn degenerate() -> Result<StressCase> {
    let g = flat_grid(8, 0.0, false);
    let mut positions = g.positions.clone();
    let mut tris = Vec::new();
    for (k, t) in g.triangles.iter().enumerate() {
        tris.push(*t);
        if k % 3 == 0 {
            tris.push([t[0], t[0], t[1]]); // repeated vertex
            let a = DVec3::from(positions[t[0] as usize].map(f64::from));
            let b = DVec3::from(positions[t[1] as usize].map(f64::from));
            positions.push(((a + b) * 0.5).as_vec3().to_array());
            tris.push([t[0], (positions.len() - 1) as u32, t[1]]); // collinear
        }
    }
    let mirror = DAffine3 {
        matrix3: DMat3::from_diagonal(DVec3::new(-1.0, 1.0, 1.0)),
        translation: DVec3::new(0.0, 0.0, 1.0),
    };
    let scene = one_instance(
        "stress-degenerate",
        vec![Geometry::new(&positions, &tris)?],
        &[DAffine3::IDENTITY, mirror],
    )?;
    let mut list = Vec::new();
    let n = 32;
    for j in 0..=n {
        for i in 0..=n {
            let p = [
                -1.0 + 2.0 * i as f32 / n as f32,
                -1.0 + 2.0 * j as f32 / n as f32,
            ];
            list.push(Ray::new([p[0], p[1], -1.0], [0.0, 0.0, 1.0]));
        }
    }
    Ok(StressCase {
        scene,
        rays: rays(list)?,
        closed: vec![],
        about: "zero-area triangles are never hit (a watertight test has no inside for them), \
                so each ray crosses each instance once; the mirrored instance (negative \
                determinant) is hit like the other, its winding flipped",
    })
}

/// An axis-aligned closed cube of half-size `h`, 12 triangles.
fn cube(h: f32) -> Geometry {
    let v: Vec<[f32; 3]> = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { -h } else { h },
                if i & 2 == 0 { -h } else { h },
                if i & 4 == 0 { -h } else { h },
            ]
        })
        .collect();
    let faces = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    let mut tris = Vec::new();
    for f in faces {
        tris.push([f[0], f[1], f[2]]);
        tris.push([f[0], f[2], f[3]]);
    }
    Geometry::new(&v, &tris).expect("cube is finite")
}

fn shifted(g: &Geometry, by: DVec3) -> Geometry {
    let p: Vec<[f32; 3]> = g
        .positions
        .iter()
        .map(|p| (DVec3::from(p.map(f64::from)) + by).as_vec3().to_array())
        .collect();
    Geometry::new(&p, &g.triangles).expect("shifted geometry is finite")
}
