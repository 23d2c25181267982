//! The library's entry point for tracing: a scene uploaded to the device
//! (vertex/index buffers, BLASes, TLAS, the geometry table the shaders use to
//! test adjacency) and the passes that gather its hits.

use crate::error::{Error, Result};
use crate::hits::{Hit, HitList, RayStats};
use crate::passes::layout::{
    BvhStatus, GeometryEntry, HitRecord, HitRecordBary, InstanceEntry, PushConstants,
    FLAG_ALL_HITS, FLAG_CSR, FLAG_MERGE, FLAG_REPEATS, FLAG_SPREAD, PUSH_CONSTANT_SIZE,
};
use crate::passes::{
    EpsRetracePass, FirstHitPass, GatherMode, GatherPass, Launch, NextHitPass, ScanBuffers,
    ScanPass, SortPass, WgslParams,
};
use crate::query::{Backend, HitLayout, MaxHits, Method, Output, Query, SortMode, Traversal};
use crate::rays::{PacketSpread, Rays};
use crate::scene::{BlasLimits, BuildOptions, BuildPlan, KeyTable, PlannedGeometry, Scene};
use crate::vk::{
    build_blases, build_tlas, shader_barrier, AccelStruct, BlasGeometry, Buffer, BuildStats,
    Context, DescriptorSet, MemoryLocation, Timestamps, TlasInstance,
};
use ash::vk;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Launch rows are this wide; ray i is at (i % W, i / W).
const LAUNCH_WIDTH: u32 = 4096;

/// Hit-slot bytes per launch unless [`Tracer::set_memory_budget`] says otherwise.
pub const DEFAULT_MEMORY_BUDGET: u64 = 1 << 30;

/// GPU time of one trace, from timestamp queries.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct PassTimes {
    /// Traversal with gathering (and progressive sorting).
    pub trace_ms: f64,
    /// Culling's tie probe (0 when none).
    pub probe_ms: f64,
    /// The post-pass sort (0 when none).
    pub sort_ms: f64,
    /// Host wall-clock of copying the hits and statistics back and
    /// unpacking them; measured once, on the last frame (0 on the others),
    /// and not part of [`PassTimes::total_ms`].
    pub readback_ms: f64,
    /// Exact-size output's count pass and scan (0 otherwise).
    pub count_ms: f64,
}

impl PassTimes {
    pub fn total_ms(&self) -> f64 {
        self.trace_ms + self.probe_ms + self.sort_ms + self.count_ms
    }
}

/// Cache key of a traversal pipeline: method, gather mode, backend, layout,
/// progressive sort, barycentrics.
type TraversalKey = (
    Method,
    GatherMode,
    Backend,
    HitLayout,
    bool,
    bool,
    Traversal,
);

/// The compute backend's BVH on the device.
struct OwnBvh {
    nodes: Buffer,
    tris: Buffer,
    /// Two levels only.
    instances: Option<Buffer>,
    /// `BvhStatus::max_steps` of its traversals.
    max_steps: u32,
    /// Whether a ray may meet a triangle twice (`FLAG_REPEATS`).
    repeats: bool,
    /// What it was built from, to build it again when instances move.
    scene: Scene,
    instancing: crate::bvh::Instancing,
    splits: crate::bvh::Splits,
}

impl OwnBvh {
    fn new(
        ctx: &Arc<Context>,
        scene: &Scene,
        instancing: crate::bvh::Instancing,
        splits: crate::bvh::Splits,
        build: &mut BuildStats,
    ) -> Result<Self> {
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let bvh = crate::bvh::Bvh::build(scene, instancing, splits);
        build.own_bvh_ms = bvh.build_ms;
        build.own_bvh_bytes =
            (32 * bvh.nodes.len() + 48 * bvh.tris.len() + 64 * bvh.instances.len()) as u64;
        build.own_bvh_levels = if bvh.instances.is_empty() { 1 } else { 2 };
        build.own_bvh_triangles = bvh.triangles as u64;
        build.own_bvh_references = bvh.tris.len() as u64;
        build.own_bvh_splits = splits;
        Ok(Self {
            nodes: Buffer::upload(ctx, "BVH nodes", &bvh.nodes, storage)?,
            tris: Buffer::upload(ctx, "BVH triangles", &bvh.tris, storage)?,
            instances: (!bvh.instances.is_empty())
                .then(|| Buffer::upload(ctx, "BVH instances", &bvh.instances, storage))
                .transpose()?,
            max_steps: bvh.max_visits().min(u32::MAX as u64) as u32,
            repeats: bvh.repeats(),
            scene: scene.clone(),
            instancing,
            splits,
        })
    }
}

/// A scene on the device, ready to trace.
pub struct Tracer {
    ctx: Arc<Context>,
    /// Read by the BLASes' (re)builds through their addresses, and by the
    /// merge rule (shared edges and vertices) through the geometry table.
    vertices: Buffer,
    /// Triangles in the caller's order: the merge rule (and the WGSL
    /// kernel) look triangles up by the caller's primitive id.
    indices: Buffer,
    geometry_table: Buffer,
    /// Per geometry-table entry, its first index word and first vertex
    /// word (WGSL kernel).
    geometry_words: Buffer,
    /// Per scene instance: its transform and first geometry-table entry
    /// (`InstanceEntry`); made again when instances move.
    instance_table: Buffer,
    instance_first_geometry: Vec<u32>,
    /// Driver indices -> the caller's (`caller_ids` in multihit.glsl).
    id_table: Buffer,
    /// Record keys -> the caller's ids, on the host.
    keys: Arc<KeyTable>,
    /// The compute backend's own BVH: nodes and triangles
    /// (`BuildOptions::own_bvh`).
    own_bvh: Option<OwnBvh>,
    blases: Vec<AccelStruct>,
    tlas: AccelStruct,
    /// The TLAS entries, in build order (custom index = position).
    tlas_instances: Vec<TlasEntry>,
    /// Merged BLASes, rebuilt when their parts move.
    merged: Vec<MergedBlas>,
    /// Triangles in build order, kept only while merged BLASes may need
    /// rebuilding.
    _build_indices: Option<Buffer>,
    transforms: Vec<glam::DAffine3>,
    /// Bumped by every TLAS rebuild: `GpuHits` made before it are stale.
    generation: u64,
    /// See [`Tracer::set_memory_budget`].
    memory_budget: u64,
    /// Compute kernels share out tiles (`DeviceInfo::shares_tiles`).
    share_tiles: bool,
    build: BuildStats,
    scale: f64,
    traversals: Mutex<HashMap<TraversalKey, Arc<Launch>>>,
    sorts: Mutex<HashMap<(HitLayout, bool), Arc<SortPass>>>,
    scan: Mutex<Option<Arc<ScanPass>>>,
}

/// Where one mesh geometry's data sits in the scene buffers: vertex
/// offset, vertex count, index offset (caller's order) and, when reordered,
/// its offset in the build-order indices.
type GeometryAt = (usize, usize, usize, Option<usize>);

