//! `multihit._multihit`: the Rust half of the Python package. It takes
//! contiguous, typed numpy arrays (the Python half, `pysrc/multihit`,
//! checks shapes and dtypes and gives the friendly API), releases the
//! interpreter around every trace and build, and hands each result over as
//! numpy arrays that own the Rust `Vec`s they were built in (no copy).
//! Library errors become Python exceptions with the library's message; a
//! Rust panic becomes a `RuntimeError`, never an abort.

use multihit::solid::inside::{classify, InsideRule};
use multihit::solid::xray::{beam, xray, Attenuation, View};
use multihit::solid::{Pairer, Pairing};
use multihit::{
    Backend, BuildOptions, Context, ContextOptions, Error, HitList, MaxHits, Method, Query, Ray,
    Rays, SortMode,
};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex, Weak};

/// The extension's allocations (the hit lists, the numpy arrays' buffers)
/// come from mimalloc, which keeps freed pages for the next call: with
/// glibc's allocator a warm `list_intersections` on m35 at 512x512, each
/// result freed before the next call, took 6,926 minor page faults to
/// touch fresh result vectors every call, with mimalloc none
/// (`benches/python_vs_open3d.py --no-open3d --drop-results`;
/// docs/python.md, "Speed"). The price: what it keeps raises the
/// process's peak RSS by 40-75 MB.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The library's error as the Python exception a caller expects.
fn py_err(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Scene(_) | Error::Rays(_) | Error::Query(_) | Error::Limit(_) => {
            PyValueError::new_err(msg)
        }
        Error::Io { ref message, .. } if message.contains("No such file") => {
            PyFileNotFoundError::new_err(msg)
        }
        Error::Io { .. } => PyOSError::new_err(msg),
        _ => PyRuntimeError::new_err(msg),
    }
}

/// Runs `f` without the interpreter lock, turning errors and panics into
/// Python exceptions.
fn detached<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> multihit::Result<T> + Send,
) -> PyResult<T> {
    match py.detach(|| catch_unwind(AssertUnwindSafe(f))) {
        Ok(r) => r.map_err(py_err),
        Err(p) => {
            let what = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error (a multihit bug; please report it): panic: {what}"
            )))
        }
    }
}

/// One device context per device selection, shared by the tracers on it.
fn context(py: Python<'_>, device: Option<String>) -> PyResult<Arc<Context>> {
    static CONTEXTS: Mutex<Option<HashMap<Option<String>, Weak<Context>>>> = Mutex::new(None);
    let mut guard = CONTEXTS
        .lock()
        .map_err(|_| PyRuntimeError::new_err("context cache poisoned"))?;
    let map = guard.get_or_insert_with(HashMap::new);
    if let Some(ctx) = map.get(&device).and_then(Weak::upgrade) {
        return Ok(ctx);
    }
    let d = device.clone();
    let ctx = detached(py, move || {
        Context::new(&ContextOptions {
            device: d,
            ..Default::default()
        })
    })?;
    map.insert(device, Arc::downgrade(&ctx));
    Ok(ctx)
}

fn rows<'a, T: numpy::Element>(
    a: &'a PyReadonlyArray2<'_, T>,
    cols: usize,
    what: &str,
) -> PyResult<&'a [T]> {
    let shape = a.shape();
    if shape[1] != cols {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape (n, {cols}), not {shape:?}"
        )));
    }
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} must be C-contiguous")))
}

/// (instance, geometry, world-space vertices, triangles) of one geometry.
type WorldMesh<'py> = (
    u32,
    u32,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<u32>>,
);

/// A scene: meshes placed by instances (parts).
#[pyclass(frozen, module = "multihit._multihit")]
struct Scene {
    inner: Arc<multihit::Scene>,
}

#[pymethods]
impl Scene {
    /// A `.glb`/`.gltf` path or `builtin:NAME`.
    #[staticmethod]
    fn load(py: Python<'_>, spec: String) -> PyResult<Self> {
        let s = detached(py, move || multihit::Scene::load(&spec))?;
        Ok(Self { inner: Arc::new(s) })
    }

