//! The scene model: only what tracing needs. Meshes hold one or more
//! triangle geometries (glTF mesh primitives); instances place a mesh with an
//! affine transform. A mesh used by several instances is stored once.

mod builtin;
mod gltf_load;
mod keys;
mod options;
mod order;
mod plan;
mod stress;
pub mod topology;

pub use builtin::{box_geometry, builtin_names, builtin_scene, grid_stress_rays, torus_geometry};
pub use keys::KeyTable;
pub use options::{BlasMode, BuildOptions, Instancing, Leaves, Splits};
pub use order::BuildOrder;
pub use plan::{BlasLimits, BuildPlan, PlannedEntry, PlannedGeometry};
pub use stress::{stress_case, stress_names, StressCase, LAYER_GAPS};

pub use crate::rays::Camera;

use crate::error::{Error, Result};
use glam::{DAffine3, DVec3};
use std::collections::HashMap;

/// One triangle geometry: positions welded by exact value, so triangles that
/// share a vertex position share its index (the edge-merge rule relies on it).
#[derive(Debug, Clone, Default)]
pub struct Geometry {
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl Geometry {
    /// Builds a geometry from positions and triangles, welding equal positions.
    /// Triangle order (and so primitive ids) is kept.
    pub fn new(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<Self> {
        let mut map: HashMap<[u32; 3], u32> = HashMap::new();
        let mut remap = Vec::with_capacity(positions.len());
        let mut welded = Vec::new();
        for (i, p) in positions.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(Error::Scene(format!("vertex {i} is not finite: {p:?}")));
            }
            // +0.0 and -0.0 are one position.
            let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
            let idx = *map.entry(key).or_insert_with(|| {
                welded.push(*p);
                (welded.len() - 1) as u32
            });
            remap.push(idx);
        }
        let mut tris = Vec::with_capacity(triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            let mut out = [0u32; 3];
            for k in 0..3 {
                let i = tri[k] as usize;
                if i >= remap.len() {
                    return Err(Error::Scene(format!(
                        "triangle {t} uses vertex {i}, but there are {} vertices",
                        remap.len()
                    )));
                }
                out[k] = remap[i];
            }
            tris.push(out);
        }
        Ok(Self {
            positions: welded,
            triangles: tris,
        })
    }
}

/// A mesh: one BLAS with one geometry per entry.
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    pub name: String,
    pub geometries: Vec<Geometry>,
}

/// A placement of a mesh in the world.
#[derive(Debug, Clone)]
pub struct Instance {
    pub name: String,
    pub mesh: usize,
    pub transform: DAffine3,
}

/// A scene: meshes, instances and a default camera.
#[derive(Debug, Clone)]
pub struct Scene {
    pub name: String,
    pub meshes: Vec<Mesh>,
    pub instances: Vec<Instance>,
    pub camera: Camera,
    /// What loading skipped (glTF point and line primitives), for the
    /// caller to show.
    pub warnings: Vec<String>,
}

impl Scene {
    /// Parses a `.glb` (or self-contained `.gltf`) held in memory; `name`
    /// names it in messages. External buffers cannot be resolved here.
    pub fn from_gltf_slice(name: &str, bytes: &[u8]) -> Result<Self> {
        let scene = gltf_load::load_slice(std::path::Path::new(name), bytes, None)?;
        scene.validate()?;
        Ok(scene)
    }

    /// Loads `builtin:NAME` or a `.glb`/`.gltf` path.
    pub fn load(spec: &str) -> Result<Self> {
        let scene = if let Some(name) = spec.strip_prefix("builtin:") {
            builtin_scene(name)?
        } else {
            gltf_load::load(std::path::Path::new(spec))?
        };
        scene.validate()?;
        Ok(scene)
    }

    /// Builds a scene from meshes and instances, with a camera framing it.
    pub fn new(name: &str, meshes: Vec<Mesh>, instances: Vec<Instance>) -> Result<Self> {
        let mut s = Self {
            name: name.to_string(),
            meshes,
            instances,
            camera: Camera {
                eye: [0.0, 0.0, 1.0],
                lookat: [0.0; 3],
                up: [0.0, 1.0, 0.0],
                fov_y_deg: 40.0,
            },
            warnings: Vec::new(),
        };
        s.validate()?;
        s.camera = s.framing_camera(DVec3::new(1.0, 0.6, 1.4), DVec3::Y);
        Ok(s)
    }