/// One TLAS entry: which BLAS, placed by which scene instance (`None`: a
/// merged BLAS at the identity).
struct TlasEntry {
    instance: Option<usize>,
    blas: usize,
    raw: TlasInstance,
}

/// A BLAS of merged parts: its build inputs, and the scene instance whose
/// transform each geometry carries.
struct MergedBlas {
    blas: usize,
    geometries: Vec<BlasGeometry>,
    instances: Vec<usize>,
}

const IDENTITY_3X4: [f32; 12] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

fn row_major_3x4(t: &glam::DAffine3) -> [f32; 12] {
    let m = t.matrix3;
    let c = [m.x_axis, m.y_axis, m.z_axis];
    let mut out = [0f32; 12];
    for r in 0..3 {
        for k in 0..3 {
            out[r * 4 + k] = c[k][r] as f32;
        }
        out[r * 4 + 3] = t.translation[r] as f32;
    }
    out
}

/// The instance table: per scene instance its transform and its mesh's
/// first geometry-table entry.
fn upload_instance_table(ctx: &Arc<Context>, entries: &[(glam::DAffine3, u32)]) -> Result<Buffer> {
    let table: Vec<InstanceEntry> = entries
        .iter()
        .map(|(t, first)| InstanceEntry::new(t, *first))
        .collect();
    Buffer::upload(ctx, "instance table", &table, vk::BufferUsageFlags::empty())
}

impl Tracer {
    /// Uploads `scene` and builds its acceleration structures with the
    /// default [`BuildOptions`] (spatial order, automatic BLAS merging).
    pub fn new(ctx: &Arc<Context>, scene: &Scene) -> Result<Self> {
        Self::with_options(ctx, scene, BuildOptions::default())
    }