    /// Meshes as (vertices (V,3) float32, triangles (T,3) uint32), each
    /// placed by a row-major 4x4 transform (or the identity) and named.
    #[staticmethod]
    #[pyo3(signature = (meshes, transforms, names))]
    fn from_meshes(
        meshes: Vec<(PyReadonlyArray2<'_, f32>, PyReadonlyArray2<'_, u32>)>,
        transforms: Vec<PyReadonlyArray2<'_, f64>>,
        names: Vec<String>,
    ) -> PyResult<Self> {
        use multihit::scene::{Geometry, Instance, Mesh};
        if meshes.is_empty() {
            return Err(PyValueError::new_err("invalid scene: no meshes"));
        }
        if transforms.len() != meshes.len() || names.len() != meshes.len() {
            return Err(PyValueError::new_err("one transform and one name per mesh"));
        }
        let mut ms = Vec::with_capacity(meshes.len());
        let mut inst = Vec::with_capacity(meshes.len());
        for (i, ((v, t), (m, name))) in meshes.iter().zip(transforms.iter().zip(&names)).enumerate()
        {
            let v = rows(v, 3, "vertices")?;
            let t = rows(t, 3, "triangles")?;
            let pos: Vec<[f32; 3]> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            let tri: Vec<[u32; 3]> = t.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            let g = Geometry::new(&pos, &tri).map_err(py_err)?;
            let m = m.as_array();
            if m.shape() != [4, 4] {
                return Err(PyValueError::new_err(format!(
                    "transform {i} must be 4x4, not {:?}",
                    m.shape()
                )));
            }
            let mat = glam::DMat4::from_cols_array_2d(&[
                [m[[0, 0]], m[[1, 0]], m[[2, 0]], m[[3, 0]]],
                [m[[0, 1]], m[[1, 1]], m[[2, 1]], m[[3, 1]]],
                [m[[0, 2]], m[[1, 2]], m[[2, 2]], m[[3, 2]]],
                [m[[0, 3]], m[[1, 3]], m[[2, 3]], m[[3, 3]]],
            ]);
            ms.push(Mesh {
                name: name.clone(),
                geometries: vec![g],
            });
            inst.push(Instance {
                name: name.clone(),
                mesh: i,
                transform: glam::DAffine3::from_mat4(mat),
            });
        }
        let s = multihit::Scene::new("arrays", ms, inst).map_err(py_err)?;
        Ok(Self { inner: Arc::new(s) })
    }

    /// Every (instance, geometry) in world space: a list of (instance,
    /// geometry, vertices (V*3,) float32, triangles (T*3,) uint32), for
    /// handing the same triangles to another engine.
    fn world_meshes<'py>(&self, py: Python<'py>) -> Vec<WorldMesh<'py>> {
        let mut out = Vec::new();
        for (ii, inst) in self.inner.instances.iter().enumerate() {
            for (gi, g) in self.inner.meshes[inst.mesh].geometries.iter().enumerate() {
                let v: Vec<f32> = g
                    .positions
                    .iter()
                    .flat_map(|p| {
                        let w = inst
                            .transform
                            .transform_point3(glam::DVec3::from(p.map(f64::from)));
                        [w.x as f32, w.y as f32, w.z as f32]
                    })
                    .collect();
                let t: Vec<u32> = g.triangles.iter().flatten().copied().collect();
                out.push((ii as u32, gi as u32, v.into_pyarray(py), t.into_pyarray(py)));
            }
        }
        out
    }

    /// The world-space bounding box (lo, hi).
    fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let (lo, hi) = self.inner.bounds();
        (lo.to_array(), hi.to_array())
    }

    /// Scene instances (parts).
    #[getter]
    fn parts(&self) -> usize {
        self.inner.instances.len()
    }

    /// Triangles as traced (instanced meshes counted per instance).
    #[getter]
    fn triangles(&self) -> usize {
        self.inner.instance_triangle_count()
    }

    /// Part names (glTF node, else mesh name, else `#i`).
    fn part_names(&self) -> Vec<String> {
        (0..self.inner.instances.len() as u32)
            .map(|i| self.inner.part_name(i))
            .collect()
    }

    /// The default camera's rays, (height, width, 6) float32.
    fn camera_rays<'py>(
        &self,
        py: Python<'py>,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let rays = Rays::camera(&self.inner.camera, width, height).map_err(py_err)?;
        let flat: Vec<f32> = rays
            .rays
            .iter()
            .flat_map(|r| {
                [
                    r.origin[0],
                    r.origin[1],
                    r.origin[2],
                    r.dir[0],
                    r.dir[1],
                    r.dir[2],
                ]
            })
            .collect();
        Ok(flat.into_pyarray(py))
    }
}

