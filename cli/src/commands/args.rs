//! The flags every command shares: scene and rays, device, query, build
//! options, spelled one way everywhere.

use anyhow::{bail, Context as _, Result};
use clap::{Args, ValueEnum};
use multihit::{
    Backend, Context, ContextOptions, HitLayout, MaxHits, Method, Query, Rays, Scene, SortMode,
    Traversal,
};
use std::path::PathBuf;
use std::sync::Arc;

/// Device selection, shared by every subcommand.
#[derive(Args, Clone)]
pub struct DeviceArgs {
    /// Device index or name substring (default: MULTIHIT_DEVICE, else a discrete GPU, else any).
    #[arg(long)]
    pub device: Option<String>,
    /// Enable the Khronos validation layer (when installed); messages are printed and fail the run.
    #[arg(long)]
    pub validation: bool,
    /// Also the layer's synchronization validation (hazards between passes); implies --validation.
    #[arg(long)]
    pub sync_validation: bool,
}

impl DeviceArgs {
    /// The device and the scene `spec`, the scene loaded on a thread of its
    /// own while the device starts (each step timed into `t`). A device
    /// error comes first, as when made one after the other.
    pub fn context_and_scene(
        &self,
        spec: &str,
        t: &mut super::timings::Timings,
    ) -> Result<(Arc<Context>, Scene)> {
        let (ctx, scene, ()) = self.context_and_scene_then(spec, t, None, |_| Ok(()))?;
        Ok((ctx, scene))
    }

    /// `context_and_scene`, and `then` of the scene on the scene's thread
    /// once it is loaded (the rays, say: the device's start leaves a core
    /// idle), timed as `step` (where named) beside the device. Errors in
    /// the order the steps would have made them one after the other.
    pub fn context_and_scene_then<T: Send>(
        &self,
        spec: &str,
        t: &mut super::timings::Timings,
        step: Option<&'static str>,
        then: impl FnOnce(&Scene) -> Result<T> + Send,
    ) -> Result<(Arc<Context>, Scene, T)> {
        std::thread::scope(|s| {
            let scene = s.spawn(|| {
                let start = std::time::Instant::now();
                let scene = load_scene(spec)?;
                let loaded = start.elapsed();
                let start = std::time::Instant::now();
                let made = then(&scene);
                anyhow::Ok((scene, loaded, made.map(|m| (m, start.elapsed()))))
            });
            let start = std::time::Instant::now();
            let ctx = self.context(false);
            t.since("device", start);
            let scene = scene
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            let ctx = ctx?;
            let (scene, loaded, made) = scene?;
            t.push_beside("scene load", loaded.as_secs_f64() * 1e3);
            let (made, took) = made?;
            if let Some(step) = step {
                t.push_beside(step, took.as_secs_f64() * 1e3);
            }
            Ok((ctx, scene, made))
        })
    }

    pub fn context(&self, default_validation: bool) -> Result<Arc<Context>> {
        let validation =
            (self.validation || self.sync_validation || default_validation).then_some(true);
        Ok(Context::new(&ContextOptions {
            validation,
            device: self.device.clone(),
            sync_validation: self.sync_validation,
        })?)
    }
}

/// Which scenes and rays, shared by every subcommand.
#[derive(Args, Clone)]
pub struct SceneArgs {
    /// Scene: `builtin:NAME` or a .glb/.gltf path; repeatable (default depends on the command).
    #[arg(long = "scene", value_name = "SCENE")]
    pub scenes: Vec<String>,
    /// Camera resolution, WIDTHxHEIGHT: one ray per pixel from the scene's default camera
    /// [default: 128x128; bench: the profile's].
    #[arg(long, value_parser = parse_res)]
    pub res: Option<(u32, u32)>,
    /// Trace rays from FILE instead of the camera (binary RAY1 or CSV `ox,oy,oz,dx,dy,dz[,tmin,tmax]`).
    #[arg(long, value_name = "FILE")]
    pub rays: Option<PathBuf>,
}

impl SceneArgs {
    pub fn scene_list(&self, default: &[&str]) -> Vec<String> {
        if self.scenes.is_empty() {
            default.iter().map(|s| s.to_string()).collect()
        } else {
            self.scenes.clone()
        }
    }

    /// The camera resolution, or `default` when not given.
    pub fn res_or(&self, default: (u32, u32)) -> (u32, u32) {
        self.res.unwrap_or(default)
    }