    /// Uploads `scene` and builds its acceleration structures as `options`
    /// say. Hits (and their ids) are the same for every option.
    pub fn with_options(ctx: &Arc<Context>, scene: &Scene, options: BuildOptions) -> Result<Self> {
        scene.validate()?;
        if scene.instances.len() >= 1 << 24 {
            return Err(Error::Limit(format!(
                "{} instances; at most 2^24 fit a TLAS custom index",
                scene.instances.len()
            )));
        }
        let info = ctx.info();
        if KeyTable::new(scene).is_none() {
            return Err(Error::Limit(format!(
                "{} instanced triangles: hit records name triangles by a 32-bit key, so a scene \
                 may trace fewer than 2^32 (instance fewer copies, or split the scene)",
                scene.instance_triangle_count()
            )));
        }
        let plan = BuildPlan::new(
            scene,
            options,
            BlasLimits {
                max_geometries: info.max_geometry_count,
                max_primitives: info.max_primitive_count,
                max_instances: info.max_instance_count,
            },
        );
        if plan.entries.len() as u64 > info.max_instance_count {
            return Err(Error::Limit(format!(
                "{} TLAS instances, over the device's maxInstanceCount ({})",
                plan.entries.len(),
                info.max_instance_count
            )));
        }
        // Each mesh geometry once, in the caller's triangle order, and in
        // build order where that differs.
        let mut vertices: Vec<[f32; 3]> = Vec::new();
        let mut indices: Vec<[u32; 3]> = Vec::new();
        let mut build_indices: Vec<[u32; 3]> = Vec::new();
        // Per mesh, per geometry: where its data went.
        let mut at: Vec<Vec<GeometryAt>> = Vec::new();
        // Per geometry-table entry: its first index word and first vertex
        // word (3 each per triangle and vertex).
        let mut geometry_table_words: Vec<[u32; 2]> = Vec::new();
        let mut mesh_first_entry = Vec::with_capacity(scene.meshes.len());
        for (m, mesh) in scene.meshes.iter().enumerate() {
            mesh_first_entry.push(geometry_table_words.len() as u32);
            let mut geoms = Vec::new();
            for (g, geom) in mesh.geometries.iter().enumerate() {
                let built = plan.permutations[m][g].as_ref().map(|p| {
                    let o = build_indices.len();
                    build_indices.extend(p.iter().map(|&t| geom.triangles[t as usize]));
                    o
                });
                geoms.push((vertices.len(), geom.positions.len(), indices.len(), built));
                geometry_table_words.push([3 * indices.len() as u32, 3 * vertices.len() as u32]);
                vertices.extend_from_slice(&geom.positions);
                indices.extend_from_slice(&geom.triangles);
            }
            at.push(geoms);
        }
        let input = vk::BufferUsageFlags::ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_KHR;
        let vbuf = Buffer::upload(ctx, "scene vertices", &vertices, input)?;
        let ibuf = Buffer::upload(ctx, "scene indices", &indices, input)?;
        let bbuf = if build_indices.is_empty() {
            None
        } else {
            Some(Buffer::upload(
                ctx,
                "scene indices in build order",
                &build_indices,
                input,
            )?)
        };
        let geometry_table: Vec<GeometryEntry> = geometry_table_words
            .iter()
            .map(|&[i, v]| GeometryEntry {
                indices: ibuf.address() + 4 * i as u64,
                vertices: vbuf.address() + 4 * v as u64,
            })
            .collect();
        let geometry_input = |pg: &PlannedGeometry, transform_address: u64| {
            let (vo, vc, io, built) = at[pg.mesh][pg.geom];
            let index_address = match (built, &bbuf) {
                (Some(o), Some(b)) => b.address() + 12 * o as u64,
                _ => ibuf.address() + 12 * io as u64,
            };
            BlasGeometry {
                vertex_address: vbuf.address() + 12 * vo as u64,
                vertex_count: vc as u32,
                index_address,
                triangle_count: scene.meshes[pg.mesh].geometries[pg.geom].triangles.len() as u32,
                transform_address,
            }
        };
        // Merged parts carry their instance's transform for the builder.
        let mut transforms_buf = None;
        let merged_transforms: Vec<[f32; 12]> = plan
            .blases
            .iter()
            .flatten()
            .filter_map(|pg| {
                pg.instance
                    .map(|i| row_major_3x4(&scene.instances[i].transform))
            })
            .collect();
        if !merged_transforms.is_empty() {
            transforms_buf = Some(Buffer::upload(
                ctx,
                "merged part transforms",
                &merged_transforms,
                input,
            )?);
        }
        let mut next_transform = 0u64;
        let mut blas_inputs = Vec::with_capacity(plan.blases.len());
        let mut merged = Vec::new();
        for (b, geoms) in plan.blases.iter().enumerate() {
            let mut inputs = Vec::with_capacity(geoms.len());
            for pg in geoms {
                let t = match (pg.instance, &transforms_buf) {
                    (Some(_), Some(buf)) => {
                        next_transform += 1;
                        buf.address() + 48 * (next_transform - 1)
                    }
                    _ => 0,
                };
                inputs.push(geometry_input(pg, t));
            }
            if geoms.iter().any(|g| g.instance.is_some()) {
                merged.push(MergedBlas {
                    blas: b,
                    geometries: inputs.clone(),
                    instances: geoms.iter().filter_map(|g| g.instance).collect(),
                });
            }
            blas_inputs.push(inputs);
        }
        let mut build = BuildStats {
            order: options.order.name().into(),
            blas_mode: plan.blas_mode.name().into(),
            blas_reason: plan.reason.clone(),
            blas_count: plan.blases.len(),
            tlas_instance_count: plan.entries.len(),
            order_ms: plan.order_ms,
            ..Default::default()
        };
        let blases = build_blases(ctx, &blas_inputs, true, &mut build)?;
        drop(transforms_buf);
        let tlas_instances: Vec<TlasEntry> = plan
            .entries
            .iter()
            .enumerate()
            .map(|(c, e)| TlasEntry {
                instance: e.instance,
                blas: e.blas,
                raw: TlasInstance {
                    blas_address: blases[e.blas].address(),
                    transform: e.instance.map_or(IDENTITY_3X4, |i| {
                        row_major_3x4(&scene.instances[i].transform)
                    }),
                    custom_index: c as u32,
                },
            })
            .collect();
        let raw: Vec<TlasInstance> = tlas_instances.iter().map(|x| x.raw).collect();
        let tlas = build_tlas(ctx, &raw, &mut build)?;
        build.vertex_bytes = vbuf.size();
        build.index_bytes = ibuf.size();
        // Build-order triangles are needed again only to rebuild merged BLASes.
        let build_indices = if merged.is_empty() { None } else { bbuf };
        build.build_index_bytes = build_indices.as_ref().map_or(0, |b| b.size());
        build.id_table_bytes = 4 * plan.id_table.len() as u64;
        let storage = vk::BufferUsageFlags::empty();
        Ok(Self {
            ctx: ctx.clone(),
            geometry_table: Buffer::upload(ctx, "geometry table", &geometry_table, storage)?,
            geometry_words: Buffer::upload(
                ctx,
                "geometry index words",
                &geometry_table_words,
                storage,
            )?,
            instance_table: upload_instance_table(
                ctx,
                &scene
                    .instances
                    .iter()
                    .map(|i| (i.transform, mesh_first_entry[i.mesh]))
                    .collect::<Vec<_>>(),
            )?,
            instance_first_geometry: scene
                .instances
                .iter()
                .map(|i| mesh_first_entry[i.mesh])
                .collect(),
            id_table: Buffer::upload(ctx, "id table", &plan.id_table, storage)?,
            keys: Arc::new(plan.keys.clone()),
            own_bvh: options
                .own_bvh
                .then(|| OwnBvh::new(ctx, scene, options.instancing, options.splits, &mut build))
                .transpose()?,
            vertices: vbuf,
            indices: ibuf,
            blases,
            tlas,
            tlas_instances,
            merged,
            _build_indices: build_indices,
            transforms: scene.instances.iter().map(|i| i.transform).collect(),
            generation: 0,
            memory_budget: DEFAULT_MEMORY_BUDGET,
            share_tiles: ctx.info().shares_tiles(),
            build,
            scale: scene.scale(),
            traversals: Mutex::default(),
            sorts: Mutex::default(),
            scan: Mutex::default(),
        })
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// Moves the scene's instances: `transforms[i]` for instance i (all of
    /// them, in the scene's order). The TLAS is rebuilt over the existing
    /// per-mesh BLASes; merged BLASes ([`crate::BlasMode::Merged`]) holding
    /// a moved part are built again, and so is the compute backend's own
    /// BVH. The cached pipelines, whose descriptor sets name
    /// the old TLAS, are dropped and made again on next use. Returns the
    /// host wall-clock ms of the rebuilds. No work recorded
    /// with this tracer may still be pending; `GpuHits` made before are
    /// refused by [`Tracer::record`] afterwards (make new ones).
    pub fn update_transforms(&mut self, transforms: &[glam::DAffine3]) -> Result<f64> {
        let scene_instances = self.transforms.len();
        if transforms.len() != scene_instances {
            return Err(Error::Scene(format!(
                "{} transforms for a scene of {scene_instances} instances",
                transforms.len()
            )));
        }
        if let Some(i) = transforms.iter().position(|t| {
            !t.matrix3
                .to_cols_array()
                .iter()
                .chain(t.translation.as_ref())
                .all(|c| c.is_finite())
        }) {
            return Err(Error::Scene(format!("transform {i} is not finite")));
        }
        let start = std::time::Instant::now();
        // Merged BLASes whose parts moved are built again with the new
        // transforms (their TLAS entry stays at the identity).
        let input = vk::BufferUsageFlags::ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_KHR;
        for m in &self.merged {
            if m.instances
                .iter()
                .all(|&i| transforms[i] == self.transforms[i])
            {
                continue;
            }
            let t: Vec<[f32; 12]> = m
                .instances
                .iter()
                .map(|&i| row_major_3x4(&transforms[i]))
                .collect();
            let buf = Buffer::upload(&self.ctx, "merged part transforms", &t, input)?;
            let geoms: Vec<BlasGeometry> = m
                .geometries
                .iter()
                .enumerate()
                .map(|(k, g)| BlasGeometry {
                    transform_address: buf.address() + 48 * k as u64,
                    ..*g
                })
                .collect();
            let mut stats = BuildStats::default();
            let blas = build_blases(&self.ctx, &[geoms], true, &mut stats)?
                .pop()
                .expect("one BLAS built");
            for e in &mut self.tlas_instances {
                if e.blas == m.blas {
                    e.raw.blas_address = blas.address();
                }
            }
            self.blases[m.blas] = blas;
        }
        for e in &mut self.tlas_instances {
            if let Some(i) = e.instance {
                e.raw.transform = row_major_3x4(&transforms[i]);
            }
        }
        self.transforms = transforms.to_vec();
        let entries: Vec<_> = transforms
            .iter()
            .zip(&self.instance_first_geometry)
            .map(|(t, &f)| (*t, f))
            .collect();
        self.instance_table = upload_instance_table(&self.ctx, &entries)?;
        let raw: Vec<TlasInstance> = self.tlas_instances.iter().map(|x| x.raw).collect();
        let mut stats = BuildStats::default();
        let tlas = build_tlas(&self.ctx, &raw, &mut stats)?;
        self.traversals
            .get_mut()
            .expect("pipeline cache poisoned")
            .clear();
        self.tlas = tlas;
        // The compute backend's BVH is built again around the moved scene.
        if let Some(own) = self.own_bvh.take() {
            let mut moved = own.scene;
            for (inst, t) in moved.instances.iter_mut().zip(transforms) {
                inst.transform = *t;
            }
            self.own_bvh = Some(OwnBvh::new(
                &self.ctx,
                &moved,
                own.instancing,
                own.splits,
                &mut self.build,
            )?);
        }
        self.generation += 1;
        self.build.tlas_bytes = stats.tlas_bytes;
        Ok(start.elapsed().as_secs_f64() * 1e3)
    }

    /// Turns work sharing off for the hits made after this call, so tests
    /// on a CPU device also run the one-tile-per-workgroup path GPUs take.
    #[doc(hidden)]
    pub fn share_no_tiles_for_tests(&mut self) {
        self.share_tiles = false;
    }

    /// Lowers the compute backend's traversal step guard (`BvhStatus`) for
    /// the hits made after this call, so tests can check that a traversal
    /// running past it ends in an error.
    #[doc(hidden)]
    pub fn cap_traversal_steps_for_tests(&mut self, steps: u32) {
        if let Some(b) = &mut self.own_bvh {
            b.max_steps = steps;
        }
    }

    /// What building the acceleration structures cost.
    pub fn build_stats(&self) -> &BuildStats {
        &self.build
    }

    /// The merge tolerance used when a query gives none.
    pub fn default_merge_eps(&self) -> f32 {
        (self.scale * (-17f64).exp2()) as f32
    }

    /// Epsilon re-trace's step when a query gives none.
    pub fn default_retrace_eps(&self) -> f32 {
        (self.scale * (-13f64).exp2()) as f32
    }

    /// Traces `rays` and reads every ray's hits back.
    pub fn trace(&self, rays: &Rays, query: &Query) -> Result<HitList> {
        Ok(self.trace_frames(rays, query, 0, 1)?.0)
    }

    /// Traces `warmup + frames` times, timing each of the last `frames` with
    /// GPU timestamps, and reads the last result back.
    pub fn trace_frames(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        query.validate()?;
        rays.validate()?;
        if query.backend.uses_ray_query() && !self.ctx.info().ray_query {
            return Err(Error::MissingFeature(format!(
                "ray queries (VK_KHR_ray_query) on {}: the ray query backend is unavailable \
                 here; use the pipeline backend",
                self.ctx.info().name
            )));
        }
        self.run(rays, query, warmup, frames)
    }

    /// The rays in tiles that fit the memory budget (one tile when they
    /// fit), traced one after the other and appended: the same hits as one
    /// launch, since every ray is traced on its own.
    fn run(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        if self.tile_rays(rays, query)? >= rays.len() {
            return self.run_tile(rays, query, warmup, frames);
        }
        let mut all = HitList {
            offsets: vec![0],
            capacity: query.slots_per_ray(),
            max_hits: Some(query.max_hits),
            ..Default::default()
        };
        let mut times: Vec<PassTimes> = Vec::new();
        self.run_tiles(rays, query, warmup, frames, |_, hits, t| {
            all.append(hits);
            if times.is_empty() {
                times = t;
            } else {
                for (a, b) in times.iter_mut().zip(&t) {
                    a.trace_ms += b.trace_ms;
                    a.probe_ms += b.probe_ms;
                    a.sort_ms += b.sort_ms;
                    a.readback_ms += b.readback_ms;
                    a.count_ms += b.count_ms;
                }
            }
            Ok(())
        })?;
        Ok((all, times))
    }

    /// Traces `rays` tile by tile (as many rays as fit the memory budget;
    /// one tile when all do) and hands each tile's hits to `each` with the
    /// index of its first ray, so a caller can stream results larger than
    /// host memory.
    pub fn trace_tiles(
        &self,
        rays: &Rays,
        query: &Query,
        mut each: impl FnMut(usize, HitList) -> Result<()>,
    ) -> Result<()> {
        query.validate()?;
        rays.validate()?;
        self.run_tiles(rays, query, 0, 1, |start, hits, _| each(start, hits))
    }

    fn run_tiles(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
        mut each: impl FnMut(usize, HitList, Vec<PassTimes>) -> Result<()>,
    ) -> Result<()> {
        let tile = self.tile_rays(rays, query)?.max(1);
        for start in (0..rays.len()).step_by(tile) {
            let end = (start + tile).min(rays.len());
            let part = Rays {
                rays: rays.rays[start..end].to_vec(),
                // Whole image rows keep the 2D launch shape.
                image: rays
                    .image
                    .map(|(w, _)| (w, ((end - start) as u32).div_ceil(w))),
            };
            let (hits, t) = self.run_tile(&part, query, warmup, frames)?;
            each(start, hits, t)?;
        }
        Ok(())
    }

    /// Rays per launch: all of them if their hit slots fit the memory
    /// budget and the device's buffer limits, else as many as fit (whole
    /// image rows for camera rays).
    fn tile_rays(&self, rays: &Rays, query: &Query) -> Result<usize> {
        let info = self.ctx.info();
        let per_ray = query.slots_per_ray() as u64 * query.record_size();
        let mut limit = max_buffer_bytes(info);
        if query.backend == Backend::Wgsl {
            limit = limit.min(info.max_storage_buffer_range as u64);
        }
        let budget = self.memory_budget.min(limit);
        if per_ray > budget {
            return Err(Error::Limit(format!(
                "one ray's {} hit slots take {per_ray} bytes, over the memory budget of {budget} \
                 bytes per launch; lower --max-hits or --capacity, or raise --memory-budget",
                query.slots_per_ray()
            )));
        }
        let fit = (budget / per_ray) as usize;
        let fit = fit
            .min(info.max_ray_dispatch_invocation_count as usize)
            .max(1);
        if fit >= rays.len() {
            return Ok(rays.len());
        }
        Ok(match rays.image {
            Some((w, _)) if (w as usize) <= fit && w <= LAUNCH_WIDTH => {
                fit / w as usize * w as usize
            }
            _ => fit,
        })
    }

    /// Hit-slot bytes one launch may use; larger traces are split into ray
    /// tiles (default 1 GiB, never more than the device's buffer limits).
    pub fn set_memory_budget(&mut self, bytes: u64) {
        self.memory_budget = bytes.max(1);
    }

    /// One launch: the GPU work and the readback.
    fn run_tile(
        &self,
        rays: &Rays,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        if rays.is_empty() {
            return Ok((
                HitList {
                    offsets: vec![0],
                    capacity: query.slots_per_ray(),
                    max_hits: Some(query.max_hits),
                    ..Default::default()
                },
                vec![],
            ));
        }
        let gpu_rays = GpuRays::upload(&self.ctx, rays)?;
        if query.output == Output::Exact {
            return self.run_exact(&gpu_rays, query, warmup, frames);
        }
        let out = GpuHits::new(self, &gpu_rays, query)?;
        let timestamps = Timestamps::new(&self.ctx, 4)?;
        let mut times = Vec::new();
        for frame in 0..warmup + frames.max(1) {
            let timed = frame >= warmup;
            times.extend(self.timed_frame(&gpu_rays, &out, query, &timestamps, timed, 0.0)?);
        }
        let started = std::time::Instant::now();
        let list = out.read()?;
        if let Some(last) = times.last_mut() {
            last.readback_ms = started.elapsed().as_secs_f64() * 1e3;
        }
        Ok((list, times))
    }

    /// Exact-size output: a count pass (the gather with one slot per ray,
    /// counting candidates), the GPU scan of min(count, N) into offsets,
    /// one allocation of their total, then the gather straight into each
    /// ray's slice (and the post-pass sort in place). Counting and scanning
    /// are timed as `count_ms`.
    fn run_exact(
        &self,
        rays: &GpuRays,
        query: &Query,
        warmup: u32,
        frames: u32,
    ) -> Result<(HitList, Vec<PassTimes>)> {
        let count_q = Query {
            method: Method::Gather,
            sort: SortMode::None,
            max_hits: MaxHits::All,
            capacity: 1,
            output: Output::Fixed,
            ..query.clone()
        };
        let counts = GpuHits::new(self, rays, &count_q)?;
        let scan = self.scan_pass()?;
        let bufs = ScanPass::buffers(&self.ctx, rays.count)?;
        let clamp = match query.max_hits {
            MaxHits::N(n) => n,
            MaxHits::All => u32::MAX,
        };
        let count_ts = Timestamps::new(&self.ctx, 2)?;
        let count_frame = |bufs: &ScanBuffers| -> Result<f64> {
            self.ctx.submit_and_wait("counting hits", |cmd| {
                count_ts.record_reset(cmd);
                count_ts.record(cmd, 0);
                self.record_passes(cmd, rays, &counts, &count_q, None)?;
                scan.record(
                    cmd,
                    &self.ctx,
                    counts.stats_address(),
                    rays.count,
                    clamp,
                    bufs,
                );
                count_ts.record(cmd, 1);
                Ok(())
            })?;
            Ok(if self.ctx.info().timestamps {
                let t = count_ts.read_ns()?;
                (t[1] - t[0]) * 1e-6
            } else {
                0.0
            })
        };
        let first_count = count_frame(&bufs)?;
        let total = u32::from_le_bytes(
            bufs.offsets.read(4 * rays.count as u64, 4)?[..4]
                .try_into()
                .expect("4 bytes"),
        ) as u64;
        let out = GpuHits::exact(self, rays, query, bufs, total)?;
        let timestamps = Timestamps::new(&self.ctx, 4)?;
        let mut times = Vec::new();
        for frame in 0..warmup + frames.max(1) {
            // Later frames count again (into the same offsets: the same
            // rays give the same counts), so each frame pays for both passes.
            let count_ms = if frame == 0 {
                first_count
            } else {
                count_frame(out.csr.as_ref().expect("exact output has offsets"))?
            };
            let timed = frame >= warmup;
            times.extend(self.timed_frame(rays, &out, query, &timestamps, timed, count_ms)?);
        }
        let started = std::time::Instant::now();
        let list = out.read()?;
        if let Some(last) = times.last_mut() {
            last.readback_ms = started.elapsed().as_secs_f64() * 1e3;
        }
        Ok((list, times))
    }

    /// Traces one frame of `out`'s passes and, when `timed` (not a warm-up)
    /// and the device has timestamps, reads their GPU times; `count_ms` is
    /// the frame's exact-output count pass, timed apart.
    fn timed_frame(
        &self,
        rays: &GpuRays,
        out: &GpuHits,
        query: &Query,
        timestamps: &Timestamps,
        timed: bool,
        count_ms: f64,
    ) -> Result<Option<PassTimes>> {
        self.ctx.submit_and_wait("tracing", |cmd| {
            self.record_passes(cmd, rays, out, query, Some(timestamps))
        })?;
        if !(timed && self.ctx.info().timestamps) {
            return Ok(None);
        }
        let t = timestamps.read_ns()?;
        Ok(Some(PassTimes {
            trace_ms: (t[1] - t[0]) * 1e-6,
            probe_ms: (t[2] - t[1]) * 1e-6,
            sort_ms: (t[3] - t[2]) * 1e-6,
            readback_ms: 0.0,
            count_ms,
        }))
    }

    fn scan_pass(&self) -> Result<Arc<ScanPass>> {
        let mut m = self.scan.lock().expect("pipeline cache poisoned");
        if let Some(p) = m.as_ref() {
            return Ok(p.clone());
        }
        let p = Arc::new(ScanPass::new(&self.ctx)?);
        *m = Some(p.clone());
        Ok(p)
    }

    /// Records the query's passes (traversal, culling's tie probe, the
    /// post-pass sort) into the caller's command buffer, which the caller
    /// submits. `out` must have been made for `rays` and `query`
    /// ([`GpuHits::new`]).
    ///
    /// Synchronisation: the passes are separated by barriers recorded here.
    /// Before this call the caller makes its writes of the rays visible to
    /// ray tracing and compute shader reads; after it, a barrier from
    /// `RAY_TRACING_SHADER | COMPUTE_SHADER` / `SHADER_WRITE` to whatever
    /// reads the hits is recorded here already (shader reads, writes and
    /// transfer reads). The rays, `out` and this tracer must stay alive and
    /// unmodified until the command buffer has finished executing.
    pub fn record(
        &self,
        cmd: vk::CommandBuffer,
        rays: &GpuRays,
        out: &GpuHits,
        query: &Query,
    ) -> Result<()> {
        self.record_passes(cmd, rays, out, query, None)
    }

    /// [`Tracer::record`] into a command buffer of the library's own,
    /// submitted and waited for: for callers that keep hits on the device
    /// but do not manage command buffers.
    pub fn record_and_wait(&self, rays: &GpuRays, out: &GpuHits, query: &Query) -> Result<()> {
        self.ctx.submit_and_wait("tracing", |cmd| {
            self.record_passes(cmd, rays, out, query, None)
        })
    }

    fn record_passes(
        &self,
        cmd: vk::CommandBuffer,
        rays: &GpuRays,
        out: &GpuHits,
        query: &Query,
        ts: Option<&Timestamps>,
    ) -> Result<()> {
        if out.query != *query || out.ray_count != rays.count {
            return Err(Error::Query(
                "these GpuHits were made for another query or ray count".into(),
            ));
        }
        if out.generation != self.generation {
            return Err(Error::Query(
                "these GpuHits were made before update_transforms: make new ones".into(),
            ));
        }
        let mode = match query.method {
            Method::Cull => GatherMode::Cull,
            _ => GatherMode::Keep,
        };
        let walk = match query.backend {
            Backend::Compute => self.resolve_traversal(query.traversal, rays)?,
            _ => Traversal::Auto,
        };
        let traversal = self.traversal(query, mode, walk)?;
        // After culling, the tie probe revisits the rays it flagged; the
        // compute backend's culling keeps the probe's interval in its own
        // traversal (gather.comp) and flags none.
        let probe = (mode == GatherMode::Cull && query.backend != Backend::Compute)
            .then(|| self.traversal(query, GatherMode::Probe, walk))
            .transpose()?;
        let gathers = matches!(query.method, Method::Gather | Method::Cull);
        let sort = (gathers && query.sort == SortMode::PostPass)
            .then(|| self.sort_pass(query.layout, query.barycentrics))
            .transpose()?;
        // Zero the tile counters and the traversal guard's count (one
        // barrier for both) before the passes use them.
        let (mut push, mut probe_push) = (out.push, out.push);
        if let Some(c) = &out.tiles {
            c.record_zero(cmd);
            push.tiles = c.address();
            probe_push.tiles = c.address() + 4;
        }
        if let Some(s) = &out.bvh_status {
            s.record_zero_prefix(cmd, 4);
        }
        if out.tiles.is_some() || out.bvh_status.is_some() {
            shader_barrier(&self.ctx, cmd);
        }
        let (width, height) = (rays.launch_width, rays.count.div_ceil(rays.launch_width));
        let set = out.wgsl.as_ref().map(|w| &w.1);
        let stamp = |i| {
            if let Some(t) = ts {
                t.record(cmd, i)
            }
        };
        if let Some(t) = ts {
            t.record_reset(cmd);
        }
        stamp(0);
        traversal.record(cmd, &push, set, width, height);
        shader_barrier(&self.ctx, cmd);
        stamp(1);
        if let Some(p) = &probe {
            p.record(cmd, &probe_push, set, width, height);
            shader_barrier(&self.ctx, cmd);
        }
        stamp(2);
        if let Some(p) = &sort {
            p.record(cmd, &push);
            shader_barrier(&self.ctx, cmd);
        }
        stamp(3);
        Ok(())
    }

    /// The traversal pass for a query, built once and cached.
    fn traversal(&self, q: &Query, mode: GatherMode, walk: Traversal) -> Result<Arc<Launch>> {
        let key = (
            q.method,
            mode,
            q.backend,
            q.layout,
            q.sort == SortMode::Progressive,
            q.barycentrics,
            walk,
        );
        let mut m = self.traversals.lock().expect("pipeline cache poisoned");
        if let Some(p) = m.get(&key) {
            return Ok(p.clone());
        }
        let bary = q.barycentrics;
        let (ctx, tlas, l) = (&self.ctx, &self.tlas, q.layout);
        let p = Arc::new(match q.method {
            Method::FirstHit if q.backend == Backend::Pipeline => {
                FirstHitPass::build(ctx, tlas, l, bary)?
            }
            // One closest-hit traversal: the re-trace kernel's first pass
            // (N = 1 ends it there).
            Method::FirstHit => EpsRetracePass::build(ctx, tlas, q, walk)?,
            Method::Gather | Method::Cull => GatherPass::build(ctx, tlas, q, mode, walk)?,
            Method::NextHit => NextHitPass::build(ctx, tlas, q, walk)?,
            Method::EpsRetrace => EpsRetracePass::build(ctx, tlas, q, walk)?,
        });
        m.insert(key, p.clone());
        Ok(p)
    }

    /// The compute backend's kernel for these rays on this device (see
    /// [`Traversal::resolve`]): rays the library did not see count as
    /// incoherent.
    pub fn resolve_traversal(&self, t: Traversal, rays: &GpuRays) -> Result<Traversal> {
        let coherent = rays.spread.is_some_and(|s| s.suits_packets(self.scale));
        t.resolve(self.ctx.info(), coherent)
    }

    fn sort_pass(&self, layout: HitLayout, bary: bool) -> Result<Arc<SortPass>> {
        let mut m = self.sorts.lock().expect("pipeline cache poisoned");
        if let Some(p) = m.get(&(layout, bary)) {
            return Ok(p.clone());
        }
        let p = Arc::new(SortPass::new(&self.ctx, layout, bary)?);
        m.insert((layout, bary), p.clone());
        Ok(p)
    }
}

/// Reads the hit slots (AoS or SoA) into CSR, decoding each record's key
/// into the caller's ids; `csr`: each ray's first slot and slot count in an
/// exact-size buffer, else `cap` slots per ray.
fn unpack_hits(
    raw: &[u8],
    stats: &[RayStats],
    q: &Query,
    cap: u32,
    slots: u64,
    csr: Option<&[u32]>,
    keys: &KeyTable,
) -> HitList {
    let word = |i: u64| {
        let i = i as usize * 4;
        u32::from_le_bytes([raw[i], raw[i + 1], raw[i + 2], raw[i + 3]])
    };
    let size = q.record_size() as usize;
    let mut offsets = Vec::with_capacity(stats.len() + 1);
    offsets.push(0u64);
    let mut hits = Vec::with_capacity(stats.iter().map(|s| s.count as usize).sum());
    for (ray, s) in stats.iter().enumerate() {
        let (first, room) = match csr {
            Some(o) => (o[ray] as u64, o[ray + 1] - o[ray]),
            None => (ray as u64 * cap as u64, cap),
        };
        let count = s.count.min(room) as u64;
        for k in 0..count {
            let slot = first + k;
            let at = slot as usize * size;
            let (t, key, bary) = match (q.layout, q.barycentrics) {
                (HitLayout::Aos, false) => {
                    let r: HitRecord = bytemuck::pod_read_unaligned(&raw[at..at + size]);
                    (r.t, r.key, [0.0; 2])
                }
                (HitLayout::Aos, true) => {
                    let r: HitRecordBary = bytemuck::pod_read_unaligned(&raw[at..at + size]);
                    (r.t, r.key, r.bary)
                }
                // One array per field, in src/passes/record.rs order.
                (HitLayout::Soa, bary) => (
                    f32::from_bits(word(slot)),
                    word(slots + slot),
                    if bary {
                        [
                            f32::from_bits(word(2 * slots + 2 * slot)),
                            f32::from_bits(word(2 * slots + 2 * slot + 1)),
                        ]
                    } else {
                        [0.0; 2]
                    },
                ),
            };
            let (inst, geom, prim) = keys.decode(key);
            hits.push(Hit {
                t,
                prim,
                geom,
                inst,
                bary,
            });
        }
        offsets.push(hits.len() as u64);
    }
    HitList {
        offsets,
        hits,
        stats: stats.to_vec(),
        // Exact-size rays overflow only by the RAY_OVERFLOWED flag.
        capacity: if csr.is_some() { u32::MAX } else { cap },
        max_hits: Some(q.max_hits),
    }
}

/// Rays on the device: `count` 32-byte records (`Ray` in
/// shaders/include/multihit.glsl and [`crate::Ray`]: origin, tmin, dir,
/// tmax, f32 each) at a buffer device address.
pub struct GpuRays {
    address: u64,
    count: u32,
    launch_width: u32,
    /// How far apart packets' rays are, where the library saw the rays.
    spread: Option<PacketSpread>,
    /// The buffer when the library uploaded the rays (the WGSL backend binds it).
    buffer: Option<Buffer>,
}

impl GpuRays {
    /// Uploads `rays` into a device buffer owned by the result.
    pub fn upload(ctx: &Arc<Context>, rays: &Rays) -> Result<Self> {
        rays.validate()?;
        if rays.is_empty() {
            return Err(Error::Rays("no rays to upload".into()));
        }
        let buffer = Buffer::upload(ctx, "rays", &rays.rays, vk::BufferUsageFlags::empty())?;
        let launch_width = launch_width(rays.len(), rays.image.map(|i| i.0));
        Ok(Self {
            address: buffer.address(),
            count: rays.len() as u32,
            launch_width,
            spread: Some(rays.packet_spread(launch_width)),
            buffer: Some(buffer),
        })
    }

