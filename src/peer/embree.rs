//! Embree 3 (robust, watertight mode) as a peer: every triangle a ray
//! meets, through an intersection filter that records and rejects each
//! candidate (`embree_shim.c`). Embree does not merge reports at shared
//! edges: it is the engine the field trusts, compared here per ray by hit
//! count, with the differences classified (`compare_counts`).
//!
//! The scene is flattened: one Embree geometry per (instance, geometry),
//! its vertices placed in world space in f64 and rounded to f32.
//!
//! It is also the speed peer of `bench --peer embree`: [`Embree::time`]
//! traces a ray set through `rtcIntersect1M` in blocks on a thread pool,
//! for Embree's first hit, all hits (unsorted, as a filter sees them) and
//! the N closest with culling ([`PeerQuery`]).

pub use super::PeerQuery;
use crate::error::{Error, Result};
use crate::hits::{Hit, HitList};
use crate::rays::Rays;
use crate::reference::{compare_ray, CompareOptions, Crossing, ParityOracle};
use crate::scene::Scene;
use glam::DVec3;
use std::ffi::CStr;
use std::os::raw::{c_char, c_uint};

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct RawHit {
    t: f32,
    geom: c_uint,
    prim: c_uint,
}

#[repr(C)]
struct RawEmbree {
    _private: [u8; 0],
}

extern "C" {
    fn mh_embree_new() -> *mut RawEmbree;
    fn mh_embree_error(e: *const RawEmbree) -> *const c_char;
    fn mh_embree_add_mesh(
        e: *mut RawEmbree,
        vertices: *const f32,
        nv: usize,
        indices: *const c_uint,
        nt: usize,
    ) -> c_uint;
    fn mh_embree_commit(e: *mut RawEmbree);
    fn mh_embree_trace_block(
        e: *const RawEmbree,
        mode: i32,
        keep: c_uint,
        rays: *const f32,
        n: usize,
        out: *mut RawHit,
        cap: usize,
        counts: *mut c_uint,
    );
    fn mh_embree_free(e: *mut RawEmbree);
}

impl PeerQuery {
    fn mode(self) -> (i32, c_uint) {
        match self {
            Self::FirstHit => (0, 1),
            Self::AllHits => (1, 0),
            Self::Closest(n) => (2, n.max(1)),
        }
    }
}

/// Rays per `rtcIntersect1M` call (the shim's limit).
const BLOCK: usize = 256;

/// Hits one ray may record in a timed all-hits block; a ray with more
/// still traverses in full (its count goes on), only its records past
/// this are dropped.
const TIMED_CAP: usize = 256;

/// Embree's wall-clock times for one ray set and query.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PeerTiming {
    /// Each timed repetition, ms, in order.
    pub frames_ms: Vec<f64>,
    pub threads: usize,
    /// Hits reported (all hits: every candidate Embree gave the filter).
    pub hits: u64,
}

/// A scene committed to an Embree device.
pub struct Embree {
    raw: *mut RawEmbree,
    /// Per Embree geometry id: (instance, geometry).
    ids: Vec<(u32, u32)>,
}

// SAFETY: a committed Embree scene may be traversed from any number of
// threads at once (Embree 3 API: rtcIntersect1 is thread safe); nothing
// mutates it after `new`.
unsafe impl Send for Embree {}
unsafe impl Sync for Embree {}

impl Embree {
    /// Builds the scene in Embree (robust mode, medium build quality).
    pub fn new(scene: &Scene) -> Result<Self> {
        // SAFETY: no arguments; the result is checked and freed in Drop.
        let raw = unsafe { mh_embree_new() };
        if raw.is_null() {
            return Err(Error::Scene("Embree: out of memory".into()));
        }
        let mut e = Self {
            raw,
            ids: Vec::new(),
        };
        e.check("creating the device")?;
        for (ii, inst) in scene.instances.iter().enumerate() {
            for (gi, g) in scene.meshes[inst.mesh].geometries.iter().enumerate() {
                if g.triangles.is_empty() {
                    continue;
                }
                let world: Vec<f32> = g
                    .positions
                    .iter()
                    .flat_map(|p| {
                        let w = inst
                            .transform
                            .transform_point3(DVec3::from(p.map(f64::from)));
                        [w.x as f32, w.y as f32, w.z as f32]
                    })
                    .collect();
                let indices: Vec<c_uint> = g.triangles.iter().flatten().copied().collect();
                // SAFETY: both slices are alive for the call and hold
                // 3 x positions and 3 x triangles elements; Embree copies them.
                let id = unsafe {
                    mh_embree_add_mesh(
                        e.raw,
                        world.as_ptr(),
                        g.positions.len(),
                        indices.as_ptr(),
                        g.triangles.len(),
                    )
                };
                e.check("adding a mesh")?;
                let id = id as usize;
                if id >= e.ids.len() {
                    e.ids.resize(id + 1, (u32::MAX, u32::MAX));
                }
                e.ids[id] = (ii as u32, gi as u32);
            }
        }
        // SAFETY: a valid device and scene.
        unsafe { mh_embree_commit(e.raw) };
        e.check("building the scene")?;
        Ok(e)
    }