    /// The rays for `scene` and a description of them.
    pub fn rays_for(&self, scene: &Scene) -> Result<(Rays, String)> {
        self.rays_at(scene, self.res_or(DEFAULT_RES))
    }

    /// As `rays_for`, with camera rays at `res`.
    pub fn rays_at(&self, scene: &Scene, res: (u32, u32)) -> Result<(Rays, String)> {
        if let Some(p) = &self.rays {
            let r = Rays::read_file(p)?;
            Ok((r, p.display().to_string()))
        } else {
            let (w, h) = res;
            Ok((
                Rays::camera(&scene.camera, w, h)?,
                format!("camera {w}x{h}"),
            ))
        }
    }
}

/// Camera resolution of every command but `bench` (which uses its profile's).
pub const DEFAULT_RES: (u32, u32) = (128, 128);

pub fn load_scene(spec: &str) -> Result<Scene> {
    let scene = Scene::load(spec).with_context(|| format!("loading scene {spec}"))?;
    for w in &scene.warnings {
        eprintln!("warning: {w}");
    }
    Ok(scene)
}

pub fn parse_res(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got {s:?}"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("{v:?} in {s:?} is not a whole number"))
    };
    let (w, h) = (p(w)?, p(h)?);
    if w == 0 || h == 0 {
        return Err(format!("resolution {s} is empty"));
    }
    Ok((w, h))
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum LayoutArg {
    Aos,
    Soa,
    All,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum SortArg {
    /// Insertion sort inside the any-hit shader.
    Progressive,
    /// Selection sort in a compute pass after traversal.
    Post,
    /// No sort: traversal order.
    None,
    /// Candidates appended on the device, sorted and merged on the host as
    /// they are read back (compute backend, all hits).
    Host,
    /// Every one of them (where the query allows it).
    All,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum BackendArg {
    /// Ray tracing pipeline (raygen + any-hit).
    Pipeline,
    /// Inline ray query in a compute shader (GLSL).
    Query,
    /// The same ray-query gather in WGSL, compiled by naga.
    Wgsl,
    /// The GLSL kernels over the library's own BVH in a plain compute shader (keep-N,
    /// culling, next-hit, epsilon re-trace; no ray tracing shader stage; trace and render
    /// then build no driver BVH).
    Compute,
    /// Every backend the device supports.
    All,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum TraversalArg {
    /// Per device and rays: packet for camera rays and wide for others on CPU devices (lavapipe), per-lane on GPUs.
    Auto,
    /// Each lane walks its own ray.
    Lane,
    /// The lanes of a subgroup walk the tree together (subgroups of 8+ lanes).
    Packet,
    /// One ray per subgroup over 8-wide nodes, a lane per child and per leaf triangle.
    Wide,
    /// Every kernel the device can run (verify and bench compare them).
    All,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum OutputArg {
    /// Slots for the worst case, allocated up front.
    Fixed,
    /// Count, scan, allocate exactly, gather.
    Exact,
}

impl OutputArg {
    pub fn output(self) -> multihit::Output {
        match self {
            Self::Fixed => multihit::Output::Fixed,
            Self::Exact => multihit::Output::Exact,
        }
    }
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum MethodArg {
    /// Record every candidate, ignore it, keep the N closest.
    Gather,
    /// N-closest with node culling: accept the N-th of a full buffer so tmax shrinks.
    Cull,
    /// Exact next-hit: one closest-hit search (plus a tie search) per hit.
    NextHit,
    /// Closest hit, then again from the hit point + epsilon (inexact; for comparison).
    EpsRetrace,
    All,
}

/// The gather configuration, shared by every subcommand.
#[derive(Args, Clone)]
pub struct QueryArgs {
    /// Traversal backend.
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// Multi-hit method; a comma list where a command runs several (bench, verify).
    #[arg(long, alias = "methods", value_enum, value_delimiter = ',')]
    pub method: Vec<MethodArg>,
    /// Hit buffer layout.
    #[arg(long, value_enum)]
    pub layout: Option<LayoutArg>,
    /// When hits are sorted into ray order [default: progressive; `trace`
    /// of every hit on the compute backend without --capacity: host where
    /// its capacity sample's candidates arrive out of order enough for it
    /// to pay, else progressive (the same hits)].
    #[arg(long, value_enum)]
    pub sort: Option<SortArg>,
    /// How many closest hits per ray: a number, `all`, or a comma list (e.g. 1,4,16,all).
    #[arg(long = "max-hits", value_name = "N", value_delimiter = ',', value_parser = parse_max_hits)]
    pub max_hits: Vec<MaxHits>,
    /// Hit slots per ray for `--max-hits all`: a cap; rays with more hits keep the closest and
    /// count as overflowed [default: trace and bench 128; trace without it returns every hit:
    /// the slots a sample of the rays needs, and the rays that overflow them traced again].
    #[arg(long)]
    pub capacity: Option<u32>,
    /// Report every triangle the driver reports at shared edges and vertices (no merging).
    #[arg(long)]
    pub no_merge: bool,
    /// Also record barycentrics.
    #[arg(long)]
    pub barycentrics: bool,
    /// Epsilon re-trace's step past each hit, in t units (default: scene scale x 2^-13).
    #[arg(long, value_name = "EPS")]
    pub retrace_eps: Option<f32>,
    /// Hit buffer sizing: `fixed` (capacity or N slots per ray) or `exact` (count pass, GPU scan,
    /// one allocation of the total; gather only) [default: fixed; bench: both for all-hit gathering].
    #[arg(long = "output", value_enum)]
    pub output_mode: Option<OutputArg>,
    /// The compute backend's traversal kernel; a comma list where a command runs several
    /// [default: auto; verify and bench: all].
    #[arg(long, value_enum, value_delimiter = ',')]
    pub traversal: Vec<TraversalArg>,
    /// Hit-slot memory per launch, e.g. 256M or 2G; larger traces are split into ray tiles
    /// [default: 1G, at most the device's buffer limits].
    #[arg(long, value_name = "BYTES", value_parser = parse_bytes)]
    pub memory_budget: Option<u64>,
    #[command(flatten)]
    pub build: BuildArgs,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum OrderArg {
    /// The scene's own order (what the driver gets unaided).
    File,
    /// Morton code of the centroids.
    Morton,
    /// Triangles by recursive median split on the longest axis (a midpoint-splitting builder
    /// reproduces it), instances and geometries by SAH leaf order (their sizes differ widely).
    Median,
    /// Leaf order of a binned-SAH tree built on the host.
    Sah,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum BlasArg {
    /// One BLAS per mesh, one TLAS instance per scene instance.
    PerMesh,
    /// Meshes used by one instance each merged into one BLAS, one geometry per part.
    Merged,
    /// Per mesh (measured faster on lavapipe), merged only when the instances do not fit the
    /// device's TLAS.
    Auto,
}

/// How acceleration structures are built: the same hits (and ids) every
/// way, only build and trace times differ.
#[derive(Args, Clone)]
pub struct BuildArgs {
    /// Order of triangles, BLAS geometries and TLAS instances handed to the driver's BVH
    /// builder [default: median].
    #[arg(long, value_enum)]
    pub order: Option<OrderArg>,
    /// BLAS per mesh, or single-use meshes merged [default: auto].
    #[arg(long, value_enum)]
    pub blas: Option<BlasArg>,
    /// The compute backend's BVH: instances flattened into one level, or a BVH per mesh under
    /// one of instances [default: auto: two levels where flattening would more than double
    /// the triangles].
    #[arg(long, value_enum)]
    pub instancing: Option<InstancingArg>,
    /// The compute backend's BVH: spatial splits where boxes would overlap (a triangle may sit
    /// in several leaves; fewer traversal steps around long thin triangles), or object splits
    /// only [default: spatial].
    #[arg(long, value_enum)]
    pub splits: Option<SplitsArg>,
    /// The compute backend's BVH: the most triangles a leaf holds [default: auto: 8 on CPU
    /// devices, where packets of 8 rays test a leaf together, 4 on GPUs].
    #[arg(long, value_enum)]
    pub leaves: Option<LeavesArg>,
    /// The compute backend's BVH: keep it on disk ($XDG_CACHE_HOME/multihit/bvh, else
    /// ~/.cache/multihit/bvh; at most 1 GiB, oldest out first) and load it when the same
    /// scene is built with the same options again instead of building it. A file that
    /// does not check out is ignored with a warning. MULTIHIT_NO_CACHE=1 turns it off.
    #[arg(long)]
    pub bvh_cache: bool,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum LeavesArg {
    /// 8 on CPU devices, 4 on GPUs.
    Auto,
    /// Leaves of at most 4 triangles.
    #[value(name = "4")]
    Four,
    /// Leaves of at most 8 triangles.
    #[value(name = "8")]
    Eight,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum SplitsArg {
    /// Object and spatial splits (SBVH).
    Spatial,
    /// Object splits only (binned SAH), each triangle in one leaf.
    Object,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum InstancingArg {
    /// Every instance's triangles in world space, one level.
    Flatten,
    /// A BVH per mesh in object space under a BVH of the instances.
    TwoLevel,
    /// Two levels where flattening would more than double the triangles.
    Auto,
}

impl BuildArgs {
    pub fn options(&self) -> multihit::BuildOptions {
        let d = multihit::BuildOptions::default();
        multihit::BuildOptions {
            order: self.order.map_or(d.order, |o| match o {
                OrderArg::File => multihit::BuildOrder::File,
                OrderArg::Morton => multihit::BuildOrder::Morton,
                OrderArg::Median => multihit::BuildOrder::Median,
                OrderArg::Sah => multihit::BuildOrder::Sah,
            }),
            blas: self.blas.map_or(d.blas, |b| match b {
                BlasArg::PerMesh => multihit::BlasMode::PerMesh,
                BlasArg::Merged => multihit::BlasMode::Merged,
                BlasArg::Auto => multihit::BlasMode::Auto,
            }),
            own_bvh: false,
            compute_only: false,
            instancing: match self.instancing {
                Some(InstancingArg::Flatten) => multihit::bvh::Instancing::Flatten,
                Some(InstancingArg::TwoLevel) => multihit::bvh::Instancing::TwoLevel,
                _ => multihit::bvh::Instancing::Auto,
            },
            splits: match self.splits {
                Some(SplitsArg::Object) => multihit::bvh::Splits::Object,
                _ => multihit::bvh::Splits::Spatial,
            },
            leaves: match self.leaves {
                Some(LeavesArg::Four) => multihit::bvh::Leaves::Four,
                Some(LeavesArg::Eight) => multihit::bvh::Leaves::Eight,
                _ => multihit::bvh::Leaves::Auto,
            },
            bvh_cache: self.bvh_cache,
        }
    }
}

fn parse_bytes(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let (num, mult) = match t.char_indices().last() {
        Some((i, 'k' | 'K')) => (&t[..i], 1u64 << 10),
        Some((i, 'm' | 'M')) => (&t[..i], 1 << 20),
        Some((i, 'g' | 'G')) => (&t[..i], 1 << 30),
        _ => (t, 1),
    };
    let n: u64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a size (a number, optionally K, M or G)"))?;
    n.checked_mul(mult)
        .filter(|&b| b > 0)
        .ok_or_else(|| format!("{s:?} is not a positive size that fits 64 bits"))
}

impl QueryArgs {
    /// The cap on hit slots per ray: `--capacity`, else the library's default.
    pub fn capacity(&self) -> u32 {
        self.capacity.unwrap_or(Query::default().capacity)
    }

    /// A tracer for `scene` with this command's memory budget and build
    /// options; `default` is the command's backend when none is given (the
    /// compute backend's own BVH is built only when it may run).
    pub fn tracer(
        &self,
        ctx: &Arc<Context>,
        scene: &Scene,
        default: BackendArg,
    ) -> Result<multihit::Tracer> {
        let mut options = self.build.options();
        options.own_bvh = matches!(
            self.backend.unwrap_or(default),
            BackendArg::Compute | BackendArg::All
        );
        self.tracer_with(ctx, scene, options, &[])
    }

    /// `tracer` for a command that traces only the one configuration
    /// `single` gives, `query`: with `--backend compute` the driver's BVH,
    /// which no trace of it would read, is not built, and the query's
    /// pipelines are made while the own BVH builds.
    pub fn single_tracer(
        &self,
        ctx: &Arc<Context>,
        scene: &Scene,
        default: BackendArg,
        query: &Query,
    ) -> Result<multihit::Tracer> {
        let mut options = self.build.options();
        let compute = self.backend.unwrap_or(default) == BackendArg::Compute;
        options.own_bvh = compute;
        options.compute_only = compute;
        let prepare = if compute { &[query.clone()][..] } else { &[] };
        self.tracer_with(ctx, scene, options, prepare)
    }

    fn tracer_with(
        &self,
        ctx: &Arc<Context>,
        scene: &Scene,
        options: multihit::BuildOptions,
        prepare: &[Query],
    ) -> Result<multihit::Tracer> {
        let mut t = multihit::Tracer::with_pipelines(ctx, scene, options, prepare)?;
        if let Some(b) = self.memory_budget {
            t.set_memory_budget(b);
        }
        Ok(t)
    }
}

fn parse_max_hits(s: &str) -> std::result::Result<MaxHits, String> {
    if s.eq_ignore_ascii_case("all") {
        return Ok(MaxHits::All);
    }
    match s.trim().parse::<u32>() {
        Ok(0) => Err("N (max hits) must be at least 1".into()),
        Ok(n) => Ok(MaxHits::N(n)),
        Err(_) => Err(format!("{s:?} is neither a number nor `all`")),
    }
}

impl QueryArgs {
    /// Backends asked for; `all` leaves out those the device lacks.
    pub fn backends(&self, default: BackendArg, ctx: &Context) -> Vec<Backend> {
        match self.backend.unwrap_or(default) {
            BackendArg::Pipeline => vec![Backend::Pipeline],
            BackendArg::Query => vec![Backend::RayQuery],
            BackendArg::Wgsl => vec![Backend::Wgsl],
            BackendArg::Compute => vec![Backend::Compute],
            BackendArg::All if ctx.info().ray_query => {
                vec![
                    Backend::Pipeline,
                    Backend::RayQuery,
                    Backend::Wgsl,
                    Backend::Compute,
                ]
            }
            BackendArg::All => {
                eprintln!(
                    "note: {} has no ray queries; running the pipeline and compute backends",
                    ctx.info().name
                );
                vec![Backend::Pipeline, Backend::Compute]
            }
        }
    }

    /// Compute-backend kernels asked for; `all` is those the device runs.
    pub fn traversals(&self, default: TraversalArg, ctx: &Context) -> Vec<Traversal> {
        let asked = if self.traversal.is_empty() {
            vec![default]
        } else {
            self.traversal.clone()
        };
        let mut out = Vec::new();
        for t in asked {
            let these: &[Traversal] = match t {
                TraversalArg::Auto => &[Traversal::Auto],
                TraversalArg::Lane => &[Traversal::Lane],
                TraversalArg::Packet => &[Traversal::Packet],
                TraversalArg::Wide => &[Traversal::Wide],
                TraversalArg::All => &[Traversal::Lane, Traversal::Packet, Traversal::Wide],
            };
            for &x in these
                .iter()
                .filter(|x| t != TraversalArg::All || x.resolve(ctx.info(), true).is_ok())
            {
                if !out.contains(&x) {
                    out.push(x);
                }
            }
        }
        out
    }

    pub fn methods(&self, default: MethodArg) -> Vec<Method> {
        let asked = if self.method.is_empty() {
            vec![default]
        } else {
            self.method.clone()
        };
        let mut out = Vec::new();
        for m in asked {
            let these: &[Method] = match m {
                MethodArg::Gather => &[Method::Gather],
                MethodArg::Cull => &[Method::Cull],
                MethodArg::NextHit => &[Method::NextHit],
                MethodArg::EpsRetrace => &[Method::EpsRetrace],
                MethodArg::All => &[
                    Method::Gather,
                    Method::Cull,
                    Method::NextHit,
                    Method::EpsRetrace,
                ],
            };
            for &x in these {
                if !out.contains(&x) {
                    out.push(x);
                }
            }
        }
        out
    }

    pub fn layouts(&self, default: LayoutArg) -> Vec<HitLayout> {
        match self.layout.unwrap_or(default) {
            LayoutArg::Aos => vec![HitLayout::Aos],
            LayoutArg::Soa => vec![HitLayout::Soa],
            LayoutArg::All => vec![HitLayout::Aos, HitLayout::Soa],
        }
    }

    pub fn sorts(&self, default: SortArg) -> Vec<SortMode> {
        match self.sort.unwrap_or(default) {
            SortArg::Progressive => vec![SortMode::Progressive],
            SortArg::Post => vec![SortMode::PostPass],
            SortArg::None => vec![SortMode::None],
            SortArg::Host => vec![SortMode::Host],
            SortArg::All => vec![
                SortMode::Progressive,
                SortMode::PostPass,
                SortMode::None,
                SortMode::Host,
            ],
        }
    }

    pub fn max_hits(&self, default: &[MaxHits]) -> Vec<MaxHits> {
        if self.max_hits.is_empty() {
            default.to_vec()
        } else {
            self.max_hits.clone()
        }
    }

    /// Exactly one configuration (for `trace`).
    pub fn single(&self) -> Result<Query> {
        let (l, s, n, m) = (
            self.layouts(LayoutArg::Aos),
            self.sorts(SortArg::Progressive),
            self.max_hits(&[MaxHits::All]),
            self.methods(MethodArg::Gather),
        );
        if l.len() != 1
            || s.len() != 1
            || n.len() != 1
            || m.len() != 1
            || self.backend == Some(BackendArg::All)
            || self.traversal.len() > 1
            || self.traversal.contains(&TraversalArg::All)
        {
            bail!(
                "this command traces one configuration: give one --backend, --method, \
                 --layout, --sort, --max-hits and --traversal"
            );
        }
        if !self.traversal.is_empty() && self.backend != Some(BackendArg::Compute) {
            bail!("--traversal picks the compute backend's kernel: add --backend compute");
        }
        let q = Query {
            method: m[0],
            backend: match self.backend {
                Some(BackendArg::Query) => Backend::RayQuery,
                Some(BackendArg::Wgsl) => Backend::Wgsl,
                Some(BackendArg::Compute) => Backend::Compute,
                _ => Backend::Pipeline,
            },
            layout: l[0],
            sort: s[0],
            max_hits: n[0],
            capacity: self.capacity(),
            merge: !self.no_merge,
            barycentrics: self.barycentrics,
            retrace_eps: self.retrace_eps,
            output: self
                .output_mode
                .map_or(multihit::Output::Fixed, OutputArg::output),
            traversal: match self.traversal.first() {
                Some(TraversalArg::Lane) => Traversal::Lane,
                Some(TraversalArg::Packet) => Traversal::Packet,
                Some(TraversalArg::Wide) => Traversal::Wide,
                _ => Traversal::Auto,
            },
            ..Query::default()
        };
        q.validate()?;
        Ok(q)
    }
}

/// Where a command writes its results for scripts: one spelling for
/// every command (`trace` has its own, with `bin` and streaming).
#[derive(Args, Clone, Default)]
pub struct ResultsArgs {
    /// Write the results to FILE; `-` for standard output (then no table).
    #[arg(short = 'o', long = "out", value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Results format [default: by the file's extension: .csv csv, else json].
    #[arg(long, value_enum, requires = "out")]
    pub format: Option<ResultsFormat>,
    /// The same as `--out FILE --format json`.
    #[arg(long, value_name = "FILE", conflicts_with = "out")]
    pub json: Option<PathBuf>,
}

#[derive(ValueEnum, Clone, Copy, PartialEq, Eq, Debug)]
pub enum ResultsFormat {
    Json,
    Csv,
}

impl ResultsArgs {
    /// The file and its format, if results are to be written.
    pub fn target(&self) -> Option<(PathBuf, ResultsFormat)> {
        if let Some(p) = &self.json {
            return Some((p.clone(), ResultsFormat::Json));
        }
        let p = self.out.clone()?;
        let by_extension = if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) {
            ResultsFormat::Csv
        } else {
            ResultsFormat::Json
        };
        Some((p.clone(), self.format.unwrap_or(by_extension)))
    }

    /// Results go to standard output, so tables are not printed.
    pub fn to_stdout(&self) -> bool {
        self.target().is_some_and(|(p, _)| p.as_os_str() == "-")
    }

    /// Writes `json` or `csv` (whichever the target asks for) to it.
    pub fn write(
        &self,
        json: impl FnOnce() -> serde_json::Value,
        csv: impl FnOnce() -> String,
    ) -> Result<()> {
        let Some((path, format)) = self.target() else {
            return Ok(());
        };
        let text = match format {
            ResultsFormat::Json => serde_json::to_string_pretty(&json())?,
            ResultsFormat::Csv => csv(),
        };
        if path.as_os_str() == "-" {
            print!("{text}");
            if !text.ends_with('\n') {
                println!();
            }
        } else {
            super::write_file(&path, &text)?;
            println!("wrote {}", path.display());
        }
        Ok(())
    }
}

/// A peer engine to run the same rays through (`verify --peer`, `bench --peer`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PeerArg {
    /// Embree 3 (robust mode), from libembree-dev (a build with `--features embree`).
    Embree,
}
