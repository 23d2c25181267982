//! The library's entry point for tracing: a scene uploaded to the device
//! (vertex/index buffers, BLASes, TLAS, the geometry table the shaders use to
//! test adjacency) and the passes that gather its hits.
//!
//! Files by job: `build` (upload, acceleration structures, the own BVH,
//! moving instances), `schedule` (tiles within the memory budget, frames,
//! exact-size output), `record` (the passes into a command buffer),
//! `gpu_rays` and `gpu_hits` (device buffers an application can hold),
//! `readback` (hits back to the host, keys decoded into ids), `host_sort`
//! (host sorting's merge), `live_tiles` (the ray tiles a CPU device skips:
//! all their rays miss the scene's box). The types
//! are defined here so each file sees their fields.

mod build;
mod gpu_hits;
mod gpu_rays;
mod host_sort;
mod live_tiles;
mod readback;
mod record;
mod schedule;
mod stats;

pub use schedule::HitSample;
pub use stats::BuildStats;

use crate::error::{Error, Result};
use crate::hits::{Hit, HitList, RayStats};
use crate::passes::layout::{
    BvhStatus, GeometryEntry, HitRecord, HitRecordBary, InstanceEntry, PushConstants,
    FLAG_ALL_HITS, FLAG_COUNTS_ONLY, FLAG_CSR, FLAG_LIVE_TILES, FLAG_MERGE, FLAG_REPEATS,
    FLAG_SPREAD, PUSH_CONSTANT_SIZE, SPILL_HEADER_SIZE,
};
use crate::passes::{
    traversal_stages, Ballots, GatherMode, Launch, ScanBuffers, ScanPass, SortPass, WgslParams,
};
use crate::query::{Backend, HitLayout, MaxHits, Method, Output, Query, SortMode, Traversal};
use crate::rays::{PacketSpread, RaySpan, Rays};
use crate::scene::{BlasLimits, BuildOptions, BuildPlan, KeyTable, PlannedGeometry, Scene};
use crate::vk::{
    build_blases, build_tlas, shader_barrier, AccelStats, AccelStruct, BlasGeometry, Buffer,
    BufferPool, Context, DescriptorSet, MemoryLocation, Pooled, Submitted, Timestamps,
    TlasInstance,
};
use ash::vk;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Launch rows are this wide; ray i is at (i % W, i / W).
const LAUNCH_WIDTH: u32 = 4096;

/// Hit-slot bytes per launch unless [`Tracer::set_memory_budget`] says otherwise.
pub const DEFAULT_MEMORY_BUDGET: u64 = 1 << 30;

/// Bytes of hit and statistics buffers a tracer keeps between launches by
/// default ([`Tracer::set_buffer_reuse`]).
pub const DEFAULT_BUFFER_REUSE: u64 = 256 << 20;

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

    /// Field by field sums: the times of several launches (tiles, a
    /// second trace of overflowed rays).
    pub fn add(&mut self, o: &PassTimes) {
        self.trace_ms += o.trace_ms;
        self.probe_ms += o.probe_ms;
        self.sort_ms += o.sort_ms;
        self.readback_ms += o.readback_ms;
        self.count_ms += o.count_ms;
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
    /// The same tree in groups of 8 for the wide traversal (`bvh::WideBvh`),
    /// and its instances (two levels only).
    wide_nodes: Buffer,
    wide_instances: Option<Buffer>,
    /// `BvhStatus::max_steps` of its traversals, and the most a correct
    /// traversal can take (the default).
    max_steps: u32,
    max_visits: u32,
    /// Whether a ray may meet a triangle twice (`FLAG_REPEATS`).
    repeats: bool,
    /// The tree's top levels for the host's test of which ray tiles may
    /// meet the scene (`live_tiles`).
    cut: live_tiles::TileCut,
    /// What it was built from, to build it again when instances move.
    scene: Scene,
    instancing: crate::bvh::Instancing,
    splits: crate::bvh::Splits,
    /// Triangles per leaf at most (`BuildOptions::leaves` on this device).
    leaf: usize,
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
    /// None when built `compute_only`.
    tlas: Option<AccelStruct>,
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
    /// See [`Tracer::set_tile_skipping`].
    skip_tiles: bool,
    /// Tiles skipped since [`Tracer::take_skipped_tiles`] last read it.
    skipped_tiles: std::sync::atomic::AtomicU64,
    /// See [`Tracer::set_overlap`].
    overlap: bool,
    /// See [`Tracer::set_spill_pool`].
    spill_pool: Option<u32>,
    build: BuildStats,
    scale: f64,
    traversals: Mutex<HashMap<TraversalKey, Arc<Launch>>>,
    sorts: Mutex<HashMap<(HitLayout, bool), Arc<SortPass>>>,
    scan: Mutex<Option<Arc<ScanPass>>>,
    /// Host ms spent creating pipelines (see [`Tracer::pipeline_ms`]).
    pipeline_ms: Mutex<f64>,
    /// Hit-slot bytes on the device now, and their peak since the last
    /// [`Tracer::take_hit_slot_peak`].
    slot_meter: Arc<SlotMeter>,
    /// Hit and statistics buffers kept for the next launches
    /// ([`Tracer::set_buffer_reuse`]).
    buffers: Arc<BufferPool>,
}

