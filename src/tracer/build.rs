//! Uploading a scene: vertex, index and id tables, BLASes and the TLAS as
//! the build plan says, the compute backend's own BVH, and moving
//! instances afterwards.

use super::*;

/// The own BVH built on the host, not yet uploaded (`OwnBvh::host`).
pub(super) struct HostBvh {
    bvh: crate::bvh::Bvh,
    wide: crate::bvh::WideBvh,
    ms: f64,
    scene: Scene,
    instancing: crate::bvh::Instancing,
    splits: crate::bvh::Splits,
    leaf: usize,
    /// Loaded from the BVH cache, not built.
    cached: bool,
}

impl OwnBvh {
    pub(super) fn new(
        ctx: &Arc<Context>,
        scene: &Scene,
        instancing: crate::bvh::Instancing,
        splits: crate::bvh::Splits,
        leaf: usize,
        build: &mut BuildStats,
    ) -> Result<Self> {
        Self::upload(
            ctx,
            Self::host(scene.clone(), instancing, splits, leaf, false),
            build,
        )
    }

    /// The host half of the build: touches no device, so it may run on
    /// another thread while the driver builds its BVH. With `cache`, the
    /// BVH comes from the disk cache where a good one is there, and goes
    /// there when built.
    pub(super) fn host(
        scene: Scene,
        instancing: crate::bvh::Instancing,
        splits: crate::bvh::Splits,
        leaf: usize,
        cache: bool,
    ) -> HostBvh {
        use crate::bvh::cache;
        let started = std::time::Instant::now();
        let dir = cache.then(cache::folder).flatten();
        let key = dir
            .as_ref()
            .map(|_| cache::key(&scene, instancing, splits, leaf));
        let loaded = dir
            .as_deref()
            .zip(key.as_ref())
            .and_then(|(d, k)| cache::load(d, k, &scene));
        let cached = loaded.is_some();
        let bvh = loaded.unwrap_or_else(|| {
            let bvh = crate::bvh::Bvh::build_leaves(&scene, instancing, splits, leaf);
            if let (Some(d), Some(k)) = (&dir, &key) {
                cache::save(d, k, &bvh);
            }
            bvh
        });
        let wide = crate::bvh::WideBvh::new(&bvh);
        let ms = started.elapsed().as_secs_f64() * 1e3;
        HostBvh {
            bvh,
            wide,
            ms,
            scene,
            instancing,
            splits,
            leaf,
            cached,
        }
    }

    pub(super) fn upload(
        ctx: &Arc<Context>,
        host: HostBvh,
        build: &mut BuildStats,
    ) -> Result<Self> {
        let (bvh, wide) = (&host.bvh, &host.wide);
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        build.own_bvh_ms = host.ms;
        build.own_bvh_cached = host.cached;
        build.own_bvh_bytes = (32 * (bvh.nodes.len() + wide.nodes.len())
            + 48 * bvh.tris.len()
            + 64 * (bvh.instances.len() + wide.instances.len()))
            as u64;
        build.own_bvh_levels = if bvh.instances.is_empty() { 1 } else { 2 };
        build.own_bvh_triangles = bvh.triangles as u64;
        build.own_bvh_references = bvh.tris.len() as u64;
        build.own_bvh_splits = host.splits;
        build.own_bvh_leaf = host.leaf;
        Ok(Self {
            nodes: Buffer::upload(ctx, "BVH nodes", &bvh.nodes, storage)?,
            tris: Buffer::upload(ctx, "BVH triangles", &bvh.tris, storage)?,
            instances: (!bvh.instances.is_empty())
                .then(|| Buffer::upload(ctx, "BVH instances", &bvh.instances, storage))
                .transpose()?,
            wide_nodes: Buffer::upload(ctx, "wide BVH nodes", &wide.nodes, storage)?,
            wide_instances: (!wide.instances.is_empty())
                .then(|| Buffer::upload(ctx, "wide BVH instances", &wide.instances, storage))
                .transpose()?,
            max_steps: bvh.max_visits().min(u32::MAX as u64) as u32,
            max_visits: bvh.max_visits().min(u32::MAX as u64) as u32,
            repeats: bvh.repeats(),
            cut: super::live_tiles::TileCut::new(&bvh.nodes),
            scene: host.scene,
            instancing: host.instancing,
            splits: host.splits,
            leaf: host.leaf,
        })
    }
}

