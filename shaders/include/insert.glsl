// insert.glsl: recording one candidate hit into a ray's slots, used by the
// any-hit shader. Paper section 2.2: progressive insertion sort keeps the
// slots sorted as hits arrive; unsorted gathering appends and leaves the
// order to the post pass. Both keep the `capacity` closest crossings
// (replacing the farthest when full) and merge edge/vertex duplicates.
// Shared by the any-hit shader and the ray-query loop: one body, two entry
// points. insert_hit returns true when the candidate is now the farthest
// entry of a full buffer, i.e. the N-th hit, which culling accepts.

vec3 to_world(InstanceEntry ie, vec3 p) {
    return vec3(dot(ie.rows[0].xyz, p) + ie.rows[0].w, dot(ie.rows[1].xyz, p) + ie.rows[1].w,
                dot(ie.rows[2].xyz, p) + ie.rows[2].w);
}
vec3 world_vertex(InstanceEntry ie, GeometryEntry ge, uint v) {
    return to_world(ie, Vec3Ref(ge.vertices + 12ul * uint64_t(v)).v);
}
float max_abs(vec3 p) { return max(max(abs(p.x), abs(p.y)), abs(p.z)); }

// Distance from the line through o along the unit vector dn to the segment
// [p, q] (p == q: to the point).
float line_segment_distance(vec3 o, vec3 dn, vec3 p, vec3 q) {
    vec3 w = p - o, u = q - p;
    vec3 wp = w - dot(w, dn) * dn, up = u - dot(u, dn) * dn;
    float uu = dot(up, up);
    float s = uu > 0.0 ? clamp(-dot(wp, up) / uu, 0.0, 1.0) : 0.0;
    return length(wp + s * up);
}

// Whether two reports are one crossing of one surface (README, "Hit
// semantics"). The driver may report every triangle at a shared edge or
// vertex (VULKAN-NOTES.md); those reports are one crossing when
//  - their triangles are of one instance and geometry and share a vertex
//    (vertices are welded on load), and |dt| <= merge_eps;
//  - they face the ray the same way (sign of d.n): an entry and an exit
//    are two crossings even at one point (a silhouette touch, a fold, the
//    two faces of a thin wall that share a corner);
//  - the ray passes through the feature they share, the vertex or edge,
//    within merge_eps |d| (+ 2^-20 of the coordinates' magnitude for f32
//    rounding): reports far from it are separate crossings however close
//    their t.
// Triangles with all three vertices shared are one triangle twice.
// `e` may be a stored hit (key only); `h` is a candidate (ids known): e is
// in h's instance and geometry when its key falls in that geometry's range.
bool same_crossing(uint ray, Hit e, Hit h) {
    if ((pc.flags & FLAG_MERGE) == 0u || abs(e.t - h.t) > pc.merge_eps) return false;
    uint ep = e.key - (h.key - h.prim);  // e's primitive, if in h's geometry
    if (ep >= geometry_triangles(h.inst, h.geom)) return false;
    InstanceEntry ie = instance_entry(h.inst);
    GeometryEntry ge = GeometryEntryRef(pc.geoms + GEOMETRY_ENTRY_SIZE * uint64_t(ie.first_geometry + h.geom)).v;
    uvec3 a = TriRef(ge.indices + 12ul * uint64_t(ep)).v;
    uvec3 b = TriRef(ge.indices + 12ul * uint64_t(h.prim)).v;
    // a's corners that b has too.
    bvec3 both = bvec3(any(equal(b, a.xxx)), any(equal(b, a.yyy)), any(equal(b, a.zzz)));
    if (!any(both)) return false;
    vec3 a0 = world_vertex(ie, ge, a.x), a1 = world_vertex(ie, ge, a.y), a2 = world_vertex(ie, ge, a.z);
    vec3 b0 = world_vertex(ie, ge, b.x), b1 = world_vertex(ie, ge, b.y), b2 = world_vertex(ie, ge, b.z);
    Ray r = load_ray(ray);
    float fa = dot(r.dir, cross(a1 - a0, a2 - a0));
    float fb = dot(r.dir, cross(b1 - b0, b2 - b0));
    if (fa == 0.0 || fb == 0.0 || (fa < 0.0) != (fb < 0.0)) return false;
    if (all(both)) return true;
    // The shared feature: from a's first shared corner to its last.
    vec3 p = both.x ? a0 : (both.y ? a1 : a2);
    vec3 q = both.z ? a2 : (both.y ? a1 : a0);
    float dl = length(r.dir);
    float dist = line_segment_distance(r.origin, r.dir / dl, p, q);
    float mag = max(max_abs(r.origin), max(max_abs(p), max_abs(q)));
    return dist <= pc.merge_eps * dl + mag * 9.5367431640625e-7;
}