fn backend_of(name: &str) -> PyResult<Backend> {
    Ok(match name {
        "auto" | "compute" => Backend::Compute,
        "pipeline" => Backend::Pipeline,
        "query" => Backend::RayQuery,
        "wgsl" => Backend::Wgsl,
        other => {
            return Err(PyValueError::new_err(format!(
                "backend must be auto, pipeline, query, wgsl or compute, not {other:?}"
            )))
        }
    })
}

fn method_of(name: &str) -> PyResult<Method> {
    Ok(match name {
        "gather" => Method::Gather,
        "cull" => Method::Cull,
        "next-hit" | "next_hit" => Method::NextHit,
        "eps-retrace" | "eps_retrace" => Method::EpsRetrace,
        "first-hit" | "first_hit" => Method::FirstHit,
        other => {
            return Err(PyValueError::new_err(format!(
                "method must be gather, cull, next-hit, eps-retrace or first-hit, not {other:?}"
            )))
        }
    })
}

/// (R, 6) float32 rays with one interval; `image`: (width, height) where
/// they came as a (height, width, 6) grid, so 8x8 blocks of neighbouring
/// rays are traced together (the compute backend's packets need it). Not
/// yet validated: every `multihit::Tracer` entry point validates its rays
/// (a second pass over them was 1-2 ms of a 60 ms call on truck); callers
/// that trace no other way use `valid_rays_of`.
fn rays_of(
    a: &PyReadonlyArray2<'_, f32>,
    tmin: f32,
    tmax: f32,
    image: Option<(u32, u32)>,
) -> PyResult<Rays> {
    let v = rows(a, 6, "rays")?;
    let list = par_fill(v.len() / 6, |i| {
        let c = &v[6 * i..6 * i + 6];
        Ray {
            origin: [c[0], c[1], c[2]],
            tmin,
            dir: [c[3], c[4], c[5]],
            tmax,
        }
    });
    let mut rays = Rays {
        rays: list,
        image: None,
    };
    if let Some((w, h)) = image {
        if w as u64 * h as u64 == rays.len() as u64 {
            rays.image = Some((w, h));
        }
    }
    Ok(rays)
}

/// `f(0), .., f(n - 1)` on all cores in runs, written straight into the
/// vector's uninitialised room: rayon's `collect` of a per-element
/// parallel iterator split the work element by element (512x512 rays
/// from numpy: 1.7 ms that way, 0.46 in runs, 0.68 on one core).
fn par_fill<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    const RUN: usize = 1 << 14;
    let mut out = Vec::with_capacity(n);
    out.spare_capacity_mut()[..n]
        .par_chunks_mut(RUN)
        .enumerate()
        .for_each(|(k, run)| {
            for (j, x) in run.iter_mut().enumerate() {
                x.write(f(k * RUN + j));
            }
        });
    // SAFETY: the runs cover the first n uninitialised elements, and each
    // element of each run was written above.
    unsafe { out.set_len(n) };
    out
}

/// `rays_of` over [0, inf), validated (NaN, zero directions).
fn valid_rays_of(a: &PyReadonlyArray2<'_, f32>) -> PyResult<Rays> {
    let rays = rays_of(a, 0.0, f32::INFINITY, None)?;
    rays.validate().map_err(py_err)?;
    Ok(rays)
}

/// A scene on a device, ready to trace.
#[pyclass(frozen, module = "multihit._multihit")]
struct Tracer {
    tracer: multihit::Tracer,
    scene: Arc<multihit::Scene>,
    backend: Backend,
}