/// Where one mesh geometry's data sits in the scene buffers: vertex
/// offset, vertex count, index offset (caller's order) and, when reordered,
/// its offset in the build-order indices.
type GeometryAt = (usize, usize, usize, Option<usize>);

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
        Self::with_pipelines(ctx, scene, options, &[])
    }

    /// `with_options`, and the pipelines `queries` use ([`Tracer::prepare`])
    /// created while the own BVH builds on another thread: a driver that
    /// compiles on one core (lavapipe's SPIR-V to NIR, 66 ms for m35's
    /// packet kernel) then fills the core the build leaves idle.
    pub fn with_pipelines(
        ctx: &Arc<Context>,
        scene: &Scene,
        options: BuildOptions,
        queries: &[Query],
    ) -> Result<Self> {
        scene.validate()?;
        for q in queries {
            q.validate()?;
        }
        if scene.instances.len() >= 1 << 24 {
            return Err(Error::Limit(format!(
                "{} instances; at most 2^24 fit a TLAS custom index",
                scene.instances.len()
            )));
        }
        // The own BVH's host build runs beside the driver's (build order,
        // uploads, BLAS and TLAS builds) on its own thread.
        let host_bvh = (options.own_bvh || options.compute_only).then(|| {
            let (scene, instancing, splits) = (scene.clone(), options.instancing, options.splits);
            let leaf = options.leaves.triangles(ctx.info().is_cpu());
            let cache = options.bvh_cache;
            std::thread::spawn(move || OwnBvh::host(scene, instancing, splits, leaf, cache))
        });
        let info = ctx.info();
        if KeyTable::new(scene).is_none() {
            return Err(Error::Limit(format!(
                "{} instanced triangles: hit records name triangles by a 32-bit key, so a scene \
                 may trace fewer than 2^32 (instance fewer copies, or split the scene)",
                scene.instance_triangle_count()
            )));
        }
        // Without the driver's BVH the caller's order is the build order.
        let plan_options = BuildOptions {
            order: if options.compute_only {
                crate::BuildOrder::File
            } else {
                options.order
            },
            ..options
        };
        let plan = BuildPlan::new(
            scene,
            plan_options,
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
        let blases = if options.compute_only {
            merged.clear();
            build.blas_count = 0;
            build.tlas_instance_count = 0;
            Vec::new()
        } else {
            build_blases(ctx, &blas_inputs, true, &mut build.accel)?
        };
        drop(transforms_buf);
        let entries = if options.compute_only {
            &[][..]
        } else {
            &plan.entries[..]
        };
        let tlas_instances: Vec<TlasEntry> = entries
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
        let tlas = (!options.compute_only)
            .then(|| build_tlas(ctx, &raw, &mut build.accel))
            .transpose()?;
        build.vertex_bytes = vbuf.size();
        build.index_bytes = ibuf.size();
        // Build-order triangles are needed again only to rebuild merged BLASes.
        let build_indices = if merged.is_empty() { None } else { bbuf };
        build.build_index_bytes = build_indices.as_ref().map_or(0, |b| b.size());
        build.id_table_bytes = 4 * plan.id_table.len() as u64;
        let storage = vk::BufferUsageFlags::empty();
        let mut tracer = Self {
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
            own_bvh: None,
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
            slot_meter: Default::default(),
            buffers: BufferPool::new(DEFAULT_BUFFER_REUSE),
            share_tiles: ctx.info().shares_tiles(),
            skip_tiles: true,
            skipped_tiles: Default::default(),
            overlap: !ctx.info().is_cpu(),
            spill_pool: None,
            build,
            scale: scene.scale(),
            traversals: Mutex::default(),
            sorts: Mutex::default(),
            scan: Mutex::default(),
            pipeline_ms: Mutex::default(),
        };
        for q in queries {
            // The own BVH is still building where there will be one.
            if q.backend != Backend::Compute || host_bvh.is_none() {
                tracer.check_backend(q.backend)?;
            }
            tracer.prepare_passes(q)?;
        }
        if let Some(h) = host_bvh {
            let host = h
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            tracer.own_bvh = Some(OwnBvh::upload(ctx, host, &mut tracer.build)?);
        }
        Ok(tracer)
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
            let mut stats = AccelStats::default();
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
        let mut stats = AccelStats::default();
        if self.tlas.is_some() {
            self.tlas = Some(build_tlas(&self.ctx, &raw, &mut stats)?);
        }
        self.traversals
            .get_mut()
            .expect("pipeline cache poisoned")
            .clear();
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
                own.leaf,
                &mut self.build,
            )?);
        }
        self.generation += 1;
        self.build.accel.tlas_bytes = stats.tlas_bytes;
        Ok(start.elapsed().as_secs_f64() * 1e3)
    }
}