    fn check(&self, what: &str) -> Result<()> {
        // SAFETY: `raw` is valid; the string lives as long as it.
        let msg = unsafe { mh_embree_error(self.raw) };
        if msg.is_null() {
            return Ok(());
        }
        // SAFETY: a NUL-terminated string owned by the shim.
        let text = unsafe { CStr::from_ptr(msg) }.to_string_lossy();
        Err(Error::Scene(format!("Embree, {what}: {text}")))
    }

    /// Every hit of every ray (caller's ids, sorted in the library's order),
    /// on all cores; a triangle Embree reports twice for one ray counts once.
    pub fn trace(&self, rays: &Rays) -> HitList {
        self.trace_query(rays, PeerQuery::AllHits)
    }
}

impl Embree {
    /// One block through the shim: `out` and `counts` sized for it.
    fn block(
        &self,
        q: PeerQuery,
        rays: &[crate::rays::Ray],
        cap: usize,
        out: &mut [RawHit],
        counts: &mut [c_uint],
    ) {
        assert!(rays.len() <= BLOCK && out.len() >= rays.len() * cap && counts.len() >= rays.len());
        let (mode, keep) = q.mode();
        // SAFETY: `raw` is committed; `Ray` is 8 packed f32 (origin, tmin,
        // dir, tmax: the shim's layout), `out` holds rays x cap hits and
        // `counts` one per ray (asserted above).
        unsafe {
            mh_embree_trace_block(
                self.raw,
                mode,
                keep,
                rays.as_ptr().cast::<f32>(),
                rays.len(),
                out.as_mut_ptr(),
                cap,
                counts.as_mut_ptr(),
            )
        }
    }