#[pymethods]
impl Tracer {
    #[new]
    #[pyo3(signature = (scene, backend = "auto", device = None, bvh_cache = false))]
    fn new(
        py: Python<'_>,
        scene: &Scene,
        backend: &str,
        device: Option<String>,
        bvh_cache: bool,
    ) -> PyResult<Self> {
        let backend = backend_of(backend)?;
        let ctx = context(py, device)?;
        let s = scene.inner.clone();
        // A tracer traces with its one backend: the compute backend's
        // skips the driver's BVH.
        let options = BuildOptions {
            own_bvh: backend == Backend::Compute,
            compute_only: backend == Backend::Compute,
            bvh_cache,
            ..Default::default()
        };
        // The compute backend's all-hit kernel for camera rays (what
        // list_intersections runs) is made while the own BVH builds, so
        // the first call does not pay for it.
        let prepare: Vec<Query> = if backend == Backend::Compute {
            let mut q = Query {
                backend,
                max_hits: MaxHits::All,
                barycentrics: true,
                ..Query::default()
            };
            q.traversal = q.traversal.resolve(ctx.info(), true).map_err(py_err)?;
            vec![q]
        } else {
            Vec::new()
        };
        let tracer = detached(py, move || {
            multihit::Tracer::with_pipelines(&ctx, &s, options, &prepare)
        })?;
        Ok(Self {
            tracer,
            scene: scene.inner.clone(),
            backend,
        })
    }

    /// The device's name and driver.
    #[getter]
    fn device(&self) -> String {
        let i = self.tracer.context().info();
        format!("{} ({})", i.name, i.driver_name)
    }

