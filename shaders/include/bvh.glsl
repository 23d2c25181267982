// bvh.glsl: the compute backend's traversal of its own BVH (src/bvh.rs):
// a BVH2 over world-space triangles, near child first, with a watertight
// ray/triangle test (Woop, Benthin, Wald 2013). Every candidate goes to
//   void bvh_candidate(uint ray, inout BVH_STATE s, Hit h, inout float limit)
// which the including shader defines first (with BVH_STATE, its state
// type): the gather hands it to on_candidate (insert.glsl), as the driver's
// candidates are; next-hit and epsilon re-trace keep the closest. Lowering
// `limit` prunes every node whose entry distance is past it: culling prunes
// by the N-th hit (plus the tie slack), which the driver's traversal cannot.

struct BvhNode {
    vec3 lo;
    uint first;  // inner: left child (right = first + 1); leaf: first triangle
    vec3 hi;
    uint count;  // 0: inner
};
struct BvhTri {
    vec3 v0;
    uint inst;
    vec3 v1;
    uint geom;
    vec3 v2;
    uint prim;
};
// A two-level BVH's instance (src/bvh.rs BvhInstance): rows of its world
// to object affine, and the root node of its mesh's BVH.
struct BvhInstance {
    vec4 r0;
    vec4 r1;
    vec4 r2;
    uint root;
    uint inst;
    uint pad0;
    uint pad1;
};
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhNodeRef { BvhNode v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhInstanceRef { BvhInstance v; };
// A top-level leaf's count: one instance, `first` its BvhInstance.
#define BVH_INSTANCE_LEAF 0x80000000u
// BvhTri.inst of a two-level BVH: the instance being traversed.
#define BVH_CURRENT_INSTANCE 0xffffffffu
// Stack entry that leaves an instance: back to the world-space ray.
#define BVH_WORLD 0xffffffffu
// Deep enough for an instance BVH above a mesh BVH (each at most 62 levels).
#define BVH_STACK 128u
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhTriRef { BvhTri v; };

// Entry distance of the ray into the box, or +inf when it misses within
// [lo, hi]. The far distance is widened by 2 ulps x 3 (Ize 2013) so
// rounding cannot cull a box the ray touches.
float box_entry(vec3 org, vec3 inv, vec3 blo, vec3 bhi, float lo, float hi) {
    vec3 t0 = (blo - org) * inv;
    vec3 t1 = (bhi - org) * inv;
    vec3 tn = min(t0, t1);
    vec3 tf = max(t0, t1);
    float tnear = max(max(tn.x, tn.y), max(tn.z, lo));
    float tfar = min(min(tf.x, tf.y), min(tf.z, hi)) * 1.0000004;
    return tnear <= tfar ? tnear : 1.0 / 0.0;
}

// Watertight ray/triangle test: t and the barycentrics of vertices 1 and 2,
// or false. Edges shared by two triangles are hit by one or both, never by
// neither; the merge rule folds a double report into one crossing.
bool hit_triangle(vec3 org, vec3 dir, uvec3 k, vec3 s, BvhTri tri, float lo, float hi,
                  out float t, out vec2 bary) {
    vec3 a = tri.v0 - org, b = tri.v1 - org, c = tri.v2 - org;
    float ax = a[k.x] - s.x * a[k.z], ay = a[k.y] - s.y * a[k.z];
    float bx = b[k.x] - s.x * b[k.z], by = b[k.y] - s.y * b[k.z];
    float cx = c[k.x] - s.x * c[k.z], cy = c[k.y] - s.y * c[k.z];
    float u = cx * by - cy * bx;
    float v = ax * cy - ay * cx;
    float w = bx * ay - by * ax;
    if ((u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0)) return false;
    float det = u + v + w;
    if (det == 0.0) return false;
    float tt = (u * a[k.z] + v * b[k.z] + w * c[k.z]) * s.z;
    t = tt / det;
    if (!(t >= lo && t <= hi)) return false;
    bary = vec2(v, w) / det;
    return true;
}

// The candidate record of a triangle hit at t, in instance `inst` where
// the triangle is a two-level BVH's.
Hit bvh_hit(BvhTri tri, float t, vec2 bary, uint inst) {
    Hit h;
    h.t = t;
    h.inst = tri.inst == BVH_CURRENT_INSTANCE ? inst : tri.inst;
    h.geom = tri.geom;
    h.prim = tri.prim;
    h.key = key_of(h.inst, h.geom, h.prim);
#ifdef BARY_ON
    h.bary = bary;
#endif
    return h;
}

// The shear of the watertight test (the axis of largest |dir| last) and an
// inverse direction for the slab test.
struct RaySetup {
    uvec3 k;
    vec3 s;
    vec3 inv;
};
RaySetup ray_setup(vec3 dir) {
    vec3 ad = abs(dir);
    uint kz = ad.x > ad.y ? (ad.x > ad.z ? 0u : 2u) : (ad.y > ad.z ? 1u : 2u);
    uint kx = (kz + 1u) % 3u, ky = (kx + 1u) % 3u;
    if (dir[kz] < 0.0) { uint tmp = kx; kx = ky; ky = tmp; }
    RaySetup rs;
    rs.k = uvec3(kx, ky, kz);
    rs.s = vec3(dir[kx] / dir[kz], dir[ky] / dir[kz], 1.0 / dir[kz]);
    // Zero direction components: a huge inverse keeps the slab test's
    // min/max free of NaNs (0 x inf).
    vec3 safe = dir;
    for (uint i = 0u; i < 3u; i++) {
        if (ad[i] < 1e-30) safe[i] = dir[i] < 0.0 ? -1e-30 : 1e-30;
    }
    rs.inv = 1.0 / safe;
    return rs;
}

// Entry distances of the ray into inner node n's two children (+inf: missed).
vec2 bvh_child_entries(BvhNode n, vec3 org, vec3 inv, float lo, float limit) {
    BvhNode l = BvhNodeRef(pc.bvh_nodes + 32ul * uint64_t(n.first)).v;
    BvhNode r = BvhNodeRef(pc.bvh_nodes + 32ul * uint64_t(n.first + 1u)).v;
    return vec2(box_entry(org, inv, l.lo, l.hi, lo, limit), box_entry(org, inv, r.lo, r.hi, lo, limit));
}

// Every triangle of leaf n against the ray, hits to bvh_candidate.
void bvh_leaf(uint ray, Ray r, RaySetup rs, BvhNode n, uint inst, inout BVH_STATE st, float lo,
              inout float limit) {
    for (uint i = 0u; i < n.count; i++) {
        BvhTri tri = BvhTriRef(pc.bvh_tris + 48ul * uint64_t(n.first + i)).v;
        float t;
        vec2 bary;
        if (hit_triangle(r.origin, r.dir, rs.k, rs.s, tri, lo, limit, t, bary)) {
            bvh_candidate(ray, st, bvh_hit(tri, t, bary, inst), limit);
        }
    }
}

// The world ray in instance b's object space: the same t along it (the
// direction is not renormalised), so limits carry over.
Ray bvh_to_object(BvhInstance b, Ray w) {
    Ray o = w;
    o.origin = vec3(dot(b.r0.xyz, w.origin) + b.r0.w, dot(b.r1.xyz, w.origin) + b.r1.w,
                    dot(b.r2.xyz, w.origin) + b.r2.w);
    o.dir = vec3(dot(b.r0.xyz, w.dir), dot(b.r1.xyz, w.dir), dot(b.r2.xyz, w.dir));
    return o;
}

// Into instance `i` of a two-level BVH: the ray in its mesh's space (the
// caller pushes BVH_WORLD to come back); returns the mesh's root node.
uint bvh_enter(uint i, Ray world, out Ray r, out RaySetup rs, out uint inst) {
    BvhInstance b = BvhInstanceRef(pc.bvh_instances + 64ul * uint64_t(i)).v;
    r = bvh_to_object(b, world);
    rs = ray_setup(r.dir);
    inst = b.inst;
    return b.root;
}

#ifdef BVH_PACKET
// Packet traversal: the lanes of a subgroup (neighbouring rays) walk the
// tree together; a node is entered when any lane's ray enters it, the near
// child by majority vote, and every lane tests every triangle of a visited
// leaf against its own ray and limit. The node stream is subgroup-uniform:
// every branch is taken by all lanes, and neighbouring rays share each
// node's loads in cache (on lavapipe they stay 8-lane gathers). Lanes
// without a ray take part with an empty interval (lo > hi). Each lane keeps
// the (uniform) stack of nodes and its own entry distance into each, so a
// pop needs no load when culling has moved every lane's limit past it.

void bvh_trace(uint ray, Ray world, inout BVH_STATE st, float lo, float hi, bool live) {
    // The ray in the space being traversed: world, or an instance's.
    Ray r = world;
    RaySetup world_rs = ray_setup(r.dir);
    RaySetup rs = world_rs;
    uint inst = 0u;
    uint stack[BVH_STACK];
    float stack_t[BVH_STACK];
    uint sp = 0u;
    uint node = 0u;
    float limit = live ? hi : -1.0;
    float lo_ = live ? lo : 1.0;
    BvhNode root = BvhNodeRef(pc.bvh_nodes).v;
    bool go = subgroupAny(!isinf(box_entry(r.origin, rs.inv, root.lo, root.hi, lo_, limit)));
    while (go) {
        BvhNode n = BvhNodeRef(pc.bvh_nodes + 32ul * uint64_t(node)).v;
        bool descend = false;
        if (n.count == BVH_INSTANCE_LEAF) {
            // Into the instance: its mesh's BVH with the ray in its space.
            if (sp < BVH_STACK) {
                stack[sp] = BVH_WORLD;
                stack_t[sp] = -1.0 / 0.0;
                sp++;
            }
            node = bvh_enter(n.first, world, r, rs, inst);
            descend = true;
        } else if (n.count > 0u) {
            bvh_leaf(ray, r, rs, n, inst, st, lo_, limit);
        } else {
            vec2 e = bvh_child_entries(n, r.origin, rs.inv, lo_, limit);
            float el = e.x, er = e.y;
            bool hl = !isinf(el), hr = !isinf(er);
            bool anyl = subgroupAny(hl), anyr = subgroupAny(hr);
            if (anyl || anyr) {
                uint votes_l = subgroupBallotBitCount(subgroupBallot(hl && el <= er));
                uint votes_r = subgroupBallotBitCount(subgroupBallot(hr && er < el));
                bool left_first = anyl && (!anyr || votes_l >= votes_r);
                if (anyl && anyr && sp < BVH_STACK) {
                    stack[sp] = left_first ? n.first + 1u : n.first;
                    stack_t[sp] = left_first ? er : el;
                    sp++;
                }
                node = left_first ? n.first : n.first + 1u;
                descend = true;
            }
        }
        if (!descend) {
            // Pop the next node some lane still enters.
            go = false;
            while (sp > 0u) {
                sp--;
                if (stack[sp] == BVH_WORLD) {
                    r = world;
                    rs = world_rs;
                    continue;
                }
                // box_entry's test against the limit as it is now.
                if (subgroupAny(stack_t[sp] <= limit * 1.0000004)) {
                    node = subgroupBroadcastFirst(stack[sp]);
                    go = true;
                    break;
                }
            }
        }
    }
}
#else
// Every candidate of ray `ray` in [lo, hi] to bvh_candidate, which may
// lower the limit and so prune nodes. `live`: the packet variant's flag
// for lanes without a ray (always true here).
void bvh_trace(uint ray, Ray world, inout BVH_STATE st, float lo, float hi, bool live) {
    // The ray in the space being traversed: world, or an instance's.
    Ray r = world;
    RaySetup world_rs = ray_setup(r.dir);
    RaySetup rs = world_rs;
    uint inst = 0u;
    uint stack[BVH_STACK];
    uint sp = 0u;
    uint node = 0u;
    float limit = hi;
    BvhNode root = BvhNodeRef(pc.bvh_nodes).v;
    if (isinf(box_entry(r.origin, rs.inv, root.lo, root.hi, lo, limit))) return;
    while (true) {
        BvhNode n = BvhNodeRef(pc.bvh_nodes + 32ul * uint64_t(node)).v;
        if (n.count == BVH_INSTANCE_LEAF) {
            // Into the instance: its mesh's BVH with the ray in its space.
            if (sp < BVH_STACK) {
                stack[sp] = BVH_WORLD;
                sp++;
            }
            node = bvh_enter(n.first, world, r, rs, inst);
            continue;
        } else if (n.count > 0u) {
            bvh_leaf(ray, r, rs, n, inst, st, lo, limit);
        } else {
            vec2 e = bvh_child_entries(n, r.origin, rs.inv, lo, limit);
            float el = e.x, er = e.y;
            uint near = el <= er ? n.first : n.first + 1u;
            uint far = near == n.first ? n.first + 1u : n.first;
            float en = min(el, er), ef = max(el, er);
            if (!isinf(en)) {
                if (!isinf(ef) && sp < BVH_STACK) {
                    stack[sp] = far;
                    sp++;
                }
                node = near;
                continue;
            }
        }
        // Pop the next node still in range (entries may now be past the
        // shrunken limit: culling prunes them here).
        bool found = false;
        while (sp > 0u) {
            sp--;
            if (stack[sp] == BVH_WORLD) {
                r = world;
                rs = world_rs;
                continue;
            }
            BvhNode c = BvhNodeRef(pc.bvh_nodes + 32ul * uint64_t(stack[sp])).v;
            if (!isinf(box_entry(r.origin, rs.inv, c.lo, c.hi, lo, limit))) {
                node = stack[sp];
                found = true;
                break;
            }
        }
        if (!found) break;
    }
}
#endif