    /// Checks what the GPU path and the reference assume.
    pub fn validate(&self) -> Result<()> {
        if self.instance_triangle_count() == 0 {
            return Err(Error::Scene(format!(
                "scene {:?} has no triangles to trace",
                self.name
            )));
        }
        for inst in &self.instances {
            if inst.mesh >= self.meshes.len() {
                return Err(Error::Scene(format!(
                    "instance {:?} refers to mesh {} of {}",
                    inst.name,
                    inst.mesh,
                    self.meshes.len()
                )));
            }
            let m = inst.transform.matrix3.to_cols_array();
            if !m
                .iter()
                .chain(inst.transform.translation.as_ref())
                .all(|c| c.is_finite())
            {
                return Err(Error::Scene(format!(
                    "instance {:?} has a non-finite transform",
                    inst.name
                )));
            }
        }
        for (mi, m) in self.meshes.iter().enumerate() {
            for (gi, g) in m.geometries.iter().enumerate() {
                if let Some(p) = g
                    .positions
                    .iter()
                    .find(|p| !p.iter().all(|c| c.is_finite()))
                {
                    return Err(Error::Scene(format!(
                        "mesh {mi} ({:?}) geometry {gi} has a non-finite vertex {p:?}",
                        m.name
                    )));
                }
            }
        }
        Ok(())
    }

    /// Triangles as traced (instanced meshes counted once per instance).
    pub fn instance_triangle_count(&self) -> usize {
        self.instances
            .iter()
            .filter_map(|i| self.meshes.get(i.mesh))
            .map(|m| {
                m.geometries
                    .iter()
                    .map(|g| g.triangles.len())
                    .sum::<usize>()
            })
            .sum()
    }

    /// Triangles stored (each mesh once).
    pub fn unique_triangle_count(&self) -> usize {
        self.meshes
            .iter()
            .flat_map(|m| &m.geometries)
            .map(|g| g.triangles.len())
            .sum()
    }

    /// A copy whose triangles are stored in `order` within each geometry:
    /// the scene as a user would pre-sort it by hand (primitive ids follow
    /// the new order). The tracer does this itself without changing ids.
    pub fn presorted(&self, order: BuildOrder) -> Scene {
        let mut s = self.clone();
        for m in &mut s.meshes {
            for g in &mut m.geometries {
                let boxes = plan::triangle_boxes(g);
                let tris = order
                    .permutation(&boxes)
                    .iter()
                    .map(|&t| g.triangles[t as usize])
                    .collect();
                g.triangles = tris;
            }
        }
        s.name = format!("{}-presorted", self.name);
        s
    }

    /// The world-space corners of triangle `prim` of geometry `geom` of
    /// instance `inst`, in f64 (None for ids the scene does not have).
    pub fn world_triangle(&self, inst: u32, geom: u32, prim: u32) -> Option<[DVec3; 3]> {
        let i = self.instances.get(inst as usize)?;
        let g = self.meshes.get(i.mesh)?.geometries.get(geom as usize)?;
        let t = g.triangles.get(prim as usize)?;
        Some(t.map(|v| {
            i.transform
                .transform_point3(DVec3::from(g.positions[v as usize].map(f64::from)))
        }))
    }

    /// The unit geometric normal of a triangle in world space, by its
    /// winding ((v1 - v0) x (v2 - v0); glTF's counter-clockwise front face
    /// points out of a closed mesh); zero for degenerate triangles.
    pub fn geometric_normal(&self, inst: u32, geom: u32, prim: u32) -> Option<DVec3> {
        let [a, b, c] = self.world_triangle(inst, geom, prim)?;
        Some((b - a).cross(c - a).normalize_or_zero())
    }

    /// A name for instance `inst` to show users: its glTF node name, else
    /// its mesh's name, else `#inst`.
    pub fn part_name(&self, inst: u32) -> String {
        let Some(i) = self.instances.get(inst as usize) else {
            return format!("#{inst}");
        };
        let mesh = self.meshes.get(i.mesh).map_or("", |m| m.name.as_str());
        if !i.name.is_empty() {
            i.name.clone()
        } else if !mesh.is_empty() {
            mesh.to_string()
        } else {
            format!("#{inst}")
        }
    }

    /// World-space bounding box (min, max).
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for inst in &self.instances {
            for g in &self.meshes[inst.mesh].geometries {
                for tri in &g.triangles {
                    for &v in tri {
                        let p = inst
                            .transform
                            .transform_point3(DVec3::from(g.positions[v as usize].map(f64::from)));
                        lo = lo.min(p);
                        hi = hi.max(p);
                    }
                }
            }
        }
        (lo, hi)
    }

    /// The length scale that tolerances follow: the bounding box diagonal
    /// plus its distance from the origin (f32 precision follows magnitude).
    pub fn scale(&self) -> f64 {
        let (lo, hi) = self.bounds();
        (hi - lo).length() + lo.abs().max(hi.abs()).max_element()
    }

    /// A camera looking at the bounding sphere from direction `dir`, framing it.
    pub fn framing_camera(&self, dir: DVec3, up: DVec3) -> Camera {
        let (lo, hi) = self.bounds();
        let center = (lo + hi) * 0.5;
        let radius = ((hi - lo).length() * 0.5).max(1e-6);
        let fov: f64 = 40.0;
        let dist = radius / (fov.to_radians() * 0.5).sin() * 1.02;
        let eye = center + dir.normalize() * dist;
        Camera {
            eye: eye.to_array(),
            lookat: center.to_array(),
            up: up.to_array(),
            fov_y_deg: fov,
        }
    }
}