    /// The backend traced with ("pipeline", "query", "wgsl", "compute").
    #[getter]
    fn backend(&self) -> &'static str {
        match self.backend {
            Backend::Pipeline => "pipeline",
            Backend::RayQuery => "query",
            Backend::Wgsl => "wgsl",
            Backend::Compute => "compute",
        }
    }

    /// Traces (R, 6) float32 rays; returns a dict of numpy arrays (see
    /// `multihit.Hits`). `max_hits` None: every hit of every ray.
    #[pyo3(signature = (rays, max_hits, method, tmin, tmax, barycentrics, normals, capacity, image = None))]
    #[allow(clippy::too_many_arguments)]
    fn trace<'py>(
        &self,
        py: Python<'py>,
        rays: PyReadonlyArray2<'py, f32>,
        max_hits: Option<u32>,
        method: &str,
        tmin: f32,
        tmax: f32,
        barycentrics: bool,
        normals: bool,
        capacity: Option<u32>,
        image: Option<(u32, u32)>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let rays = rays_of(&rays, tmin, tmax, image)?;
        let mut query = Query {
            backend: self.backend,
            method: method_of(method)?,
            max_hits: max_hits.map_or(MaxHits::All, MaxHits::N),
            barycentrics,
            capacity: capacity.unwrap_or(Query::default().capacity),
            // The arrays returned hold no sort or traversal statistics.
            full_stats: false,
            ..Query::default()
        };
        if query.method == Method::FirstHit {
            query.max_hits = MaxHits::N(1);
        }
        // Every hit from the compute kernels, no capacity given: appended
        // on the device, sorted and merged on the host as they are read
        // back where trace_uncapped's sample says that pays (the same
        // hits; m35's all-hit kernel 0.6-0.7x the time, docs/backends.md).
        if query.backend == Backend::Compute
            && query.method == Method::Gather
            && query.max_hits == MaxHits::All
            && capacity.is_none()
        {
            query.sort = SortMode::Host;
        }
        let tracer = &self.tracer;
        let hits = detached(py, || {
            if query.max_hits == MaxHits::All {
                // No capacity given: the slots a sample of the rays needs,
                // in launches whose slots hold about the call's hits.
                if capacity.is_none() {
                    return Ok(tracer.trace_uncapped(&rays, &query)?.0);
                }
                Ok(tracer.trace_complete(&rays, &query)?.0)
            } else {
                tracer.trace(&rays, &query)
            }
        })?;
        to_dict(py, &self.scene, &rays, hits, barycentrics, normals)
    }

    /// Compares hits given as arrays (ray_splits, t_hit, instance_ids,
    /// geometry_ids, primitive_ids) with the CPU reference on these rays.
    #[pyo3(signature = (rays, ray_splits, t_hit, instance_ids, geometry_ids, primitive_ids, sorted = true, merged = true))]
    #[allow(clippy::too_many_arguments)]
    fn verify<'py>(
        &self,
        py: Python<'py>,
        rays: PyReadonlyArray2<'py, f32>,
        ray_splits: PyReadonlyArray1<'py, i64>,
        t_hit: PyReadonlyArray1<'py, f32>,
        instance_ids: PyReadonlyArray1<'py, u32>,
        geometry_ids: PyReadonlyArray1<'py, u32>,
        primitive_ids: PyReadonlyArray1<'py, u32>,
        sorted: bool,
        merged: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let rays = valid_rays_of(&rays)?;
        let (s, t, i, g, p) = (
            ray_splits.as_slice()?,
            t_hit.as_slice()?,
            instance_ids.as_slice()?,
            geometry_ids.as_slice()?,
            primitive_ids.as_slice()?,
        );
        if s.len() != rays.len() + 1 || [i.len(), g.len(), p.len()].iter().any(|&n| n != t.len()) {
            return Err(PyValueError::new_err("arrays of different lengths"));
        }
        let per_ray: Vec<Vec<multihit::Hit>> = (0..rays.len())
            .map(|r| {
                (s[r] as usize..s[r + 1] as usize)
                    .map(|k| multihit::Hit {
                        t: t[k],
                        prim: p[k],
                        geom: g[k],
                        inst: i[k],
                        bary: [0.0; 2],
                    })
                    .collect()
            })
            .collect();
        let list = HitList::from_rays(per_ray, u32::MAX, Some(MaxHits::All));
        let scene = self.scene.clone();
        let c = detached(py, move || {
            let reference = multihit::reference::Reference::new(&scene).trace(&rays);
            Ok(multihit::reference::compare(
                &list,
                &reference,
                multihit::reference::CompareOptions {
                    merge: merged,
                    sorted,
                },
            ))
        })?;
        let d = PyDict::new(py);
        d.set_item("rays", c.rays)?;
        d.set_item("exact_rays", c.exact_rays)?;
        d.set_item("missed", c.missed)?;
        d.set_item("extra", c.extra)?;
        d.set_item("order_errors", c.order_errors)?;
        d.set_item("max_dt", c.max_dt)?;
        d.set_item("examples", c.examples)?;
        Ok(d)
    }

    /// Shotlines: per ray, the parts crossed in order (entry and exit t,
    /// thickness, obliquity in degrees), from an all-hit sorted trace.
    fn shotlines<'py>(
        &self,
        py: Python<'py>,
        rays: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let rays = rays_of(&rays, 0.0, f32::INFINITY, None)?;
        let query = Query {
            backend: self.backend,
            ..Query::default()
        };
        let tracer = &self.tracer;
        let hits = detached(py, || Ok(tracer.trace_complete(&rays, &query)?.0))?;
        let pairer = Pairer::new(&self.scene, Pairing::Normals);
        let mut out = Vec::with_capacity(rays.len());
        for (i, r) in rays.rays.iter().enumerate() {
            let s = pairer.pair(r, hits.ray(i));
            let segs = PyDict::new(py);
            let col = |f: &dyn Fn(&multihit::solid::Segment) -> f64| -> Vec<f64> {
                s.segments.iter().map(f).collect()
            };
            segs.set_item(
                "part",
                s.segments
                    .iter()
                    .map(|g| g.part)
                    .collect::<Vec<_>>()
                    .into_pyarray(py),
            )?;
            segs.set_item("t_in", col(&|g| g.t_in).into_pyarray(py))?;
            segs.set_item("t_out", col(&|g| g.t_out).into_pyarray(py))?;
            segs.set_item("thickness", col(&|g| g.length).into_pyarray(py))?;
            segs.set_item(
                "obliquity_in_deg",
                col(&|g| g.obliquity_in_deg).into_pyarray(py),
            )?;
            segs.set_item(
                "obliquity_out_deg",
                col(&|g| g.obliquity_out_deg).into_pyarray(py),
            )?;
            segs.set_item("material_length", s.material_length)?;
            segs.set_item("unmatched_entries", s.unmatched_entries)?;
            segs.set_item("unmatched_exits", s.unmatched_exits)?;
            segs.set_item("overlaps", s.overlaps)?;
            out.push(segs);
        }
        Ok(out)
    }

    /// An X-ray of the scene: per pixel of a parallel beam, the path length
    /// through material (or with `mu`, a JSON file of attenuations, the
    /// absorbed fraction), row-major, row 0 at the top, float32.
    #[pyo3(signature = (view, width, height, mu = None))]
    fn xray<'py>(
        &self,
        py: Python<'py>,
        view: Option<[f64; 3]>,
        width: u32,
        height: u32,
        mu: Option<String>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let v = view.map_or(View::Camera, |d| View::Along(glam::DVec3::from(d)));
        let tracer = &self.tracer;
        let scene = self.scene.clone();
        let values = detached(py, move || {
            let att = mu
                .map(|p| Attenuation::read(std::path::Path::new(&p)))
                .transpose()?;
            let rays = beam(&scene, v, (width, height))?;
            let x = xray(tracer, &scene, rays, Pairing::Normals, att.as_ref())?;
            Ok(x.values().1.iter().map(|&v| v as f32).collect::<Vec<f32>>())
        })?;
        Ok(values.into_pyarray(py))
    }

    /// Whether each point (N, 3) float64 is inside a closed part, by
    /// crossing parity or winding number along `directions` (odd)
    /// directions, majority vote.
    #[pyo3(signature = (points, directions = 7, rule = "parity"))]
    fn contains<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
        directions: u32,
        rule: &str,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let rule = match rule {
            "parity" => InsideRule::Parity,
            "winding" => InsideRule::Winding,
            other => {
                return Err(PyValueError::new_err(format!(
                    "rule must be parity or winding, not {other:?}"
                )))
            }
        };
        let p = rows(&points, 3, "points")?;
        let pts: Vec<glam::DVec3> = p
            .chunks_exact(3)
            .map(|c| glam::DVec3::new(c[0], c[1], c[2]))
            .collect();
        let tracer = &self.tracer;
        let scene = self.scene.clone();
        let inside = detached(py, move || {
            let c = classify(tracer, &scene, &pts, directions, rule)?;
            Ok(c.iter()
                .map(|x| !x.inside.is_empty())
                .collect::<Vec<bool>>())
        })?;
        Ok(inside.into_pyarray(py))
    }
}

