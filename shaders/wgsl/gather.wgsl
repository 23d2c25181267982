// multihit's gather kernel in WGSL: the N closest hits of every ray through
// an inline ray query, for wgpu applications (native, `Features::
// EXPERIMENTAL_RAY_QUERY`) and run by multihit itself as backend `wgsl`
// (naga compiles it to SPIR-V in build.rs). The same algorithm as the GLSL
// gather body (shaders/include/insert.glsl): every triangle candidate is
// recorded and never confirmed (keep-N), or, with MODE = 1, the candidate
// that becomes the N-th of a full buffer is confirmed so tmax shrinks
// (N-closest with node culling), followed by the MODE = 2 tie probe over
// [committed t - eps, committed t + 2 eps] for the rays it flags. Same
// order (t, instance, geometry, primitive), same merging of the driver's
// duplicate reports at shared edges and vertices (same instance and
// geometry, triangles sharing a vertex index, |dt| <= merge_eps, the same
// facing and the ray through the shared vertex or edge; the lowest
// primitive id is kept), same overflow rule (keep the closest `capacity`).
//
// Pipeline-overridable constants (naga `override`, SPIR-V-free at run time:
// multihit fixes them at build time):
//   SOA     hit slots as structure of arrays (t[], key[]) instead of
//           8-byte records (src/layout/record.rs)
//   SORTED  insertion sort as hits arrive (progressive); false: unsorted
//           (append, replace the farthest when full), for a post-pass sort
//   MODE    0 keep-N, 1 cull, 2 tie probe
//
// Bindings (group 0), all storage buffers of 32-bit words unless noted:
//   0  acceleration_structure      the TLAS; instance custom index = the
//                                  scene's instance index
//   1  Params (read)               WgslParams in src/layout/shared.rs
//   2  array<Ray> (read)           32 bytes each: origin, tmin, dir, tmax
//   3  array<u32> (read_write)     hit slots, ray_count * capacity hits
//   4  array<RayStats> (read_write) 40 bytes per ray
//   5  array<u32> (read)           every geometry's triangle indices, 3 per
//                                  triangle, all geometries back to back
//   6  array<vec2<u32>> (read)     per geometry: its first word in 5 and
//                                  its first word in 9
//   7  array<InstanceEntry> (read) per instance: rows of its object-to-world
//                                  transform, its mesh's first entry in 6
//   8  array<u32> (read)           the id table (caller_ids in multihit.glsl)
//   9  array<f32> (read)           every geometry's vertices (mesh space), 3
//                                  floats each, all geometries back to back
// Workgroups are 8x8 tiles of a launch grid `launch_width` rays wide.

enable wgpu_ray_query;

override SOA: bool = false;
override SORTED: bool = true;
override MODE: u32 = 0u;

// Params, Ray, SortSimd, RayStats, InstanceEntry and the FLAG_* and RAY_*
// constants are generated from src/layout/shared.rs (the Rust mirrors and
// the GLSL header come from the same description) and appended by build.rs.
// RayStats.simd stays 0 here but for steps: this kernel uses no subgroup
// ops (wgpu's SUBGROUP feature is optional).

struct Hit {
    t: f32,
    key: u32,   // rank in (inst, geom, prim) order: src/layout/record.rs
    prim: u32,
    geom: u32,
    inst: u32,
}

struct State {
    count: u32,
    found: u32,
    swaps: u32,
    candidates: u32,
    committed: f32,
    steps: u32,
}

@group(0) @binding(0) var tlas: acceleration_structure;
@group(0) @binding(1) var<storage, read> params: Params;
@group(0) @binding(2) var<storage, read> rays: array<Ray>;
@group(0) @binding(3) var<storage, read_write> hits: array<u32>;
@group(0) @binding(4) var<storage, read_write> stats: array<RayStats>;
@group(0) @binding(5) var<storage, read> indices: array<u32>;
@group(0) @binding(6) var<storage, read> geom_first: array<vec2<u32>>;
@group(0) @binding(7) var<storage, read> instances: array<InstanceEntry>;
// The id table (multihit.glsl, caller_ids): driver indices -> the caller's.
@group(0) @binding(8) var<storage, read> ids: array<u32>;
@group(0) @binding(9) var<storage, read> vertices: array<f32>;