    /// Rays the application wrote into its own buffer (for instance with a
    /// previous GPU pass): `count` records at `address`, which must have
    /// been created with `SHADER_DEVICE_ADDRESS` usage on the same device.
    /// `image_width`: launch them as rows of an image this wide (so 8x8
    /// ray tiles are pixel blocks), else as rows of 4096.
    ///
    /// # Safety
    /// The buffer must hold `count` valid records (finite origins and
    /// directions, 0 <= tmin <= tmax; the library cannot check rays it does
    /// not see) and outlive every command buffer recorded with them.
    pub unsafe fn from_address(address: u64, count: u32, image_width: Option<u32>) -> Self {
        Self {
            address,
            count,
            launch_width: launch_width(count as usize, image_width),
            spread: None,
            buffer: None,
        }
    }

    pub fn len(&self) -> usize {
        self.count as usize
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    pub fn address(&self) -> u64 {
        self.address
    }
}

/// The largest single buffer the device takes (maxBufferSize where known,
/// and the allocation limit).
fn max_buffer_bytes(info: &crate::vk::DeviceInfo) -> u64 {
    info.max_buffer_size
        .unwrap_or(info.max_memory_allocation_size)
        .min(info.max_memory_allocation_size.max(1 << 31))
}

fn launch_width(n: usize, image_width: Option<u32>) -> u32 {
    match image_width {
        Some(w) if w > 0 && w <= LAUNCH_WIDTH => w,
        _ => (n as u32).clamp(1, LAUNCH_WIDTH),
    }
}

/// Where one query's hits live on the device: a slot buffer of
/// `ray_count x capacity` records and one `RayStats` (40 bytes, `count`
/// first) per ray. Layout, as in shaders/include/multihit.glsl:
/// AoS: `Hit { float t; uint prim, geom, inst; [vec2 bary] }` records
/// (16 or 24 bytes), ray r's k-th hit at slot `r * capacity + k`; SoA: arrays
/// `t[slots], prim[slots], geom[slots], inst[slots], [bary[slots]]`. The
/// first `RayStats::count` slots of a ray are its hits, in ray order unless
/// traced unsorted. An application's shaders can include multihit.glsl and
/// use its `load_hit`/`load_stats` with these addresses.
pub struct GpuHits {
    hits: Buffer,
    stats: Buffer,
    query: Query,
    ray_count: u32,
    capacity: u32,
    slots: u64,
    hit_bytes: u64,
    push: PushConstants,
    /// WGSL binds its buffers: the params buffer and the set.
    wgsl: Option<(Buffer, DescriptorSet)>,
    /// The tracer's TLAS generation when made.
    generation: u64,
    /// Decodes the records' keys.
    keys: Arc<KeyTable>,
    /// Exact-size output: the offsets (and the scan's buffers) the slots
    /// follow.
    csr: Option<ScanBuffers>,
    /// CPU devices, ray-query and compute backends: the tile counters.
    tiles: Option<Buffer>,
    /// The compute backend: its traversal guard (`BvhStatus`).
    bvh_status: Option<Buffer>,
}

impl GpuHits {
    /// Allocates the slots and statistics for `rays` under `query` on
    /// `tracer`'s device, checking the device's limits.
    pub fn new(tracer: &Tracer, rays: &GpuRays, query: &Query) -> Result<Self> {
        query.validate()?;
        if query.output == Output::Exact {
            return Err(Error::Query(
                "exact-size output needs a count pass and a readback of its total before the \
                 buffers exist: use Tracer::trace (GpuHits are fixed-capacity)"
                    .into(),
            ));
        }
        let ctx = &tracer.ctx;
        let info = ctx.info();
        if query.backend.uses_ray_query() && !info.ray_query {
            return Err(Error::MissingFeature(format!(
                "ray queries (VK_KHR_ray_query) on {}: the ray query backend is unavailable \
                 here; use the pipeline backend",
                info.name
            )));
        }
        let n = rays.count;
        if n == 0 {
            return Err(Error::Rays("no rays".into()));
        }
        if n as u64 > info.max_ray_dispatch_invocation_count as u64 {
            return Err(Error::Limit(format!(
                "{n} rays in one launch, over maxRayDispatchInvocationCount ({})",
                info.max_ray_dispatch_invocation_count
            )));
        }
        let cap = query.slots_per_ray();
        let slots = n as u64 * cap as u64;
        let hit_bytes = slots * query.record_size();
        let max_buffer = max_buffer_bytes(info);
        if hit_bytes > max_buffer {
            return Err(Error::Limit(format!(
                "{n} rays x {cap} hit slots x {} bytes = {hit_bytes} bytes, over the device's \
                 buffer limit ({max_buffer} bytes); lower the resolution, --max-hits or --capacity",
                query.record_size()
            )));
        }
        let mut out = Self::allocate(tracer, rays, query, slots, None)?;
        // WGSL has no device addresses: its buffers are bound.
        let wgsl = if query.backend == Backend::Wgsl {
            if hit_bytes > info.max_storage_buffer_range as u64 || slots * 4 > u32::MAX as u64 {
                return Err(Error::Limit(format!(
                    "{hit_bytes} bytes of hit slots: the WGSL kernel binds them as one storage \
                     buffer, at most maxStorageBufferRange ({} bytes); use another backend or \
                     fewer rays or slots",
                    info.max_storage_buffer_range
                )));
            }
            let Some(ray_buf) = &rays.buffer else {
                return Err(Error::Query(
                    "the WGSL backend binds its ray buffer: use GpuRays::upload".into(),
                ));
            };
            let params = WgslParams {
                ray_count: n,
                launch_width: rays.launch_width,
                capacity: cap,
                merge_eps: out.push.merge_eps,
                flags: out.push.flags,
                slots: slots as u32,
                pad: [0; 2],
            };
            let params =
                Buffer::upload(ctx, "WGSL params", &[params], vk::BufferUsageFlags::empty())?;
            let set = DescriptorSet::new(
                ctx,
                vk::ShaderStageFlags::COMPUTE,
                &tracer.tlas,
                &[
                    &params,
                    ray_buf,
                    &out.hits,
                    &out.stats,
                    &tracer.indices,
                    &tracer.geometry_words,
                    &tracer.instance_table,
                    &tracer.id_table,
                    &tracer.vertices,
                ],
            )?;
            Some((params, set))
        } else {
            None
        };
        out.wgsl = wgsl;
        Ok(out)
    }