/// Bytes of hit slots alive on the device (every `GpuHits` adds its slots
/// and takes them back when dropped) and their high-water mark.
#[derive(Default)]
pub(crate) struct SlotMeter {
    live: std::sync::atomic::AtomicU64,
    peak: std::sync::atomic::AtomicU64,
}

impl SlotMeter {
    fn add(&self, bytes: u64) {
        use std::sync::atomic::Ordering::Relaxed;
        let now = self.live.fetch_add(bytes, Relaxed) + bytes;
        self.peak.fetch_max(now, Relaxed);
    }

    fn sub(&self, bytes: u64) {
        self.live
            .fetch_sub(bytes, std::sync::atomic::Ordering::Relaxed);
    }

    /// The peak since the last take; starts the next from what is alive.
    fn take_peak(&self) -> u64 {
        use std::sync::atomic::Ordering::Relaxed;
        self.peak.swap(self.live.load(Relaxed), Relaxed)
    }
}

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
    hits: Pooled,
    stats: Pooled,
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
    /// CPU devices, ray-query and compute backends: the tile counters
    /// (and, after them, the tiles to trace where `live` is set).
    tiles: Option<Buffer>,
    /// The tiles traced where the tracer skips those whose rays all miss
    /// the scene (`Tracer::set_tile_skipping`); the others' rays get
    /// `live_tiles::DEAD_STATS` on readback.
    live: Option<live_tiles::LiveTiles>,
    /// The compute backend: its traversal guard and spill pool's words
    /// (`BvhStatus`).
    bvh_status: Option<Buffer>,
    /// A host-sorted every-hit launch's spill pool (its size in
    /// `BvhStatus::spill_entries`).
    spill: Option<Pooled>,
    /// Where `hit_bytes` is counted while this lives.
    meter: Arc<SlotMeter>,
}

impl Drop for GpuHits {
    fn drop(&mut self) {
        self.meter.sub(self.hit_bytes);
    }
}

impl Tracer {
    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// The most bytes of hit slots alive on the device at once since the
    /// last call (which starts the next count): after a trace, the device
    /// memory its hits took (every launch in flight together).
    pub fn take_hit_slot_peak(&self) -> u64 {
        self.slot_meter.take_peak()
    }

    /// How many 8x8 ray tiles launches skipped (`set_tile_skipping`) since
    /// the last call, which starts the next count.
    pub fn take_skipped_tiles(&self) -> u64 {
        self.skipped_tiles
            .swap(0, std::sync::atomic::Ordering::Relaxed)
    }

    /// Whether compute kernels share out their 8x8 ray tiles from a
    /// counter (`shaders/include/tiles.glsl`): on by default where the
    /// device is a CPU (lavapipe hands each thread a fixed contiguous share
    /// of a dispatch, so one busy region would leave threads idle), off
    /// elsewhere, where each workgroup traces its own tile. Applies to the
    /// hits made after the call; results are the same either way.
    pub fn set_tile_sharing(&mut self, on: bool) {
        self.share_tiles = on;
    }