fn inf() -> f32 { return bitcast<f32>(0x7f800000u); }

// Stored hits carry t and key only (load_record / store_record are
// generated from src/layout/record.rs and appended by build.rs).
fn load_hit(s: u32) -> Hit {
    let r = load_record(s);
    return Hit(r.t, r.key, 0xffffffffu, 0xffffffffu, 0xffffffffu);
}

fn store_hit(s: u32, h: Hit) {
    store_record(s, HitRecord(h.t, h.key));
}

// Same table and arithmetic as caller_ids in multihit.glsl.
fn geometry_entry(inst: u32, geom: u32) -> u32 { return instances[inst].first_geometry + geom; }
fn geometry_triangles(inst: u32, geom: u32) -> u32 { return ids[ids[3] + 2u * geometry_entry(inst, geom) + 1u]; }
fn caller_ids(d: Hit) -> Hit {
    var h = d;
    let e_inst = ids[4u + 2u * d.inst];
    let e_src = ids[5u + 2u * d.inst];
    let s = ids[0] + 4u * (e_src + d.geom);
    h.inst = e_inst + ids[s];
    h.geom = ids[s + 1u];
    let map = ids[s + 2u];
    if map != 0xffffffffu {
        h.prim = ids[ids[1] + map + d.prim];
    }
    h.key = ids[ids[2] + h.inst] + ids[ids[3] + 2u * geometry_entry(h.inst, h.geom)] + h.prim;
    return h;
}

// The library's order: t, then instance, geometry, primitive.
fn hit_less(a: Hit, b: Hit) -> bool {
    if a.t != b.t { return a.t < b.t; }
    return a.key < b.key;
}

fn same_hit(a: Hit, b: Hit) -> bool {
    return a.t == b.t && a.key == b.key;
}

fn triangle(base: u32, p: u32) -> vec3<u32> {
    let w = base + 3u * p;
    return vec3<u32>(indices[w], indices[w + 1u], indices[w + 2u]);
}

fn world_vertex(ie: InstanceEntry, base: u32, v: u32) -> vec3<f32> {
    let w = base + 3u * v;
    let p = vec4<f32>(vertices[w], vertices[w + 1u], vertices[w + 2u], 1.0);
    return vec3<f32>(dot(ie.rows[0], p), dot(ie.rows[1], p), dot(ie.rows[2], p));
}

fn max_abs(p: vec3<f32>) -> f32 { return max(max(abs(p.x), abs(p.y)), abs(p.z)); }

// Distance from the line through o along the unit vector dn to the segment
// [p, q] (p == q: to the point).
fn line_segment_distance(o: vec3<f32>, dn: vec3<f32>, p: vec3<f32>, q: vec3<f32>) -> f32 {
    let w = p - o;
    let u = q - p;
    let wp = w - dot(w, dn) * dn;
    let up = u - dot(u, dn) * dn;
    let uu = dot(up, up);
    var s = 0.0;
    if uu > 0.0 { s = clamp(-dot(wp, up) / uu, 0.0, 1.0); }
    return length(wp + s * up);
}