    /// Exact-size slots: `total` records laid out by the scanned offsets in
    /// `scan` (ray r owns offsets[r] .. offsets[r + 1]).
    fn exact(
        tracer: &Tracer,
        rays: &GpuRays,
        query: &Query,
        scan: ScanBuffers,
        total: u64,
    ) -> Result<Self> {
        Self::allocate(tracer, rays, query, total.max(1), Some(scan))
    }

    /// The slot and statistics buffers and the push constants addressing
    /// them: `slots` records, laid out by `csr`'s offsets when given, else
    /// `slots_per_ray` per ray.
    fn allocate(
        tracer: &Tracer,
        rays: &GpuRays,
        query: &Query,
        slots: u64,
        csr: Option<ScanBuffers>,
    ) -> Result<Self> {
        if query.backend == Backend::Compute && tracer.own_bvh.is_none() {
            return Err(Error::Query(
                "the compute backend traverses the library's own BVH: build the tracer with \
                 BuildOptions { own_bvh: true, .. } (the CLI does for --backend compute)"
                    .into(),
            ));
        }
        let ctx = &tracer.ctx;
        let hit_bytes = slots * query.record_size();
        let gpu = |what, bytes| {
            Buffer::new(
                ctx,
                what,
                bytes,
                vk::BufferUsageFlags::empty(),
                MemoryLocation::GpuOnly,
            )
        };
        let hits = gpu("hit slots", hit_bytes)?;
        let stats = gpu(
            "ray stats",
            rays.count as u64 * std::mem::size_of::<RayStats>() as u64,
        )?;
        let mut flags = 0;
        if query.merge {
            flags |= FLAG_MERGE;
        }
        if query.max_hits == MaxHits::All {
            flags |= FLAG_ALL_HITS;
        }
        if csr.is_some() {
            flags |= FLAG_CSR;
        }
        if ctx.info().is_cpu() {
            flags |= FLAG_SPREAD;
        }
        if query.backend == Backend::Compute && tracer.own_bvh.as_ref().is_some_and(|b| b.repeats) {
            flags |= FLAG_REPEATS;
        }
        let mut push = PushConstants {
            rays: rays.address,
            hits: hits.address(),
            stats: stats.address(),
            geoms: tracer.geometry_table.address(),
            instances: tracer.instance_table.address(),
            slots,
            ray_count: rays.count,
            launch_width: rays.launch_width,
            capacity: query.slots_per_ray(),
            merge_eps: query
                .merge_eps
                .unwrap_or_else(|| tracer.default_merge_eps()),
            flags,
            retrace_eps: query
                .retrace_eps
                .unwrap_or_else(|| tracer.default_retrace_eps()),
            offsets: csr.as_ref().map_or(0, |c| c.offsets.address()),
            ids: tracer.id_table.address(),
            bvh_nodes: tracer.own_bvh.as_ref().map_or(0, |b| b.nodes.address()),
            bvh_tris: tracer.own_bvh.as_ref().map_or(0, |b| b.tris.address()),
            bvh_instances: tracer
                .own_bvh
                .as_ref()
                .and_then(|b| b.instances.as_ref())
                .map_or(0, Buffer::address),
            tiles: 0,
            bvh_status: 0,
        };
        // A CPU device's compute kernels share out their tiles
        // (shaders/include/tiles.glsl): a counter for the traversal and one
        // for the tie probe, zeroed where the passes are recorded.
        let tiles = (tracer.share_tiles
            && matches!(query.backend, Backend::RayQuery | Backend::Compute))
        .then(|| {
            Buffer::new(
                ctx,
                "tile counters",
                8,
                vk::BufferUsageFlags::empty(),
                MemoryLocation::GpuOnly,
            )
        })
        .transpose()?;
        let bvh_status = tracer
            .own_bvh
            .as_ref()
            .filter(|_| query.backend == Backend::Compute)
            .map(|b| {
                let status = BvhStatus {
                    aborted: 0,
                    max_steps: b.max_steps,
                };
                Buffer::upload(ctx, "BVH status", &[status], vk::BufferUsageFlags::empty())
            })
            .transpose()?;
        if let Some(b) = &bvh_status {
            push.bvh_status = b.address();
        }
        Ok(Self {
            hits,
            stats,
            query: query.clone(),
            ray_count: rays.count,
            capacity: query.slots_per_ray(),
            slots,
            hit_bytes,
            push,
            wgsl: None,
            generation: tracer.generation,
            keys: tracer.keys.clone(),
            csr,
            tiles,
            bvh_status,
        })
    }

