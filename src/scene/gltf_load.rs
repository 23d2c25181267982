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

/// Every buffer's bytes: the GLB's binary chunk, a base64 `data:` URI, or
/// a file relative to `base` (gltf's own loader would also decode images,
/// which multihit never needs).
fn load_buffers(
    doc: &gltf::Document,
    base: Option<&Path>,
    blob: Option<&[u8]>,
) -> std::result::Result<Vec<Vec<u8>>, String> {
    use base64::Engine as _;
    doc.buffers()
        .map(|b| match b.source() {
            gltf::buffer::Source::Bin => blob.map(<[u8]>::to_vec).ok_or_else(|| {
                format!(
                    "buffer {} is the GLB binary chunk, which is missing",
                    b.index()
                )
            }),
            gltf::buffer::Source::Uri(u) if u.starts_with("data:") => {
                let (_, data) = u.split_once(";base64,").ok_or_else(|| {
                    format!("buffer {}: a data URI that is not base64", b.index())
                })?;
                base64::engine::general_purpose::STANDARD
                    .decode(data)
                    .map_err(|e| format!("buffer {}: bad base64: {e}", b.index()))
            }
            gltf::buffer::Source::Uri(u) => {
                let file = base.unwrap_or(Path::new(".")).join(percent_decoded(u));
                std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))
            }
        })
        .collect()
}