// One crossing of one surface: same_crossing in shaders/include/insert.glsl
// (one instance and geometry, a shared vertex, |dt| <= merge_eps, the same
// facing, the ray through the shared vertex or edge). `e` may be stored
// (key only), `h` is a candidate.
fn same_crossing(r: Ray, e: Hit, h: Hit) -> bool {
    if (params.flags & FLAG_MERGE) == 0u || abs(e.t - h.t) > params.merge_eps { return false; }
    let ep = e.key - (h.key - h.prim);
    if ep >= geometry_triangles(h.inst, h.geom) { return false; }
    let ie = instances[h.inst];
    let first = geom_first[ie.first_geometry + h.geom];
    let a = triangle(first.x, ep);
    let b = triangle(first.x, h.prim);
    // a's corners that b has too.
    let both = vec3<bool>(any(b == vec3<u32>(a.x)), any(b == vec3<u32>(a.y)), any(b == vec3<u32>(a.z)));
    if !any(both) { return false; }
    let a0 = world_vertex(ie, first.y, a.x);
    let a1 = world_vertex(ie, first.y, a.y);
    let a2 = world_vertex(ie, first.y, a.z);
    let b0 = world_vertex(ie, first.y, b.x);
    let b1 = world_vertex(ie, first.y, b.y);
    let b2 = world_vertex(ie, first.y, b.z);
    let fa = dot(r.dir, cross(a1 - a0, a2 - a0));
    let fb = dot(r.dir, cross(b1 - b0, b2 - b0));
    if fa == 0.0 || fb == 0.0 || (fa < 0.0) != (fb < 0.0) { return false; }
    if all(both) { return true; }
    let p = select(select(a2, a1, both.y), a0, both.x);
    let q = select(select(a0, a1, both.y), a2, both.z);
    let dl = length(r.dir);
    let dist = line_segment_distance(r.origin, r.dir / dl, p, q);
    let mag = max(max_abs(r.origin), max(max_abs(p), max_abs(q)));
    return dist <= params.merge_eps * dl + mag * 9.5367431640625e-7;
}

// The probe re-reports candidates the first pass already stored.
fn is_repeat(base: u32, count: u32, h: Hit) -> bool {
    if MODE != 2u { return false; }
    for (var i = 0u; i < count; i++) {
        let e = load_hit(base + i);
        if e.key == h.key { return true; }
    }
    return false;
}

fn insertion_point(base: u32, g: ptr<function, State>, h: Hit) -> u32 {
    var j = (*g).count;
    while j > 0u && hit_less(h, load_hit(base + j - 1u)) { j--; (*g).steps++; }
    return j;
}

// Progressive insertion; true when h is now the N-th of a full buffer.
fn insert_sorted(r: Ray, base: u32, g: ptr<function, State>, h: Hit) -> bool {
    if is_repeat(base, (*g).count, h) { return false; }
    var j = insertion_point(base, g, h);
    if (params.flags & FLAG_MERGE) != 0u {
        var m = -1;
        for (var i = i32(j) - 1; i >= 0; i--) {
            let e = load_hit(base + u32(i));
            if e.t < h.t - params.merge_eps { break; }
            if same_crossing(r, e, h) { m = i; break; }
        }
        if m < 0 {
            for (var i = j; i < (*g).count; i++) {
                let e = load_hit(base + i);
                if e.t > h.t + params.merge_eps { break; }
                if same_crossing(r, e, h) { m = i32(i); break; }
            }
        }
        if m >= 0 {
            if load_hit(base + u32(m)).key <= h.key { return false; }
            for (var i = u32(m); i + 1u < (*g).count; i++) {
                store_hit(base + i, load_hit(base + i + 1u));
            }
            (*g).count--;
            (*g).found--;
            j = insertion_point(base, g, h);
        }
    }
    (*g).found++;
    if j >= params.capacity { return false; }
    let last = min((*g).count, params.capacity - 1u);
    for (var i = last; i > j; i--) {
        store_hit(base + i, load_hit(base + i - 1u));
        (*g).swaps++;
        (*g).steps++;
    }
    (*g).steps++;
    store_hit(base + j, h);
    (*g).count = min((*g).count + 1u, params.capacity);
    return (*g).count == params.capacity && j == params.capacity - 1u;
}

fn farthest_slot(base: u32, count: u32) -> u32 {
    var far = 0u;
    var fh = load_hit(base);
    for (var i = 1u; i < count; i++) {
        let e = load_hit(base + i);
        if hit_less(fh, e) { far = i; fh = e; }
    }
    return far;
}