    /// Device address of the hit slots.
    pub fn hits_address(&self) -> u64 {
        self.hits.address()
    }

    /// Device address of the per-ray statistics (`RayStats`, 40 bytes each).
    pub fn stats_address(&self) -> u64 {
        self.stats.address()
    }

    /// Slots per ray.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// The query these buffers were made for: its `layout` (AoS/SoA),
    /// `barycentrics` (record size 16 or 24 bytes) and `sort` say how to
    /// read the slots (see the type's documentation).
    pub fn query(&self) -> &Query {
        &self.query
    }

    /// Bytes of hit slots (the device memory the hits take).
    pub fn hit_bytes(&self) -> u64 {
        self.hit_bytes
    }

    /// The push constants ([`PUSH_CONSTANT_SIZE`] bytes, `PushConstants` in
    /// [`crate::GLSL_HEADER`]) that let an application's shader including
    /// the header address these hits: ray, hit and statistics addresses, ray
    /// count, capacity, and the id table `caller_ids` maps the driver's
    /// indices with.
    pub fn push_constants(&self) -> [u8; PUSH_CONSTANT_SIZE] {
        let mut out = [0u8; PUSH_CONSTANT_SIZE];
        out.copy_from_slice(bytemuck::bytes_of(&self.push));
        out
    }