/// A URI's %XX escapes decoded (file names with spaces and the like).
fn percent_decoded(u: &str) -> String {
    let b = u.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (c, _, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

pub fn load(path: &Path) -> Result<Scene> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    load_slice(path, &bytes, path.parent())
}

/// `bytes` of the file `path` names (for messages); external buffers are
/// read relative to `base`, and refused without one.
pub fn load_slice(path: &Path, bytes: &[u8], base: Option<&Path>) -> Result<Scene> {
    // The gltf crate panics on some malformed files (an out-of-range
    // POSITION accessor in its own validation, an index accessor of floats
    // in its reader): references are checked first, and any panic left is
    // still turned into an error.
    std::panic::catch_unwind(|| load_checked(path, bytes, base)).unwrap_or_else(|_| {
        Err(Error::Scene(format!(
            "{}: malformed glTF (the glTF parser failed on it)",
            path.display()
        )))
    })
}

/// Accessor references of primitives, which the gltf crate indexes
/// without checking.
fn check_references(path: &Path, doc: &gltf::json::Root) -> Result<()> {
    let n = doc.accessors.len();
    for (mi, m) in doc.meshes.iter().enumerate() {
        for (pi, p) in m.primitives.iter().enumerate() {
            let bad = p
                .attributes
                .values()
                .chain(p.indices.as_ref())
                .find(|a| a.value() >= n);
            if let Some(a) = bad {
                return Err(Error::Scene(format!(
                    "{}: malformed glTF: mesh {mi} primitive {pi} uses accessor {}, but there are {n}",
                    path.display(),
                    a.value()
                )));
            }
        }
    }
    Ok(())
}

fn load_checked(path: &Path, bytes: &[u8], base: Option<&Path>) -> Result<Scene> {
    let malformed =
        |e: gltf::Error| Error::Scene(format!("{}: malformed glTF: {e}", path.display()));
    let raw = gltf::Gltf::from_slice_without_validation(bytes).map_err(malformed)?;
    check_references(path, raw.document.as_json())?;
    let gltf = gltf::Gltf::from_slice(bytes).map_err(malformed)?;
    let doc = &gltf.document;
    if base.is_none() {
        if let Some(b) = doc
            .buffers()
            .find(|b| matches!(b.source(), gltf::buffer::Source::Uri(u) if !u.starts_with("data:")))
        {
            return Err(Error::Scene(format!(
                "{}: buffer {} refers to an external file, which needs a path",
                path.display(),
                b.index()
            )));
        }
    }
    let buffers = load_buffers(doc, base, gltf.blob.as_deref()).map_err(|e| {
        let external: Vec<String> = doc
            .buffers()
            .filter_map(|b| match b.source() {
                gltf::buffer::Source::Uri(u) if !u.starts_with("data:") => Some(u.to_string()),
                _ => None,
            })
            .collect();
        Error::Scene(format!(
            "{}: cannot load buffers{}: {e}",
            path.display(),
            if external.is_empty() {
                String::new()
            } else {
                format!(" (external: {})", external.join(", "))
            }
        ))
    })?;
    for (i, (b, data)) in doc.buffers().zip(&buffers).enumerate() {
        if data.len() < b.length() {
            return Err(Error::Scene(format!(
                "{}: buffer {i} holds {} bytes, {} declared (truncated file?)",
                path.display(),
                data.len(),
                b.length()
            )));
        }
    }
    let mut warnings = Vec::new();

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
        if let Some(mesh) = node.mesh().filter(|m| {
            let keep = has_triangles(m);
            if !keep && !mesh_of.contains_key(&m.index()) {
                mesh_of.insert(m.index(), usize::MAX);
                warnings.push(format!(
                    "{}: mesh {:?} has only point or line primitives: skipped",
                    path.display(),
                    m.name().unwrap_or("")
                ));
            }
            keep
        }) {
            let index = match mesh_of.get(&mesh.index()) {
                Some(&i) => i,
                None => {
                    let m = load_mesh(path, &mesh, &buffers, &mut warnings)?;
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
    if meshes.iter().all(|m| m.geometries.is_empty()) {
        return Err(Error::Scene(format!(
            "{}: no triangles to trace{}",
            path.display(),
            if warnings.is_empty() {
                String::new()
            } else {
                format!(" ({})", warnings.join("; "))
            }
        )));
    }
    let mut scene = Scene::new(&name, meshes, instances)?;
    scene.camera = scene.framing_camera(DVec3::new(1.0, 0.6, 1.4), DVec3::Y);
    scene.warnings = warnings;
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
fn load_mesh(
    path: &Path,
    mesh: &gltf::Mesh,
    buffers: &[Vec<u8>],
    warnings: &mut Vec<String>,
) -> Result<Mesh> {
    let mut geometries = Vec::new();
    for prim in mesh.primitives() {
        let what = || {
            format!(
                "{}: mesh {:?} primitive {}",
                path.display(),
                mesh.name().unwrap_or(""),
                prim.index()
            )
        };
        if !matches!(
            prim.mode(),
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            warnings.push(format!(
                "{}: {:?} primitive skipped (no surface to hit)",
                what(),
                prim.mode()
            ));
            continue;
        }
        // The reader slices buffers by the accessors' ranges: check them
        // first, so a malformed file is an error rather than a panic.
        use gltf::accessor::{DataType, Dimensions};
        for (label, acc) in [
            ("positions", prim.get(&gltf::Semantic::Positions)),
            ("indices", prim.indices()),
        ] {
            if let Some(acc) = acc {
                let typed = match label {
                    "positions" => {
                        acc.data_type() == DataType::F32 && acc.dimensions() == Dimensions::Vec3
                    }
                    _ => {
                        matches!(
                            acc.data_type(),
                            DataType::U8 | DataType::U16 | DataType::U32
                        ) && acc.dimensions() == Dimensions::Scalar
                    }
                };
                let checked = if typed {
                    check_accessor(&acc, buffers)
                } else {
                    Err(format!(
                        "{:?} {:?} is not a valid {label} type",
                        acc.data_type(),
                        acc.dimensions()
                    ))
                };
                checked.map_err(|m| {
                    Error::Scene(format!("{}: {label} accessor {}: {m}", what(), acc.index()))
                })?;
            }
        }
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d[..]));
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

/// Whether an accessor's elements lie inside its buffer view and the view
/// inside its buffer.
fn check_accessor(acc: &gltf::Accessor, buffers: &[Vec<u8>]) -> std::result::Result<(), String> {
    if acc.sparse().is_some() {
        return Err("sparse accessors are not supported".into());
    }
    let Some(view) = acc.view() else {
        return Err("no buffer view".into());
    };
    let data = buffers
        .get(view.buffer().index())
        .ok_or_else(|| format!("buffer {} is missing", view.buffer().index()))?;
    let view_end = view
        .offset()
        .checked_add(view.length())
        .filter(|&e| e <= data.len())
        .ok_or_else(|| {
            format!(
                "buffer view {} ({} + {} bytes) runs past its buffer ({} bytes)",
                view.index(),
                view.offset(),
                view.length(),
                data.len()
            )
        })?;
    let _ = view_end;
    let elem = acc.size();
    let stride = view.stride().unwrap_or(elem);
    let need = match acc.count() {
        0 => 0,
        n => (n - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(elem))
            .and_then(|x| x.checked_add(acc.offset()))
            .ok_or("element range overflows")?,
    };
    if need > view.length() {
        return Err(format!(
            "{} elements of {} bytes need {need} bytes of a {}-byte view",
            acc.count(),
            elem,
            view.length()
        ));
    }
    Ok(())
}