// Unsorted gathering: append; when full, replace the farthest if closer.
fn insert_unsorted(r: Ray, base: u32, g: ptr<function, State>, h: Hit) -> bool {
    if is_repeat(base, (*g).count, h) { return false; }
    if (params.flags & FLAG_MERGE) != 0u {
        for (var i = 0u; i < (*g).count; i++) {
            let e = load_hit(base + i);
            if abs(e.t - h.t) > params.merge_eps { continue; }
            if same_crossing(r, e, h) {
                if h.key < e.key { store_hit(base + i, h); }
                return false;
            }
        }
    }
    (*g).found++;
    if (*g).count < params.capacity {
        store_hit(base + (*g).count, h);
        (*g).count++;
        if (*g).count < params.capacity { return false; }
    } else {
        let far = farthest_slot(base, (*g).count);
        if !hit_less(h, load_hit(base + far)) { return false; }
        store_hit(base + far, h);
    }
    if MODE != 1u { return false; }
    return same_hit(load_hit(base + farthest_slot(base, (*g).count)), h);
}

fn farthest_t(base: u32, count: u32) -> f32 {
    if SORTED { return load_hit(base + count - 1u).t; }
    return load_hit(base + farthest_slot(base, count)).t;
}

// How far from the committed t culling may have lost a hit (see RAY_TIED
// in shaders/include/multihit.glsl).
fn tie_slack(t: f32) -> f32 {
    return max(params.merge_eps, 4.0 * abs(t) * 1.1920929e-7);
}

// Workgroup row i of `rows` under FLAG_SPREAD: even rows first,
// recursively, so each CPU thread's contiguous share of the dispatch
// interleaves over the image (spread_row in shaders/include/multihit.glsl).
fn spread_row(i0: u32, rows0: u32) -> u32 {
    if (params.flags & FLAG_SPREAD) == 0u { return i0; }
    var i = i0;
    var rows = rows0;
    var row = 0u;
    var step = 1u;
    while rows > 1u {
        let evens = (rows + 1u) / 2u;
        if i < evens {
            rows = evens;
        } else {
            i -= evens;
            rows -= evens;
            row += step;
        }
        step *= 2u;
    }
    return row;
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let id = vec2<u32>(gid.x, spread_row(wid.y, groups.y) * 8u + lid.y);
    let ray = id.y * params.launch_width + id.x;
    if id.x >= params.launch_width || ray >= params.ray_count { return; }
    let r = rays[ray];
    let base = ray * params.capacity;
    var g = State(0u, 0u, 0u, 0u, inf(), 0u);
    var lo = r.tmin;
    var hi = r.tmax;
    if MODE == 2u {
        let s = stats[ray];
        if (s.flags & RAY_TIED) == 0u { return; }
        g = State(s.count, s.found, s.swaps, s.candidates, s.committed, s.simd.steps);
        lo = max(r.tmin, s.committed - tie_slack(s.committed));
        hi = min(r.tmax, s.committed + 2.0 * tie_slack(s.committed));
    }
    var rq: ray_query;
    rayQueryInitialize(&rq, tlas, RayDesc(RAY_FLAG_FORCE_NO_OPAQUE, 0xFFu, lo, hi, r.origin, r.dir));
    while rayQueryProceed(&rq) {
        let c = rayQueryGetCandidateIntersection(&rq);
        if c.kind != RAY_QUERY_INTERSECTION_TRIANGLE { continue; }
        let h = caller_ids(Hit(c.t, 0u, c.primitive_index, c.geometry_index, c.instance_custom_data));
        g.candidates++;
        var nth: bool;
        if SORTED {
            nth = insert_sorted(r, base, &g, h);
        } else {
            nth = insert_unsorted(r, base, &g, h);
        }
        if MODE == 1u && nth {
            g.committed = h.t;
            rayQueryConfirmIntersection(&rq);
        }
    }
    if MODE == 2u {
        let s = stats[ray];
        stats[ray] = RayStats(g.count, g.found, g.swaps, g.candidates, s.flags, s.passes + 1u, s.committed, SortSimd(g.steps, 0.0, 0.0));
        return;
    }
    var flags = 0u;
    if MODE == 1u && g.count == params.capacity && g.committed < inf() {
        if g.committed - farthest_t(base, g.count) <= tie_slack(g.committed) { flags = RAY_TIED; }
    }
    stats[ray] = RayStats(g.count, g.found, g.swaps, g.candidates, flags, 1u, g.committed, SortSimd(g.steps, 0.0, 0.0));
}
