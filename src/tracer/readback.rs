//! Hits back to the host: the slots (AoS or SoA) into CSR, each record's
//! key decoded into the caller's ids.

use super::*;

impl GpuHits {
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
        let offsets: Option<Vec<u32>> = match &self.csr {
            Some(b) => Some(b.offsets.read_with(
                0,
                4 * (self.ray_count as u64 + 1),
                bytemuck::pod_collect_to_vec,
            )?),
            None => None,
        };
        self.stats.read_with(0, stats_bytes, |stats| {
            self.hits.read_with(0, self.hit_bytes, |raw| {
                unpack_hits(
                    raw,
                    stats,
                    &self.query,
                    self.capacity,
                    self.slots,
                    offsets.as_deref(),
                    &self.keys,
                )
            })
        })?
    }
}

/// Reads the hit slots (AoS or SoA) into CSR, decoding each record's key
/// into the caller's ids; `csr`: each ray's first slot and slot count in an
/// exact-size buffer, else `cap` slots per ray.
fn unpack_hits(
    raw: &[u8],
    stats_raw: &[u8],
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
    let room = |ray: usize| match csr {
        Some(o) => (o[ray] as u64, o[ray + 1] - o[ray]),
        None => (ray as u64 * cap as u64, cap),
    };
    // Each ray's hits into its own slice of `out`, in slot order.
    let decode_ray = |ray: usize, out: &mut [Hit]| {
        let (first, _) = room(ray);
        for (k, hit) in out.iter_mut().enumerate() {
            let slot = first + k as u64;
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
                // One array per field, in src/layout/record.rs order.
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
            *hit = Hit {
                t,
                prim,
                geom,
                inst,
                bary,
            };
        }
    };
    const STATS: usize = std::mem::size_of::<RayStats>();
    let n_rays = stats_raw.len() / STATS;
    let mut offsets = Vec::with_capacity(n_rays + 1);
    offsets.push(0u64);
    for ray in 0..n_rays {
        // RayStats::count is its first field.
        let count: u32 = bytemuck::pod_read_unaligned(&stats_raw[ray * STATS..ray * STATS + 4]);
        offsets.push(offsets[ray] + count.min(room(ray).1) as u64);
    }
    // Rays in chunks decoded on all cores, each chunk's hits and
    // statistics straight into its parts of zeroed allocations (fresh
    // pages: no fill pass, no join copy, page faults on both cores).
    use rayon::prelude::*;
    const CHUNK: usize = 1 << 15;
    let mut hits: Vec<Hit> = bytemuck::zeroed_vec(offsets[n_rays] as usize);
    let mut stats: Vec<RayStats> = bytemuck::zeroed_vec(n_rays);
    let mut parts = Vec::with_capacity(n_rays.div_ceil(CHUNK));
    let mut rest = &mut hits[..];
    for (k, ray_stats) in stats.chunks_mut(CHUNK).enumerate() {
        let a = k * CHUNK;
        let b = a + ray_stats.len();
        let (part, tail) = rest.split_at_mut((offsets[b] - offsets[a]) as usize);
        parts.push((a..b, part, ray_stats));
        rest = tail;
    }
    parts.into_par_iter().for_each(|(rays, part, ray_stats)| {
        bytemuck::cast_slice_mut(ray_stats)
            .copy_from_slice(&stats_raw[rays.start * STATS..rays.end * STATS]);
        let base = offsets[rays.start];
        for ray in rays {
            let (a, b) = (offsets[ray] - base, offsets[ray + 1] - base);
            decode_ray(ray, &mut part[a as usize..b as usize]);
        }
    });
    HitList {
        offsets,
        hits,
        stats,
        // Exact-size rays overflow only by the RAY_OVERFLOWED flag.
        capacity: if csr.is_some() { u32::MAX } else { cap },
        max_hits: Some(q.max_hits),
    }
}