// The same triangle reported twice (FLAG_REPEATS): the same t and key.
bool same_report(Hit e, Hit h) { return e.t == h.t && e.key == h.key; }

// The probe re-reports candidates the first pass already stored.
bool is_repeat(uint64_t base, GatherState g, Hit h) {
#ifdef MODE_PROBE
    for (uint i = 0u; i < g.count; i++) {
        Hit e = load_hit(base + uint64_t(i));
        if (e.key == h.key) return true;
    }
#endif
    return false;
}

#ifdef SORT_PROGRESSIVE
// g's farthest stored hit, loaded from the slots.
void keep_farthest(uint ray, inout GatherState g) {
    g.last_t = -1.0 / 0.0;
    if (g.count > 0u) {
        Hit e = load_hit(slot_of(ray, g.count - 1u));
        g.last_t = e.t;
        g.last_key = e.key;
    }
}

// Insertion sort (paper's progressive variant); state in g, g.last_t kept.
// The entries met by the search for the insertion position (the one just
// before it, `below`, and just after, `above`) are kept for the repeat and
// merge checks, and the farthest t is known without a load unless a full
// buffer drops its last entry or a merge moves entries (on lavapipe each
// load is a loop over the lanes).
bool insert_hit_anywhere(uint ray, inout GatherState g, Hit h) {
    uint64_t base = slot_of(ray, 0u);
    uint cap = ray_capacity(ray);
    if (is_repeat(base, g, h)) return false;
    if (cap == 0u) { g.found++; return false; }
    // Insertion position: after every entry not greater than h.
    uint j = g.count;
    Hit below, above;
    while (j > 0u) {
        Hit e = load_hit(base + uint64_t(j - 1u));
        if (!hit_less(h, e)) {
            below = e;
            break;
        }
        above = e;
        SORT_STEP(g.simd);
        j--;
    }
    // A triangle met again in another leaf (spatial splits) has the same t
    // and key as its first report, which then sits just before j.
    if ((pc.flags & FLAG_REPEATS) != 0u && j > 0u && same_report(below, h)) return false;
    bool moved = false;  // entries moved by a merge: reload the farthest t
    // A duplicate of an existing crossing lies within merge_eps in t, so it
    // is next to j in the sorted slots.
    if ((pc.flags & FLAG_MERGE) != 0u) {
        // Down from j - 1, then up from j, to the first entry past
        // merge_eps each way: one loop, so one copy of same_crossing (each
        // call is inlined, and a kernel twice its size spills more).
        int m = -1;
        int i = int(j) - 1;
        bool down = true;
        while (true) {
            if (down && i < 0) {
                down = false;
                i = int(j);
            }
            if (!down && uint(i) >= g.count) break;
            Hit e;
            if (down && uint(i) + 1u == j) e = below;
            else if (!down && uint(i) == j) e = above;
            else e = load_hit(base + uint64_t(i));
            if (down ? e.t < h.t - pc.merge_eps : e.t > h.t + pc.merge_eps) {
                if (!down) break;
                down = false;
                i = int(j);
                continue;
            }
            if (same_crossing(ray, e, h)) {
                m = i;
                break;
            }
            i += down ? -1 : 1;
        }
        if (m >= 0) {
            // Keep the lowest primitive id's record; order-independent.
            if (load_hit(base + uint64_t(m)).key <= h.key) return false;
            for (uint i = uint(m); i + 1u < g.count; i++) store_hit(base + uint64_t(i), load_hit(base + uint64_t(i + 1u)));
            g.count--;
            g.found--;
            moved = true;
            j = g.count;
            while (j > 0u && hit_less(h, load_hit(base + uint64_t(j - 1u)))) { SORT_STEP(g.simd); j--; }
        }
    }
    g.found++;
    // Farther than the N-th of a full buffer: the slots as they were (a
    // merge leaves one free, so j < cap after it).
    if (j >= cap) return false;
    uint last = min(g.count, cap - 1u);
    for (uint i = last; i > j; i--) {
        SORT_STEP(g.simd);
        store_hit(base + uint64_t(i), load_hit(base + uint64_t(i - 1u)));
        g.swaps++;
    }
    SORT_STEP(g.simd);  // the insertion itself: hits in order still sort
    store_hit(base + uint64_t(j), h);
    // The farthest stored hit: h where it went last; else the old farthest
    // moved up one slot, unless the buffer was full (dropped) or a merge
    // moved entries.
    bool full = g.count == cap;
    g.count = min(g.count + 1u, cap);
    if (j + 1u == g.count) {
        g.last_t = h.t;
        g.last_key = h.key;
    } else if (full || moved) {
        keep_farthest(ray, g);
    }
    return g.count == cap && j == cap - 1u;
}

