//! Hits returned to the host: CSR (per-ray offsets into one hit array), plus
//! the per-ray statistics the shaders counted.

use crate::query::MaxHits;

/// One hit, in the library's order (t, inst, geom, prim).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Hit {
    pub t: f32,
    /// Triangle index within its geometry, as in the caller's index buffer.
    pub prim: u32,
    /// Geometry index within the instance's mesh (glTF: triangle primitive index).
    pub geom: u32,
    /// The scene's instance index (glTF: node with a mesh, in document order).
    pub inst: u32,
    /// Barycentrics of vertices 1 and 2, when the query asked for them.
    pub bary: [f32; 2],
}

impl Hit {
    /// The library's total order: t, then instance, geometry, primitive.
    pub fn key(&self) -> (f32, u32, u32, u32) {
        (self.t, self.inst, self.geom, self.prim)
    }

    pub fn less(&self, o: &Hit) -> bool {
        let (a, b) = (self.key(), o.key());
        a.0 < b.0 || (a.0 == b.0 && (a.1, a.2, a.3) < (b.1, b.2, b.3))
    }
}

/// Per-ray counters from the shaders and the sort's SIMD counters, and
/// the bits of `RayStats::flags`: generated from src/layout/shared.rs with
/// the shaders' declarations.
pub use crate::layout::{RayStats, SortSimd, RAY_OVERFLOWED, RAY_TIED};

impl SortSimd {
    /// Active lanes / subgroup size over this ray's sort steps, when measured.
    pub fn utilisation(&self) -> Option<f64> {
        (self.groups > 0.0).then(|| self.full as f64 / self.groups as f64)
    }
}

/// The hits of every ray, in CSR form.
#[derive(Debug, Clone, Default)]
pub struct HitList {
    /// `offsets[i]..offsets[i + 1]` are ray i's hits; `len() + 1` entries.
    pub offsets: Vec<u64>,
    pub hits: Vec<Hit>,
    pub stats: Vec<RayStats>,
    /// Slots per ray the trace had.
    pub capacity: u32,
    pub max_hits: Option<MaxHits>,
}

impl HitList {
    /// Number of rays.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Ray i's hits, in ray order (unless traced unsorted).
    pub fn ray(&self, i: usize) -> &[Hit] {
        &self.hits[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }

    /// Whether ray i had more crossings than its capacity in an all-hit trace.
    pub fn overflowed(&self, i: usize) -> bool {
        self.max_hits == Some(MaxHits::All)
            && (self.stats[i].found > self.capacity || self.stats[i].flags & RAY_OVERFLOWED != 0)
    }

    pub fn overflowed_rays(&self) -> usize {
        (0..self.len()).filter(|&i| self.overflowed(i)).count()
    }

    /// The rays at `indices`, in that order (reference checks on a sample).
    pub fn select(&self, indices: &[usize]) -> Self {
        let mut offsets = Vec::with_capacity(indices.len() + 1);
        offsets.push(0u64);
        let mut hits = Vec::new();
        let mut stats = Vec::with_capacity(indices.len());
        for &i in indices {
            hits.extend_from_slice(self.ray(i));
            offsets.push(hits.len() as u64);
            stats.push(self.stats[i]);
        }
        Self {
            offsets,
            hits,
            stats,
            capacity: self.capacity,
            max_hits: self.max_hits,
        }
    }

    /// Appends the rays of `other` (a later tile of the same trace).
    pub fn append(&mut self, other: HitList) {
        let base = self.hits.len() as u64;
        self.offsets
            .extend(other.offsets.iter().skip(1).map(|o| o + base));
        self.hits.extend(other.hits);
        self.stats.extend(other.stats);
    }

    /// Builds a list from per-ray hit vectors (tests and tools).
    pub fn from_rays(rays: Vec<Vec<Hit>>, capacity: u32, max_hits: Option<MaxHits>) -> Self {
        let mut offsets = vec![0u64];
        let mut hits = Vec::new();
        let mut stats = Vec::new();
        for r in rays {
            stats.push(RayStats {
                count: r.len() as u32,
                found: r.len() as u32,
                swaps: 0,
                candidates: r.len() as u32,
                flags: 0,
                passes: 1,
                committed: f32::INFINITY,
                simd: SortSimd::default(),
            });
            hits.extend(r);
            offsets.push(hits.len() as u64);
        }
        Self {
            offsets,
            hits,
            stats,
            capacity,
            max_hits,
        }
    }
}
