//! What a trace asks for: method, hit layout, sort mode, how many hits, and
//! which record fields.

use crate::error::{Error, Result};

/// Hit buffer layout on the GPU (paper section 2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum HitLayout {
    /// Array of structures: one record per slot.
    Aos,
    /// Structure of arrays: one array per field.
    Soa,
}

/// When hits are put in ray order (paper section 2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum SortMode {
    /// Insertion sort inside the any-hit shader as hits arrive.
    Progressive,
    /// Unsorted gathering, then a selection sort in a compute pass.
    PostPass,
    /// Unsorted gathering, no sort: hits come back in traversal order.
    None,
    /// Every candidate appended as it arrives, with no search, merge or
    /// shift on the device; each ray's are put in ray order, repeats
    /// dropped and duplicate crossings merged (the same rules as
    /// `same_crossing` in insert.glsl) on the host as they are read back.
    /// On a CPU device the insertion's searches and shifts are loops over
    /// the lanes: this takes m35's all-hit kernel at 512x512 from 44-55 to
    /// 31-33 ms (docs/backends.md). All hits with the compute backend's
    /// gathering only (the host needs the scene and the rays, so not for
    /// [`crate::GpuHits`] an application reads itself); a ray's
    /// `RayStats::found` counts its candidates.
    Host,
}

/// How many hits per ray.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum MaxHits {
    /// The N closest.
    N(u32),
    /// Every hit, up to the query's capacity per ray (overflow is counted).
    All,
}

/// How hits are found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Method {
    /// Any-hit gathering (the multi-hit method): every candidate is recorded
    /// and ignored, the N closest kept.
    Gather,
    /// N-closest with node culling (Gribble, Ray Tracing Gems 2019): the
    /// candidate that becomes the N-th of a full buffer is accepted, so tmax
    /// shrinks and farther nodes are culled. Needs `MaxHits::N`. Rays whose
    /// N-th hit ties the committed t are re-traced without culling.
    Cull,
    /// Exact next-hit, multi-pass: per hit, a closest-hit search among the
    /// candidates strictly after the previous hit in the library's order,
    /// then a one-ulp tie search. Exact, cost grows with N.
    NextHit,
    /// Epsilon re-trace (the method the paper calls unusable): closest hit,
    /// new ray from the hit point moved `retrace_eps` along the ray. Inexact
    /// by design; measured, not recommended.
    EpsRetrace,
    /// Baseline: opaque traversal with a closest-hit shader, one hit per ray
    /// (ray queries and the compute backend: one closest-hit traversal).
    FirstHit,
}

impl Method {
    /// Whether results must equal the reference (all but epsilon re-trace).
    pub fn is_exact(self) -> bool {
        self != Method::EpsRetrace
    }

    /// Methods whose hits come out in ray order whatever the sort mode.
    pub fn always_sorted(self) -> bool {
        matches!(
            self,
            Method::NextHit | Method::EpsRetrace | Method::FirstHit
        )
    }
}

/// Which shader form runs the traversal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Backend {
    /// Ray tracing pipeline: raygen + any-hit (+ closest-hit, miss).
    Pipeline,
    /// Inline ray query in a compute shader (`GL_EXT_ray_query`); needs
    /// `VK_KHR_ray_query`, which NVIDIA's driver on H100/H200 lacks.
    RayQuery,
    /// The same ray-query gather written in WGSL (`shaders/wgsl/gather.wgsl`)
    /// and compiled by naga; keep-N and culling, no barycentrics, hit
    /// buffers within maxStorageBufferRange (WGSL has no device addresses).
    Wgsl,
    /// The ray-query kernels (gather, next-hit, epsilon re-trace) over the
    /// library's own BVH (src/bvh.rs) in a plain compute shader: no ray
    /// tracing extension, culling prunes by the N-th hit. Every method but
    /// the first-hit baseline; the tracer must be built with
    /// `BuildOptions::own_bvh`.
    Compute,
}

impl Backend {
    pub fn uses_ray_query(self) -> bool {
        matches!(self, Backend::RayQuery | Backend::Wgsl)
    }

    /// As `--backend` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Pipeline => "pipeline",
            Backend::RayQuery => "query",
            Backend::Wgsl => "wgsl",
            Backend::Compute => "compute",
        }
    }
}