// insert_hit_anywhere, with no load where h lies past the farthest stored
// hit by more than merge_eps (the common case: traversal meets crossings
// roughly near to far): it can be no repeat and merge with nothing, and it
// goes last. The same slots and statistics as the general path, which
// would find just that after loading the last slot three times (on
// lavapipe a load is a loop over the lanes). Packets, all hits, 512x512:
// shells 210 -> 186 ms, soup 365 -> 330, m35 63 -> 58 (44 with no
// insertion at all).
bool insert_hit(uint ray, inout GatherState g, Hit h) {
    // The farthest stored hit reported again (a triangle split over two
    // leaves): what the general path finds after loading that slot.
    // 35k of m35's 369k candidates at 512x512.
    if ((pc.flags & FLAG_REPEATS) != 0u && g.count > 0u && h.t == g.last_t && h.key == g.last_key) return false;
#ifndef MODE_PROBE
    if (g.count == 0u || g.last_t < h.t - pc.merge_eps) {
        uint cap = ray_capacity(ray);
        g.found++;
        if (g.count >= cap) return false;  // farther than the N-th of a full buffer
        SORT_STEP(g.simd);  // the insertion itself, as insert_hit_anywhere counts it
        store_hit(slot_of(ray, g.count), h);
        g.count++;
        g.last_t = h.t;
        g.last_key = h.key;
        return g.count == cap;
    }
#endif
    return insert_hit_anywhere(ray, g, h);
}