    /// The hits of `q` per ray (caller's ids, in the library's order; a
    /// triangle reported twice counts once), on all cores. All hits are
    /// gathered without a cap: a block whose rays had more than its buffer
    /// held is traced again with room for them.
    pub fn trace_query(&self, rays: &Rays, q: PeerQuery) -> HitList {
        use rayon::prelude::*;
        let (first_cap, max_hits) = match q {
            PeerQuery::FirstHit => (1, crate::MaxHits::N(1)),
            PeerQuery::Closest(n) => (n.max(1) as usize, crate::MaxHits::N(n)),
            PeerQuery::AllHits => (64, crate::MaxHits::All),
        };
        let per_ray: Vec<Vec<Hit>> = rays
            .rays
            .par_chunks(BLOCK)
            .flat_map_iter(|block| {
                let mut cap = first_cap;
                let (out, counts) = loop {
                    let mut out = vec![RawHit::default(); block.len() * cap];
                    let mut counts = vec![0; block.len()];
                    self.block(q, block, cap, &mut out, &mut counts);
                    let most = counts.iter().map(|&c| c as usize).max().unwrap_or(0);
                    if q != PeerQuery::AllHits || most <= cap {
                        break (out, counts);
                    }
                    cap = most;
                };
                (0..block.len())
                    .map(|i| {
                        let n = (counts[i] as usize).min(cap);
                        let mut hits: Vec<Hit> = out[i * cap..i * cap + n]
                            .iter()
                            .map(|h| self.hit(h))
                            .collect();
                        hits.sort_by(|a, b| a.key().partial_cmp(&b.key()).expect("finite t"));
                        hits.dedup_by(|a, b| (a.inst, a.geom, a.prim) == (b.inst, b.geom, b.prim));
                        hits
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        let capacity = if q == PeerQuery::AllHits {
            u32::MAX
        } else {
            first_cap as u32
        };
        HitList::from_rays(per_ray, capacity, Some(max_hits))
    }

    fn hit(&self, h: &RawHit) -> Hit {
        let (inst, geom) = self.ids[h.geom as usize];
        Hit {
            t: h.t,
            prim: h.prim,
            geom,
            inst,
            bary: [0.0; 2],
        }
    }

    /// Embree's time for `q` on `rays`: blocks of 256 rays through
    /// `rtcIntersect1M` on a pool of `threads`, each thread recording into
    /// its own block buffer (all hits: up to 256 per ray). `warmup`
    /// untimed runs, then `frames` timed ones.
    pub fn time(
        &self,
        rays: &Rays,
        q: PeerQuery,
        threads: usize,
        warmup: u32,
        frames: u32,
    ) -> Result<PeerTiming> {
        use rayon::prelude::*;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| Error::Scene(format!("Embree timing: thread pool: {e}")))?;
        let cap = match q {
            PeerQuery::FirstHit => 1,
            PeerQuery::AllHits => TIMED_CAP,
            PeerQuery::Closest(n) => n.max(1) as usize,
        };
        let run = || -> u64 {
            pool.install(|| {
                rays.rays
                    .par_chunks(BLOCK)
                    .map_init(
                        || (vec![RawHit::default(); BLOCK * cap], vec![0; BLOCK]),
                        |(out, counts), block| {
                            self.block(q, block, cap, out, counts);
                            counts[..block.len()]
                                .iter()
                                .map(|&c| u64::from(c))
                                .sum::<u64>()
                        },
                    )
                    .sum()
            })
        };
        for _ in 0..warmup {
            run();
        }
        let mut ms = Vec::new();
        let mut hits = 0;
        for _ in 0..frames.max(1) {
            let t = std::time::Instant::now();
            hits = run();
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(PeerTiming {
            frames_ms: ms,
            threads: pool.current_num_threads(),
            hits,
        })
    }
}

impl Drop for Embree {
    fn drop(&mut self) {
        // SAFETY: created by mh_embree_new, freed once.
        unsafe { mh_embree_free(self.raw) };
    }
}

/// Per-ray hit counts of multihit and Embree, and why they differ: each
/// ray whose counts differ is put in one class, by parity on closed shells
/// and by each side's hits against the reference (merging on, so a second
/// report of one crossing is an extra hit).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CountComparison {
    pub rays: usize,
    /// Rays multihit's buffer could not hold (not compared).
    pub overflowed: usize,
    /// Rays with the same number of hits.
    pub equal: usize,
    /// Embree missed a crossing the reference requires, or broke parity
    /// with fewer hits than multihit.
    pub embree_crack: usize,
    /// Embree reported a crossing twice (both triangles at a shared edge
    /// or vertex) or one the reference does not have, or broke parity
    /// with more hits.
    pub embree_double: usize,
    /// Both sides agree with the reference and keep parity: they decided
    /// a crossing f32 may decide either way (near an edge, a touch)
    /// differently.
    pub f32_uncertain: usize,
    /// multihit differs from the reference or breaks parity where it is
    /// certain: an error.
    pub multihit_errors: usize,
    /// Up to 8 rays of each class.
    pub crack_rays: Vec<usize>,
    pub double_rays: Vec<usize>,
    pub uncertain_rays: Vec<usize>,
    pub error_rays: Vec<usize>,
}

impl CountComparison {
    /// Every difference explained, and none of them multihit's.
    pub fn ok(&self) -> bool {
        self.multihit_errors == 0
    }
}

/// Compares per-ray hit counts: `ours` (merged, all hits, sorted) with
/// Embree's.
pub fn compare_counts(
    rays: &Rays,
    ours: &HitList,
    embree: &HitList,
    oracle: &ParityOracle,
    reference: &[Vec<Crossing>],
) -> CountComparison {
    let opts = CompareOptions {
        merge: true,
        sorted: true,
    };
    let mut c = CountComparison {
        rays: rays.len(),
        ..Default::default()
    };
    let none = Vec::new();
    for i in 0..rays.len() {
        if ours.overflowed(i) {
            c.overflowed += 1;
            continue;
        }
        let (a, b) = (ours.ray(i), embree.ray(i));
        if a.len() == b.len() {
            c.equal += 1;
            continue;
        }
        let r = &rays.rays[i];
        let refs = reference.get(i).unwrap_or(&none);
        let (pa, pb) = (
            oracle.check_ray(r, a, true, Some(refs)),
            oracle.check_ray(r, b, true, Some(refs)),
        );
        let (da, db) = (
            compare_ray(a, refs, false, opts),
            compare_ray(b, refs, false, opts),
        );
        let (count, list) = if pa.failed || !da.exact() {
            (&mut c.multihit_errors, &mut c.error_rays)
        } else if pb.failed || !db.exact() {
            if b.len() < a.len() {
                (&mut c.embree_crack, &mut c.crack_rays)
            } else {
                (&mut c.embree_double, &mut c.double_rays)
            }
        } else {
            (&mut c.f32_uncertain, &mut c.uncertain_rays)
        };
        *count += 1;
        if list.len() < 8 {
            list.push(i);
        }
    }
    c
}