/// How the compute backend walks its BVH (the other backends ignore it).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub enum Traversal {
    /// Chosen per device and rays ([`Traversal::resolve`]): on CPU devices
    /// (lavapipe) `Packet` for coherent rays and `Wide` for the others,
    /// `Lane` elsewhere.
    #[default]
    Auto,
    /// Each lane walks its own ray's path.
    Lane,
    /// The lanes of a subgroup (a 4x2 pixel block per 8 lanes) walk one
    /// path together, entering a node when any lane's ray enters it; needs
    /// subgroups of 8 or more lanes with vote and ballot in compute.
    Packet,
    /// One ray per subgroup over a BVH of 8-wide nodes, a lane per child
    /// box and per leaf triangle (as Embree on a CPU): no divergence, for
    /// incoherent rays; needs subgroups of 8 or more lanes with vote,
    /// ballot, arithmetic and shuffle in compute.
    Wide,
}

impl Traversal {
    /// The kernel this device runs for rays that are `coherent` (see
    /// [`crate::PacketSpread::suits_packets`]): `Auto` becomes packet
    /// traversal on CPU devices for coherent rays, where it pays (1.0-2.4x
    /// on lavapipe at 512x512, README "Compute backend"; SIMD lanes run in
    /// lockstep, as packets assume), wide traversal there for incoherent
    /// rays (1.0-1.3x faster than per-lane on random rays, 3-4x slower
    /// than packets on camera rays; docs/backends.md), and per-lane
    /// traversal elsewhere.
    /// `Packet` where the device cannot run it is an error.
    pub fn resolve(self, info: &crate::vk::DeviceInfo, coherent: bool) -> Result<Traversal> {
        let packet_ok = info.subgroup_size >= 8 && info.vote_compute && info.ballot_compute;
        match self {
            Traversal::Lane => Ok(Traversal::Lane),
            Traversal::Packet if packet_ok => Ok(Traversal::Packet),
            Traversal::Packet => Err(Error::MissingFeature(format!(
                "packet traversal: subgroups of at least 8 lanes with vote and ballot in \
                 compute shaders ({} has {} lanes{})",
                info.name,
                info.subgroup_size,
                if info.vote_compute && info.ballot_compute {
                    ""
                } else {
                    ", no vote/ballot"
                }
            ))),
            Traversal::Wide if packet_ok && info.arithmetic_shuffle_compute => Ok(Traversal::Wide),
            Traversal::Wide => Err(Error::MissingFeature(format!(
                "wide traversal: subgroups of at least 8 lanes with vote, ballot, arithmetic \
                 and shuffle in compute shaders ({} has {} lanes)",
                info.name, info.subgroup_size
            ))),
            Traversal::Auto if packet_ok && coherent && info.is_cpu() => Ok(Traversal::Packet),
            Traversal::Auto if packet_ok && info.arithmetic_shuffle_compute && info.is_cpu() => {
                Ok(Traversal::Wide)
            }
            Traversal::Auto => Ok(Traversal::Lane),
        }
    }

    /// As `--traversal` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Traversal::Auto => "auto",
            Traversal::Lane => "lane",
            Traversal::Packet => "packet",
            Traversal::Wide => "wide",
        }
    }
}

/// Each compute-backend query once per traversal in `ts` (other queries
/// as they are), for commands that compare or check the kernels.
pub fn with_traversals(queries: Vec<Query>, ts: &[Traversal]) -> Vec<Query> {
    let mut out = Vec::new();
    for q in queries {
        if q.backend != Backend::Compute || ts.is_empty() {
            out.push(q);
            continue;
        }
        for &traversal in ts {
            let c = Query {
                traversal,
                ..q.clone()
            };
            if !out.contains(&c) {
                out.push(c);
            }
        }
    }
    out
}