// t of the farthest stored hit (slots are sorted).
float farthest_t(uint ray, uint count) { return load_t(slot_of(ray, count - 1u)); }
#elif defined(SORT_HOST)
// Host sorting: every candidate appended as it arrives, with no search,
// merge check or shift (on a CPU device each is a loop over the lanes, and
// a packet's lanes run the general path whenever one of them needs it);
// the readback sorts each ray's candidates, drops repeats and merges
// duplicate crossings by the rules above (src/tracer/host_sort.rs). Only
// the farthest stored candidate's repeat is dropped here, as it needs no
// load. A full buffer keeps its `capacity` closest candidates (the
// farthest replaced when one arrives nearer: a scan, on overflowed rays
// only). `found` counts candidates, so the capacity sample and the second
// trace of overflowed rays size their slots for them.
//
// Where the launch has a spill pool (the tracer's every-hit traces, whose
// overflowed rays are traced again), a candidate past its ray's slots goes
// there instead (`count` then counts both); once one finds the pool full
// the ray keeps what it has and overflows (found > count), to be traced
// again with room for all of its candidates.
#ifdef OWN_BVH
layout(buffer_reference, scalar, buffer_reference_align = 8) buffer SpillStatusRef { BvhStatus v; };
bool spill_hit(uint ray, Hit h) {
    SpillStatusRef s = SpillStatusRef(pc.bvh_status);
    uint entries = s.v.spill_entries;
    if (entries == 0u) return false;
#ifdef BVH_WIDE
    // Every lane of the subgroup holds the same ray and candidate (bvh.glsl's
    // wide traversal): one entry, claimed and written by lane 0.
    bool writer = gl_SubgroupInvocationID == 0u;
    uint at = 0u;
    if (writer) at = atomicAdd(s.v.spilled, 1u);
    at = subgroupBroadcast(at, 0u);
#else
    bool writer = true;
    uint at = atomicAdd(s.v.spilled, 1u);
#endif
    if (at >= entries) return false;
    if (writer) {
        uint64_t a = s.v.spill + (uint64_t(SPILL_HEADER_SIZE) + HIT_SIZE) * uint64_t(at);
        HitWordRef(a).v = packUint2x32(uvec2(ray, 0u));
        store_record_at(a + uint64_t(SPILL_HEADER_SIZE), record_of(h));
    }
    return true;
}
#else
bool spill_hit(uint ray, Hit h) { return false; }
#endif
bool insert_hit(uint ray, inout GatherState g, Hit h) {
    if ((pc.flags & FLAG_REPEATS) != 0u && g.count > 0u && h.t == g.last_t && h.key == g.last_key) return false;
    uint cap = ray_capacity(ray);
    g.found++;
    g.last_t = h.t;
    g.last_key = h.key;
    if (g.count < cap) {
        store_hit(slot_of(ray, g.count), h);
        g.count++;
        return false;
    }
    if (cap == 0u) return false;
    // Every hit: past the slots to the spill pool, while none was lost.
    if ((pc.flags & FLAG_ALL_HITS) != 0u && pc.bvh_status != 0ul) {
        if (g.count + 1u == g.found && spill_hit(ray, h)) g.count++;
        if (g.count > cap) return false;
    }
    uint64_t base = slot_of(ray, 0u);
    uint far = 0u;
    Hit fh = load_hit(base);
    for (uint i = 1u; i < g.count; i++) {
        Hit e = load_hit(base + uint64_t(i));
        if (hit_less(fh, e)) { far = i; fh = e; }
    }
    if (hit_less(h, fh)) store_hit(base + uint64_t(far), h);
    return false;
}
#else
// Index of the farthest of the first `count` slots.
uint farthest_slot(uint64_t base, uint count, out Hit fh) {
    uint far = 0u;
    fh = load_hit(base);
    for (uint i = 1u; i < count; i++) {
        Hit e = load_hit(base + uint64_t(i));
        if (hit_less(fh, e)) { far = i; fh = e; }
    }
    return far;
}

float farthest_t(uint ray, uint count) {
    Hit fh;
    farthest_slot(slot_of(ray, 0u), count, fh);
    return fh.t;
}

// Unsorted gathering: append; when full, replace the farthest if closer.
bool insert_hit(uint ray, inout GatherState g, Hit h) {
    uint64_t base = slot_of(ray, 0u);
    uint cap = ray_capacity(ray);
    if (is_repeat(base, g, h)) return false;
    if ((pc.flags & (FLAG_MERGE | FLAG_REPEATS)) != 0u) {
        for (uint i = 0u; i < g.count; i++) {
            float t = load_t(base + uint64_t(i));
            if (t != h.t && abs(t - h.t) > pc.merge_eps) continue;
            Hit e = load_hit(base + uint64_t(i));
            if (same_report(e, h)) return false;
            if (same_crossing(ray, e, h)) {
                if (h.key < e.key) store_hit(base + uint64_t(i), h);
                return false;
            }
        }
    }
    g.found++;
    Hit fh;
    if (cap == 0u) return false;
    if (g.count < cap) {
        store_hit(base + uint64_t(g.count), h);
        g.count++;
        if (g.count < cap) return false;
    } else {
        uint far = farthest_slot(base, g.count, fh);
        if (!hit_less(h, fh)) return false;
        store_hit(base + uint64_t(far), h);
    }
#ifdef MODE_CULL
    // Full now: is h the farthest? Only culling needs to know.
    farthest_slot(base, g.count, fh);
    return fh.t == h.t && fh.key == h.key;
#else
    return false;
#endif
}
#endif