    /// Whether the compute backend's gathering skips the 8x8 ray tiles
    /// whose rays all miss the scene's box (found on the host, by a test
    /// with a margin, so no hit is lost), writing those rays' statistics
    /// itself: on by default where tiles are shared out (CPU devices; see
    /// `set_tile_sharing`, which it needs), for fixed-slot gathering and
    /// culling without the post-pass sort. The same hits and statistics
    /// either way.
    pub fn set_tile_skipping(&mut self, on: bool) {
        self.skip_tiles = on;
    }

    /// Entries of the spill pool each launch of an every-hit trace with
    /// host sorting gets (`trace_uncapped`, `trace_tiles_complete_joined`
    /// and `trace_tiles_complete_sized`, whose overflowed rays are traced
    /// again): a candidate past its ray's slots is stored there, so only
    /// the rays that find the pool full are traced again. None (the
    /// default): a quarter of the launch's rays, at least 4096 (24 bytes
    /// each with barycentrics); 0: no pool. The same hits either way.
    pub fn set_spill_pool(&mut self, entries: Option<u32>) {
        self.spill_pool = entries;
    }

    /// Spill pool entries of a launch of `rays` rays (`set_spill_pool`).
    fn spill_entries(&self, rays: u32) -> u32 {
        self.spill_pool.unwrap_or((rays / 4).max(4096))
    }

    /// Whether a trace in several launches keeps two in flight, reading
    /// one back (and handing it on) while the next runs. On by default
    /// on GPUs; off on CPU devices, where the device's threads are the
    /// host's cores and the overlap only shares them out (m35 1024x1024 in
    /// 31 overlapped launches 0.34-0.38 s, in 16 one at a time 0.32-0.35
    /// s). The same launches and hits either way.
    pub fn set_overlap(&mut self, on: bool) {
        self.overlap = on;
    }

    /// Bytes of hit-slot and statistics buffers kept after a launch for
    /// the next ones (default [`DEFAULT_BUFFER_REUSE`], 256 MiB; 0: every
    /// launch allocates its own and frees it). A trace in launches, or
    /// calls one after another, then reuse them instead of allocating:
    /// on lavapipe fresh device memory is fresh host memory, each page
    /// faulted in by the kernel's first write. The kept memory stays
    /// allocated until reused, trimmed by this call or the tracer dropped;
    /// [`Tracer::kept_buffer_bytes`] says how much it is.
    pub fn set_buffer_reuse(&self, bytes: u64) {
        self.buffers.set_keep_bytes(bytes);
    }

    /// Bytes of buffers kept for reuse now ([`Tracer::set_buffer_reuse`]).
    pub fn kept_buffer_bytes(&self) -> u64 {
        self.buffers.kept_bytes()
    }

    /// The compute backend's traversal guard: a traversal taking more
    /// steps ends, and [`GpuHits::read`] of its hits fails with
    /// [`Error::Traversal`] instead of a hang or a lost device. `None`
    /// (the default): the most a correct traversal of this BVH can take
    /// ([`crate::bvh::Bvh::max_visits`]); a lower limit only serves to see
    /// the guard work. Applies to the hits made after the call, until the
    /// BVH is built again.
    pub fn set_traversal_step_limit(&mut self, steps: Option<u32>) {
        if let Some(b) = &mut self.own_bvh {
            b.max_steps = steps.unwrap_or(b.max_visits);
        }
    }

    /// What building the acceleration structures cost.
    /// Host ms this tracer has spent creating pipelines so far: the
    /// driver's shader compilation, paid on first use of each
    /// configuration (less where a shader cache holds it).
    pub fn pipeline_ms(&self) -> f64 {
        *self.pipeline_ms.lock().expect("pipeline timer poisoned")
    }

    /// Adds the time since `started` to [`Tracer::pipeline_ms`].
    fn timed_pipeline(&self, started: std::time::Instant) {
        *self.pipeline_ms.lock().expect("pipeline timer poisoned") +=
            started.elapsed().as_secs_f64() * 1e3;
    }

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