    /// Copies the hits and statistics back and unpacks them into CSR; call
    /// once the recorded work has finished.
    pub fn read(&self) -> Result<HitList> {
        if let Some(s) = &self.bvh_status {
            let status: BvhStatus = bytemuck::pod_read_unaligned(&s.read(0, 8)?);
            if status.aborted > 0 {
                return Err(Error::Traversal(format!(
                    "{} traversals took more than {} steps, the most a correct traversal of \
                     this BVH can take (a kernel or BVH bug); their rays' hits are incomplete",
                    status.aborted, status.max_steps
                )));
            }
        }
        let stats_bytes = self.ray_count as u64 * std::mem::size_of::<RayStats>() as u64;
        let stats: Vec<RayStats> = bytemuck::pod_collect_to_vec(&self.stats.read(0, stats_bytes)?);
        let raw = self.hits.read(0, self.hit_bytes)?;
        let offsets: Option<Vec<u32>> = match &self.csr {
            Some(b) => Some(bytemuck::pod_collect_to_vec(
                &b.offsets.read(0, 4 * (self.ray_count as u64 + 1))?,
            )),
            None => None,
        };
        Ok(unpack_hits(
            &raw,
            &stats,
            &self.query,
            self.capacity,
            self.slots,
            offsets.as_deref(),
            &self.keys,
        ))
    }
}