// Per ray, before traversal.
GatherState gather_begin() { return GatherState(0u, 0u, 0u, 0u, 1.0 / 0.0, NO_SIMD, -1.0 / 0.0, 0u); }

// One triangle candidate; true when it should be accepted (culling).
bool on_candidate(uint ray, inout GatherState g, Hit h) {
    g.candidates++;
    bool nth = insert_hit(ray, g, h);
#ifdef MODE_CULL
    if (nth) {
        g.committed = h.t;
        return true;
    }
#endif
    return false;
}

// How far from the committed t culling may have lost a hit: merging reaches
// merge_eps, and the driver's f32 box tests may cull a triangle a few ulps
// inside tmax; merge_eps (scene scale x 2^-17) covers both.
float tie_slack(float t) { return max(pc.merge_eps, 4.0 * abs(t) * 1.1920929e-7); }

// Per ray, after traversal: statistics, and whether culling through the
// driver may have dropped a candidate tied with the N-th hit (see
// RAY_TIED; the own BVH's culling reports them all, gather.comp).
void gather_end(uint ray, GatherState g) {
    uint flags = 0u;
    uint cap = ray_capacity(ray);
#ifdef SORT_HOST
    // Every candidate is kept (in the slots or the spill pool) but those
    // past a full buffer or pool.
    uint kept = g.count;
#else
    uint kept = cap;
#endif
    if ((pc.flags & FLAG_ALL_HITS) != 0u && g.found > kept) flags |= RAY_OVERFLOWED;
#if defined(MODE_CULL) && !defined(OWN_BVH)
    if (g.count == cap && !isinf(g.committed)) {
        if (g.committed - farthest_t(ray, g.count) <= tie_slack(g.committed)) flags |= RAY_TIED;
    }
#else
    // Three words, not the record's ten: each store is a loop over the
    // lanes on a CPU device (m35 512x512, all hits, one launch of 32 slots
    // a ray: 68.9 -> 58.8 ms of GPU, `trace --timings`). The tie
    // probe above reads the full record, so culling through the driver
    // always stores it.
    if ((pc.flags & FLAG_COUNTS_ONLY) != 0u) {
#if RAY_STATS_FOUND_WORD != RAY_STATS_COUNT_WORD + 1 || RAY_STATS_COUNT_WORD % 2 != 0
#error "gather_end: RayStats' count and found must share a 64-bit word"
#endif
        uint64_t at = pc.stats + RAY_STATS_SIZE * uint64_t(ray);
        HitWordRef(at + 4ul * RAY_STATS_COUNT_WORD).v = packUint2x32(uvec2(g.count, g.found));
        StatsRef(at).v.flags = flags;
        return;
    }
#endif
    store_stats(ray, RayStats(g.count, g.found, g.swaps, g.candidates, flags, 1u, g.committed, g.simd));
}

// The tie probe (MODE_PROBE): false when the ray needs none; else the
// state culling left and the interval to trace, the committed t - slack to
// + 2 slack (merges may chain once past the N-th).
bool probe_begin(uint ray, Ray r, out GatherState g, out float lo, out float hi) {
    RayStats s = load_stats(ray);
    g = GatherState(s.count, s.found, s.swaps, s.candidates, s.committed, s.simd, -1.0 / 0.0, 0u);
#ifdef SORT_PROGRESSIVE
    keep_farthest(ray, g);
#endif
    if ((s.flags & RAY_TIED) == 0u) return false;
    float t = s.committed;
    lo = max(r.tmin, t - tie_slack(t));
    hi = min(r.tmax, t + 2.0 * tie_slack(t));
    return true;
}

void probe_end(uint ray, GatherState g) {
    RayStats s = load_stats(ray);
    store_stats(ray, RayStats(g.count, g.found, g.swaps, g.candidates, s.flags, s.passes + 1u, s.committed, g.simd));
}