/// A trace request.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Query {
    pub method: Method,
    pub backend: Backend,
    pub layout: HitLayout,
    pub sort: SortMode,
    pub max_hits: MaxHits,
    /// Slots per ray when `max_hits` is `All`; rays with more crossings keep
    /// the closest `capacity` and are counted as overflowed.
    pub capacity: u32,
    /// Record barycentrics (u, v of vertices 1 and 2).
    pub barycentrics: bool,
    /// Merge the driver's duplicate reports at shared edges and vertices into
    /// one crossing per surface (on by default; see the README's hit semantics).
    pub merge: bool,
    /// Merge tolerance in t; `None` uses the scene's default (scale x 2^-17).
    pub merge_eps: Option<f32>,
    /// Epsilon re-trace's step past each hit, in t units; `None`: scale x 2^-13.
    pub retrace_eps: Option<f32>,
    /// How the hit buffer is sized (gather only for `Exact`).
    #[serde(default)]
    pub output: Output,
    /// The compute backend's traversal kernel.
    #[serde(default)]
    pub traversal: Traversal,
    /// Every field of each ray's `RayStats` (the sort's swaps and SIMD
    /// use, candidates, committed t); false: count, found and flags only,
    /// the rest read back as zero (passes 1, committed +inf) by
    /// `GpuHits::read` and left unwritten on the device. What a caller
    /// that wants the hits needs: 3 of the record's 10 words stored per ray
    /// (m35 512x512, all hits, compute, one launch of 32 slots a ray: 68.9
    /// -> 58.8 ms of GPU, median of 3). The tie
    /// probe of culling through the driver reads the full record, so
    /// that method keeps it whatever this says, as does the WGSL kernel.
    #[serde(default = "yes")]
    pub full_stats: bool,
}

fn yes() -> bool {
    true
}

/// Hit buffer sizing.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub enum Output {
    /// `capacity` (or N) slots per ray, allocated up front.
    #[default]
    Fixed,
    /// Two passes: count each ray's candidates, scan the counts on the GPU,
    /// allocate exactly their total (at most N per ray), gather straight
    /// into each ray's slice. No overflow, no worst-case guess.
    Exact,
}

impl Default for Query {
    fn default() -> Self {
        Self {
            method: Method::Gather,
            backend: Backend::Pipeline,
            layout: HitLayout::Aos,
            sort: SortMode::Progressive,
            max_hits: MaxHits::All,
            capacity: 128,
            barycentrics: false,
            merge: true,
            merge_eps: None,
            retrace_eps: None,
            output: Output::Fixed,
            traversal: Traversal::Auto,
            full_stats: true,
        }
    }
}

/// Largest N or capacity accepted: far past any real scene's depth, and small
/// enough that per-ray loops in the shaders stay bounded.
pub const MAX_SLOTS_PER_RAY: u32 = 1 << 16;

impl Query {
    /// The N closest hits, sorted progressively, AoS.
    pub fn closest(n: u32) -> Self {
        Self {
            max_hits: MaxHits::N(n),
            ..Self::default()
        }
    }

    /// The first-hit baseline.
    pub fn first_hit() -> Self {
        Self {
            method: Method::FirstHit,
            max_hits: MaxHits::N(1),
            ..Self::default()
        }
    }

    /// Hit slots per ray on the GPU.
    pub fn slots_per_ray(&self) -> u32 {
        match (self.method, self.max_hits) {
            (Method::FirstHit, _) => 1,
            (_, MaxHits::N(n)) => n,
            (_, MaxHits::All) => self.capacity,
        }
    }

    /// Bytes per hit record.
    pub fn record_size(&self) -> u64 {
        crate::layout::record::record_bytes(self.barycentrics) as u64
    }

    /// Whether the kernels store this query's statistics lean
    /// (`full_stats` false, where the method's kernel can): gathering, and
    /// culling on the compute backend, whose ends are `gather_end`'s.
    pub fn counts_only(&self) -> bool {
        !self.full_stats
            && self.backend != Backend::Wgsl
            && match self.method {
                Method::Gather => true,
                Method::Cull => self.backend == Backend::Compute,
                _ => false,
            }
    }