/// The hits' fields as arrays (`uv`: two per hit, or none).
struct Columns {
    t: Vec<f32>,
    inst: Vec<u32>,
    geom: Vec<u32>,
    prim: Vec<u32>,
    uv: Vec<f32>,
}

/// The hits' fields in one pass over them (five passes took 10 ms of a
/// 250 ms call on shells at 512x512), on every core (the device is idle
/// by now), written straight into the arrays' uninitialised room: zeroing
/// them first was a memset of 24 bytes a hit on one core.
fn columns(hits: &[multihit::Hit], barycentrics: bool) -> Columns {
    const RUN: usize = 1 << 14;
    let n = hits.len();
    let uv_n = if barycentrics { 2 * n } else { 0 };
    let (mut t, mut inst, mut geom, mut prim, mut uv) = (
        Vec::<f32>::with_capacity(n),
        Vec::<u32>::with_capacity(n),
        Vec::<u32>::with_capacity(n),
        Vec::<u32>::with_capacity(n),
        Vec::<f32>::with_capacity(uv_n),
    );
    // Each run's barycentrics right after its other fields, while its hits
    // are in cache (a second pass over all the hits read them from memory
    // again); without them, an empty run for each.
    let runs = n.div_ceil(RUN);
    let uv_runs: Vec<&mut [std::mem::MaybeUninit<f32>]> = if barycentrics {
        uv.spare_capacity_mut()[..uv_n]
            .chunks_mut(2 * RUN)
            .collect()
    } else {
        (0..runs).map(|_| &mut [][..]).collect()
    };
    t.spare_capacity_mut()[..n]
        .par_chunks_mut(RUN)
        .zip(inst.spare_capacity_mut()[..n].par_chunks_mut(RUN))
        .zip(geom.spare_capacity_mut()[..n].par_chunks_mut(RUN))
        .zip(prim.spare_capacity_mut()[..n].par_chunks_mut(RUN))
        .zip(uv_runs)
        .zip(hits.par_chunks(RUN))
        .for_each(|(((((t, inst), geom), prim), uv), hs)| {
            for (k, h) in hs.iter().enumerate() {
                t[k].write(h.t);
                inst[k].write(h.inst);
                geom[k].write(h.geom);
                prim[k].write(h.prim);
            }
            if !uv.is_empty() {
                for (k, h) in hs.iter().enumerate() {
                    uv[2 * k].write(h.bary[0]);
                    uv[2 * k + 1].write(h.bary[1]);
                }
            }
        });
    // SAFETY: the chunks of each array's first n (uv: 2n, or none without
    // barycentrics) uninitialised elements go in step with the hits'
    // chunks, so every element of each was written above.
    unsafe {
        t.set_len(n);
        inst.set_len(n);
        geom.set_len(n);
        prim.set_len(n);
        uv.set_len(uv_n);
    }
    Columns {
        t,
        inst,
        geom,
        prim,
        uv,
    }
}

