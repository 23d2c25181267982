//! glTF 2.0 (`.glb` / `.gltf`) triangle meshes: positions and indices only,
//! node transforms composed; each mesh primitive is one geometry, each node
//! with a mesh one instance. Images and materials are never decoded.

use super::{Geometry, Instance, Mesh, Scene};
use crate::error::{Error, Result};
use glam::{DAffine3, DMat4, DVec3};
use gltf::mesh::Mode;
use std::collections::HashMap;
use std::path::Path;

fn io_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

pub fn load(path: &Path) -> Result<Scene> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let gltf = gltf::Gltf::from_slice(&bytes)
        .map_err(|e| Error::Scene(format!("{}: malformed glTF: {e}", path.display())))?;
    let base = path.parent();
    let buffers = gltf::import_buffers(&gltf.document, base, gltf.blob.clone())
        .map_err(|e| Error::Scene(format!("{}: cannot load buffers: {e}", path.display())))?;
    let doc = &gltf.document;

    // Meshes are loaded when a node first uses them; later uses instance them.
    let mut mesh_of: HashMap<usize, usize> = HashMap::new();
    let mut meshes = Vec::new();
    let mut instances = Vec::new();
    let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(s) => s.nodes().collect(),
        None => doc.nodes().collect(),
    };
    // Depth-first in document order: push in reverse, pop in order.
    let mut stack: Vec<(gltf::Node, DMat4, usize)> = roots
        .into_iter()
        .rev()
        .map(|n| (n, DMat4::IDENTITY, 0))
        .collect();
    while let Some((node, parent, depth)) = stack.pop() {
        if depth > 256 {
            return Err(Error::Scene(format!(
                "{}: node hierarchy deeper than 256 (a cycle?)",
                path.display()
            )));
        }
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
        let world = parent * local;
        if let Some(mesh) = node.mesh().filter(|m| has_triangles(m)) {
            let index = match mesh_of.get(&mesh.index()) {
                Some(&i) => i,
                None => {
                    let m = load_mesh(path, &mesh, &buffers)?;
                    meshes.push(m);
                    mesh_of.insert(mesh.index(), meshes.len() - 1);
                    meshes.len() - 1
                }
            };
            let name = node
                .name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("node{}", node.index()));
            instances.push(Instance {
                name,
                mesh: index,
                transform: DAffine3::from_mat4(world),
            });
        }
        let children: Vec<_> = node.children().collect();
        for child in children.into_iter().rev() {
            stack.push((child, world, depth + 1));
        }
    }
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut scene = Scene::new(&name, meshes, instances)?;
    scene.camera = scene.framing_camera(DVec3::new(1.0, 0.6, 1.4), DVec3::Y);
    Ok(scene)
}

fn has_triangles(mesh: &gltf::Mesh) -> bool {
    mesh.primitives().any(|p| {
        matches!(
            p.mode(),
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        )
    })
}

/// Geometry ids count the mesh's triangle primitives that have triangles, in
/// order; point and line primitives are skipped.
fn load_mesh(path: &Path, mesh: &gltf::Mesh, buffers: &[gltf::buffer::Data]) -> Result<Mesh> {
    let mut geometries = Vec::new();
    for prim in mesh.primitives() {
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let Some(positions) = reader.read_positions() else {
            continue;
        };
        let positions: Vec<[f32; 3]> = positions.collect();
        let indices: Vec<u32> = match reader.read_indices() {
            Some(i) => i.into_u32().collect(),
            None => (0..positions.len() as u32).collect(),
        };
        let triangles: Vec<[u32; 3]> = match prim.mode() {
            Mode::Triangles => indices
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            Mode::TriangleStrip => (2..indices.len())
                .map(|i| {
                    if i % 2 == 0 {
                        [indices[i - 2], indices[i - 1], indices[i]]
                    } else {
                        [indices[i - 1], indices[i - 2], indices[i]]
                    }
                })
                .collect(),
            Mode::TriangleFan => (2..indices.len())
                .map(|i| [indices[0], indices[i - 1], indices[i]])
                .collect(),
            // Points and lines have no surface to hit.
            _ => continue,
        };
        let g = Geometry::new(&positions, &triangles).map_err(|e| {
            let e = match e {
                Error::Scene(m) => m,
                other => other.to_string(),
            };
            Error::Scene(format!(
                "{}: mesh {:?} primitive {}: {e}",
                path.display(),
                mesh.name().unwrap_or(""),
                prim.index()
            ))
        })?;
        if !g.triangles.is_empty() {
            geometries.push(g);
        }
    }
    Ok(Mesh {
        name: mesh
            .name()
            .map(str::to_string)
            .unwrap_or_else(|| format!("mesh{}", mesh.index())),
        geometries,
    })
}