    pub fn validate(&self) -> Result<()> {
        if let MaxHits::N(0) = self.max_hits {
            return Err(Error::Query("N (max hits) must be at least 1".into()));
        }
        if self.method == Method::FirstHit && self.max_hits != MaxHits::N(1) {
            return Err(Error::Query(
                "the first-hit baseline returns one hit per ray: use max hits 1".into(),
            ));
        }
        if self.method == Method::FirstHit && self.backend == Backend::Wgsl {
            return Err(Error::Query(
                "the WGSL kernel has no first-hit baseline (use culling with max hits 1)".into(),
            ));
        }
        if self.backend == Backend::Wgsl {
            if !matches!(self.method, Method::Gather | Method::Cull) {
                return Err(Error::Query(
                    "the WGSL kernel implements keep-N gathering and culling only".into(),
                ));
            }
            if self.barycentrics {
                return Err(Error::Query(
                    "the WGSL kernel records no barycentrics".into(),
                ));
            }
        }
        if self.method == Method::Cull && self.max_hits == MaxHits::All {
            return Err(Error::Query(
                "culling keeps the N closest: give a number of max hits, not all".into(),
            ));
        }
        let slots = self.slots_per_ray();
        if slots == 0 {
            return Err(Error::Query("capacity must be at least 1".into()));
        }
        if slots > MAX_SLOTS_PER_RAY {
            return Err(Error::Query(format!(
                "{slots} hit slots per ray is more than the supported {MAX_SLOTS_PER_RAY}"
            )));
        }
        if let Some(e) = self.retrace_eps {
            if !(e.is_finite() && e > 0.0) {
                return Err(Error::Query(format!(
                    "re-trace epsilon {e} must be finite and > 0"
                )));
            }
        }
        if self.output == Output::Exact
            && (self.method != Method::Gather || self.backend == Backend::Wgsl)
        {
            return Err(Error::Query(
                "exact-size output is built for gathering on the pipeline and ray-query \
                 backends; use Output::Fixed for the others"
                    .into(),
            ));
        }
        if self.sort == SortMode::Host
            && !(self.backend == Backend::Compute
                && self.method == Method::Gather
                && self.max_hits == MaxHits::All
                && self.output == Output::Fixed)
        {
            return Err(Error::Query(
                "host sorting is built for all hits gathered by the compute backend in fixed \
                 slots; use the progressive or post-pass sort for the others"
                    .into(),
            ));
        }
        if let Some(e) = self.merge_eps {
            if !(e.is_finite() && e >= 0.0) {
                return Err(Error::Query(format!(
                    "merge tolerance {e} must be finite and >= 0"
                )));
            }
        }
        Ok(())
    }

    /// A short name for tables: `aos/progressive/N=4`, `first-hit`,
    /// `rq/first-hit`, `rq/cull/soa/post/N=1` (backend and method prefixes
    /// only when not the defaults).
    pub fn label(&self) -> String {
        let mut prefix = String::new();
        match self.backend {
            Backend::RayQuery => prefix += "rq/",
            Backend::Wgsl => prefix += "wgsl/",
            Backend::Compute => match self.traversal {
                Traversal::Auto => prefix += "compute/",
                t => prefix += &format!("compute-{}/", t.name()),
            },
            Backend::Pipeline => {}
        }
        if self.method == Method::FirstHit {
            return prefix + "first-hit";
        }
        match self.method {
            Method::Cull => prefix += "cull/",
            Method::NextHit => prefix += "next-hit/",
            Method::EpsRetrace => prefix += "eps-retrace/",
            _ => {}
        }
        let layout = match self.layout {
            HitLayout::Aos => "aos",
            HitLayout::Soa => "soa",
        };
        let sort = match self.sort {
            SortMode::Progressive => "progressive",
            SortMode::PostPass => "post",
            SortMode::None => "unsorted",
            SortMode::Host => "host",
        };
        let n = match self.max_hits {
            MaxHits::N(n) => format!("N={n}"),
            MaxHits::All => "all".into(),
        };
        // Settings away from the defaults: a capped all-hit buffer, an
        // explicit re-trace epsilon.
        let mut suffix = String::new();
        if self.max_hits == MaxHits::All && self.capacity != Query::default().capacity {
            suffix += &format!("/cap={}", self.capacity);
        }
        if let (Method::EpsRetrace, Some(e)) = (self.method, self.retrace_eps) {
            suffix += &format!("/eps={e:.1e}");
        }
        if self.output == Output::Exact {
            suffix += "/exact";
        }
        if self.method.always_sorted() {
            // One traversal per hit: the sort mode does not apply.
            return format!("{prefix}{layout}/{n}{suffix}");
        }
        format!("{prefix}{layout}/{sort}/{n}{suffix}")
    }
}