/// A trace as numpy arrays, each owning a `Vec` built here.
fn to_dict<'py>(
    py: Python<'py>,
    scene: &multihit::Scene,
    rays: &Rays,
    hits: HitList,
    barycentrics: bool,
    normals: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let Columns {
        t,
        inst,
        geom,
        prim,
        uv,
    } = columns(&hits.hits, barycentrics);
    let n = hits.hits.len();
    let o = &hits.offsets;
    let counts = par_fill(hits.len(), |r| (o[r + 1] - o[r]) as u32);
    // As the readback (and the second trace) found them, where it did:
    // a scan of every ray's 40 bytes of statistics otherwise.
    let overflowed = match &hits.overflow_list {
        Some(over) if hits.max_hits == Some(MaxHits::All) => {
            let mut flags = vec![false; hits.len()];
            for &r in over {
                flags[r] = true;
            }
            flags
        }
        _ => hits.overflowed_flags(),
    };
    let d = PyDict::new(py);
    d.set_item("t_hit", t.into_pyarray(py))?;
    d.set_item("instance_ids", inst.into_pyarray(py))?;
    d.set_item("geometry_ids", geom.into_pyarray(py))?;
    d.set_item("primitive_ids", prim.into_pyarray(py))?;
    d.set_item("counts", counts.into_pyarray(py))?;
    d.set_item("overflowed", overflowed.into_pyarray(py))?;
    if barycentrics {
        d.set_item("primitive_uvs", uv.into_pyarray(py))?;
    }
    if normals {
        let mut nrm: Vec<f32> = Vec::with_capacity(3 * n);
        let mut entering: Vec<bool> = Vec::with_capacity(n);
        for (r, ray) in rays.rays.iter().enumerate() {
            let dir = glam::DVec3::from(ray.dir.map(f64::from));
            for h in hits.ray(r) {
                let nn = scene
                    .geometric_normal(h.inst, h.geom, h.prim)
                    .unwrap_or(glam::DVec3::ZERO);
                nrm.extend([nn.x as f32, nn.y as f32, nn.z as f32]);
                entering.push(nn.dot(dir) < 0.0);
            }
        }
        d.set_item("normals", nrm.into_pyarray(py))?;
        d.set_item("entering", entering.into_pyarray(py))?;
    }
    // The offsets' own buffer as int64 (no copy; none reaches 2^63).
    let HitList { offsets, .. } = hits;
    let splits: Vec<i64> = bytemuck::allocation::cast_vec(offsets);
    d.set_item("ray_splits", splits.into_pyarray(py))?;
    Ok(d)
}

/// The ray of each hit from CSR offsets (`Hits.ray_ids`): (H,) uint32,
/// on all cores ([`multihit::hits::ray_ids`]).
#[pyfunction]
fn ray_ids<'py>(
    py: Python<'py>,
    splits: PyReadonlyArray1<'py, i64>,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let splits = splits
        .as_slice()
        .map_err(|_| PyValueError::new_err("ray_splits must be C-contiguous"))?;
    if let Some(at) = splits.iter().position(|&s| s < 0) {
        return Err(PyValueError::new_err(format!(
            "ray_splits must not be negative: {} at {at}",
            splits[at]
        )));
    }
    let offsets: &[u64] = bytemuck::cast_slice(splits);
    // With the interpreter held: the array stays as it is meanwhile.
    let ids = multihit::hits::ray_ids(offsets).map_err(py_err)?;
    Ok(ids.into_pyarray(py))
}

#[pymodule]
fn _multihit(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Scene>()?;
    m.add_class::<Tracer>()?;
    m.add_function(wrap_pyfunction!(ray_ids, m)?)?;
    Ok(())
}
