// bvh.glsl: the compute backend's traversal of its own BVH (src/bvh.rs):
// a BVH2 over world-space triangles, near child first, with a watertight
// ray/triangle test (Woop, Benthin, Wald 2013). Every candidate goes to
//   void bvh_candidate(uint ray, inout BVH_STATE s, Hit h, inout float limit)
// which the including shader defines first (with BVH_STATE, its state
// type): the gather hands it to on_candidate (insert.glsl), as the driver's
// candidates are; next-hit and epsilon re-trace keep the closest. Lowering
// `limit` prunes every node whose entry distance is past it: culling prunes
// by the N-th hit (plus the tie slack), which the driver's traversal cannot.

// BvhNode, BvhTri, BvhInstance, BvhStatus, BVH_INSTANCE_LEAF and
// BVH_CURRENT_INSTANCE come from layout.glsl (src/layout/shared.rs).
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhNodeRef { BvhNode v; };
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhInstanceRef { BvhInstance v; };
// Stack entry that leaves an instance: back to the world-space ray.
#define BVH_WORLD 0xffffffffu
// Deep enough for an instance BVH above a mesh BVH (each at most 62 levels).
#define BVH_STACK 128u
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhTriRef { BvhTri v; };
// A trace's guard against a kernel or BVH bug looping for ever (no device
// times out on lavapipe; elsewhere the device would be lost): a traversal
// visits each node at most once per entry of its instance, so more steps
// than max_steps (src/bvh.rs Bvh::max_visits) end it and count it in
// `aborted`, which the host turns into an error.
layout(buffer_reference, scalar, buffer_reference_align = 4) buffer BvhStatusRef { BvhStatus v; };
uint bvh_max_steps() { return BvhStatusRef(pc.bvh_status).v.max_steps; }
void bvh_abort(bool live) {
    if (live) atomicAdd(BvhStatusRef(pc.bvh_status).v.aborted, 1u);
}

// Entry distance of the ray into the box, or +inf when it misses within
// [lo, hi]. The far distance is widened by 2 ulps x 3 (Ize 2013) so
// rounding cannot cull a box the ray touches. olo and ohi are the ray's
// origin as the low and the high planes see it (RaySetup).
// min and max by comparison: the slab distances are never NaN (finite
// boxes and origins, inverse directions clamped to +-1e30), and GLSL's
// min/max cost lavapipe a NaN check each (min, compare unordered, blend:
// three instructions where a compare and a blend are two).
float box_min(float a, float b) { return b < a ? b : a; }
float box_max(float a, float b) { return b > a ? b : a; }
float box_entry(vec3 olo, vec3 ohi, vec3 inv, vec3 blo, vec3 bhi, float lo, float hi) {
    vec3 t0 = (blo - olo) * inv;
    vec3 t1 = (bhi - ohi) * inv;
    bvec3 swap = lessThan(t1, t0);
    vec3 tn = mix(t0, t1, swap);
    vec3 tf = mix(t1, t0, swap);
    float tnear = box_max(box_max(tn.x, tn.y), box_max(tn.z, lo));
    float tfar = box_min(box_min(tf.x, tf.y), box_min(tf.z, hi)) * 1.0000004;
    return tnear <= tfar ? tnear : 1.0 / 0.0;
}

// Watertight ray/triangle test: t and the barycentrics of vertices 1 and 2,
// or false. Edges shared by two triangles are hit by one or both, never by
// neither; the merge rule folds a double report into one crossing.
bool hit_triangle(vec3 org, vec3 dir, uvec3 k, vec3 s, vec3 v0, vec3 v1, vec3 v2, float lo,
                  float hi, out float t, out vec2 bary) {
    vec3 a = v0 - org, b = v1 - org, c = v2 - org;
    float ax = a[k.x] - s.x * a[k.z], ay = a[k.y] - s.y * a[k.z];
    float bx = b[k.x] - s.x * b[k.z], by = b[k.y] - s.y * b[k.z];
    float cx = c[k.x] - s.x * c[k.z], cy = c[k.y] - s.y * c[k.z];
    float u = cx * by - cy * bx;
    float v = ax * cy - ay * cx;
    float w = bx * ay - by * ax;
    // Signs differ: some edge function below zero and some above. Written
    // as box_min/box_max, not `u < 0.0 || v < 0.0 || ...`, which NIR turns
    // into NaN-safe fmin/fmax (three instructions each on lavapipe; a NaN
    // here makes det and t NaN, a miss either way): `scripts/
    // kernel-instructions.sh` m35 256x256 packets, all hits, 141.35 ->
    // 139.47 M; truck -1.2 %, shells -1.9 %, lanes -0.5 %.
    if (box_min(box_min(u, v), w) < 0.0 && box_max(box_max(u, v), w) > 0.0) return false;
    float det = u + v + w;
    if (det == 0.0) return false;
    float tt = (u * a[k.z] + v * b[k.z] + w * c[k.z]) * s.z;
    t = tt / det;
    if (!(t >= lo && t <= hi)) return false;
    bary = vec2(v, w) / det;
    return true;
}

// The candidate record of a hit at t on the triangle with `ids` (instance
// or BVH_CURRENT_INSTANCE, geometry, primitive, and its stored key: the
// rank within the mesh for BVH_CURRENT_INSTANCE); `inst`: the instance the
// traversal is in and its first key (bvh_enter; (0, 0) in a one-level
// BVH). A stored key saves key_of's five dependent loads per candidate
// (each a loop over the lanes on lavapipe): packets, all hits, 512x512,
// shells 185 -> 171 ms, soup 335 -> 312, m35 60 -> 54 (medians of five
// interleaved runs).
Hit bvh_hit(uvec4 ids, float t, vec2 bary, uvec2 inst) {
    Hit h;
    h.t = t;
    h.inst = ids.x == BVH_CURRENT_INSTANCE ? inst.x : ids.x;
    h.geom = ids.y;
    h.prim = ids.z;
    h.key = ids.w + inst.y;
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
    vec3 olo, ohi;
};
RaySetup ray_setup(Ray r) {
    vec3 dir = r.dir;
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
    // Along an axis the ray does not move (inv = +-1e30), a slab holds the
    // ray where blo <= origin <= bhi, faces included; but with the origin
    // itself a face in the ray's own plane gives 0 x 1e30 = 0, as if the
    // ray left the box at t = 0, so boxes on one side of that plane were
    // culled and those on the other entered. At a vertex fan in the plane
    // which triangles reported (and so the merged crossing's id) then
    // depended on which leaves a traversal visited. The origin moved by a
    // hair towards each plane makes the faces inside: 2^-22 of the
    // coordinate (at least one f32 ulp, so the sum moves) plus 1e-12 for a
    // zero coordinate (x 1e30 still past any t). Axes the ray moves along
    // keep the origin itself: the same test as before, bit for bit.
    vec3 o = r.origin;
    vec3 pad = vec3(lessThan(ad, vec3(1e-30))) * (abs(o) * 2.384185791015625e-7 + 1e-12);
    rs.olo = o + pad;
    rs.ohi = o - pad;
    return rs;
}

// What traversal needs of a node it has entered (its box was tested by
// the parent): its children or its triangles.
struct BvhRef {
    uint first;
    uint count;
};
BvhRef bvh_ref(BvhNode n) { return BvhRef(n.first, n.count); }

// A triangle's vertices and ids (instance, geometry, primitive, key) as
// traversal loads them.
struct BvhTriLoad {
    vec3 v0, v1, v2;
    uvec4 ids;
};

// Records as 64-bit words (nodes and triangles are 32 and 64 bytes, so
// aligned): on a CPU device every per-lane load is a loop over the lanes
// whatever its width, so a node is four loops, not eight.
uvec2 bvh_pair(uint64_t a, uint k) { return load_word64(a + 8ul * uint64_t(k)); }

#if defined(BVH_PACKET) || defined(BVH_WIDE)
// f over the values of a subgroup of 8's lanes, as a tree of broadcasts.
// On lavapipe subgroupAny, subgroupBallot, subgroupMin and a shuffle from
// a varying lane are each a scalar loop over the lanes with a branch per
// lane; a broadcast from a constant lane is one extract.
#define BVH_B8(v, f)                                                                 \
    f(f(f(subgroupBroadcast(v, 0u), subgroupBroadcast(v, 1u)),                       \
        f(subgroupBroadcast(v, 2u), subgroupBroadcast(v, 3u))),                      \
      f(f(subgroupBroadcast(v, 4u), subgroupBroadcast(v, 5u)),                       \
        f(subgroupBroadcast(v, 6u), subgroupBroadcast(v, 7u))))
uint bvh_add(uint a, uint b) { return a + b; }
uint bvh_or(uint a, uint b) { return a | b; }
#endif

#ifdef BVH_PACKET
// A packet kernel's ray: the 8 lanes of a subgroup are a 4x2 block of the
// workgroup's 8x8 tile. Packet kernels keep every lane in the traversal
// (no early return; a lane without a ray passes live = false), so loop
// conditions go through BVH_ANY_LANE.
uvec2 bvh_packet_pixel(uvec2 tile, uint li) {
    uint lane = li % 8u, blk = li / 8u;
    return tile * 8u + uvec2((blk % 2u) * 4u + lane % 4u, (blk / 2u) * 2u + lane / 4u);
}

// Packet loads are cooperative: every lane wants the same record, so lane
// k loads its word k % 8 (one 8-lane gather fetches 8 words) and each word
// reaches every lane by a broadcast from a constant lane, where loading
// the record into every lane costs a gather per word on a CPU device.
// Needs all lanes active (the packet loop is subgroup-uniform) and
// subgroups of at least 8 (the tracer's condition for packets).
layout(buffer_reference, scalar, buffer_reference_align = 4) readonly buffer BvhWordRef { uint v; };
// Word k & mask of the record at a (mask 7: 8 words, 3: 4 words).
uint bvh_lane_word(uint64_t a, uint mask) {
    return BvhWordRef(a + 4ul * uint64_t(gl_SubgroupInvocationID & mask)).v;
}
#define BVH_W(w, k) subgroupBroadcast(w, k)
#define BVH_F(w, k) uintBitsToFloat(subgroupBroadcast(w, k))
// Per byte of v (four flags, each 0 or 1), how many of the subgroup's
// lanes set it: the packet's votes, by BVH_B8 on subgroups of 8; other
// sizes count each flag's ballot. Needs all lanes active, as the
// cooperative loads do. `bench` all hits at 512x512, GPU ms, three
// interleaved rounds: m35 65.7-72.1 -> 55.3-56.9, shells 198-207 ->
// 175-185 (docs/backends.md, "Last on 2026-12-24").
uint bvh_lane_counts(uint v) {
    if (gl_SubgroupSize != 8u) {
        uint c = 0u;
        for (uint k = 0u; k < 4u; k++) {
            c |= subgroupBallotBitCount(subgroupBallot(((v >> (8u * k)) & 1u) != 0u)) << (8u * k);
        }
        return c;
    }
    return BVH_B8(v, bvh_add);
}
bool bvh_any_lane(bool b) { return bvh_lane_counts(b ? 1u : 0u) != 0u; }
#define BVH_ANY_LANE(b) bvh_any_lane(b)
BvhNode bvh_node_at(uint i) {
    uint w = bvh_lane_word(pc.bvh_nodes + BVH_NODE_SIZE * uint64_t(i), 7u);
    return BvhNode(vec3(BVH_F(w, 0u), BVH_F(w, 1u), BVH_F(w, 2u)), BVH_W(w, 3u),
                   vec3(BVH_F(w, 4u), BVH_F(w, 5u), BVH_F(w, 6u)), BVH_W(w, 7u));
}
// Words 2k and 2k + 1 of the 64-byte block at a, in lane k (of each 8).
uvec2 bvh_lane_pair(uint64_t a) {
    return bvh_pair(a, gl_SubgroupInvocationID & 7u);
}
// Word k of the block, in every lane (BVH_NODE_FROM_WORDS and
// BVH_TRI_FROM_WORDS, layout.glsl, name the words); the second node of a
// pair starts at word 8.
#define BVH_PW(k) subgroupBroadcast(p[(k) & 1u], (k) >> 1u)
#define BVH_PW8(k) BVH_PW((k) + 8u)
BvhTriLoad bvh_tri_at(uint i) {
    uvec2 p = bvh_lane_pair(pc.bvh_tris + BVH_TRI_SIZE * uint64_t(i));
    BvhTri t = BVH_TRI_FROM_WORDS(BVH_PW);
    return BvhTriLoad(t.v0, t.v1, t.v2, uvec4(t.inst, t.geom, t.prim, t.key));
}
#else
#define BVH_ANY_LANE(b) (b)
BvhNode bvh_node_at(uint i) {
    uint64_t a = pc.bvh_nodes + BVH_NODE_SIZE * uint64_t(i);
    uvec2 p[BVH_NODE_WORDS64];
    for (uint k = 0u; k < BVH_NODE_WORDS64; k++) p[k] = bvh_pair(a, k);
    return BVH_NODE_FROM_WORDS(MH_WORD);
}
// The vertices, with inst, geom and prim, which share their 64-bit words
// (those before the key's); the key is loaded for hits only (bvh_tri_ids).
#if BVH_TRI_KEY_WORD % 2 != 0 || BVH_TRI_V0_WORD > BVH_TRI_KEY_WORD || BVH_TRI_V1_WORD > BVH_TRI_KEY_WORD || BVH_TRI_V2_WORD > BVH_TRI_KEY_WORD || BVH_TRI_INST_WORD > BVH_TRI_KEY_WORD || BVH_TRI_GEOM_WORD > BVH_TRI_KEY_WORD || BVH_TRI_PRIM_WORD > BVH_TRI_KEY_WORD
#error "bvh_tri_at: BvhTri's vertices and ids must precede its key, which starts a 64-bit word"
#endif
BvhTriLoad bvh_tri_at(uint i) {
    uint64_t a = pc.bvh_tris + BVH_TRI_SIZE * uint64_t(i);
    uvec2 p[BVH_TRI_WORDS64];
    for (uint k = 0u; k < BVH_TRI_WORDS64; k++) p[k] = k < BVH_TRI_KEY_WORD / 2u ? bvh_pair(a, k) : uvec2(0u);
    BvhTri t = BVH_TRI_FROM_WORDS(MH_WORD);
    return BvhTriLoad(t.v0, t.v1, t.v2, uvec4(t.inst, t.geom, t.prim, 0u));
}
#endif
// The ids of triangle i, where bvh_tri_at has not loaded them.
uvec4 bvh_tri_ids(uint i, BvhTriLoad t) {
#ifdef BVH_PACKET
    return t.ids;
#else
    return uvec4(t.ids.xyz, BvhTriRef(pc.bvh_tris + BVH_TRI_SIZE * uint64_t(i)).v.key);
#endif
}
// Where only the index is known (a popped node, an instance's root); the
// lane kernel loads the two words it needs, not the node's eight.
BvhRef bvh_ref_at(uint i) {
#ifdef BVH_PACKET
    return bvh_ref(bvh_node_at(i));
#else
    uint64_t a = pc.bvh_nodes + BVH_NODE_SIZE * uint64_t(i);
    return BvhRef(BvhNodeRef(a).v.first, BvhNodeRef(a).v.count);
#endif
}

// Entry distances of the ray into inner node n's two children (+inf:
// missed), and the children: the one entered next needs no second load.
vec2 bvh_child_entries(BvhRef n, RaySetup rs, float lo, float limit, out BvhRef cl,
                       out BvhRef cr) {
#ifdef BVH_PACKET
    uvec2 p = bvh_lane_pair(pc.bvh_nodes + BVH_NODE_SIZE * uint64_t(n.first));
    BvhNode l = BVH_NODE_FROM_WORDS(BVH_PW);
    BvhNode r = BVH_NODE_FROM_WORDS(BVH_PW8);
#else
    BvhNode l = bvh_node_at(n.first);
    BvhNode r = bvh_node_at(n.first + 1u);
#endif
    cl = bvh_ref(l);
    cr = bvh_ref(r);
    return vec2(box_entry(rs.olo, rs.ohi, rs.inv, l.lo, l.hi, lo, limit),
                box_entry(rs.olo, rs.ohi, rs.inv, r.lo, r.hi, lo, limit));
}

// Every triangle of leaf n against the ray, hits to bvh_candidate.
void bvh_leaf(uint ray, Ray r, RaySetup rs, BvhRef n, uvec2 inst, inout BVH_STATE st, float lo,
              inout float limit) {
    for (uint i = 0u; i < n.count; i++) {
        BvhTriLoad tri = bvh_tri_at(n.first + i);
        float t;
        vec2 bary;
        if (hit_triangle(r.origin, r.dir, rs.k, rs.s, tri.v0, tri.v1, tri.v2, lo, limit, t, bary)) {
            bvh_candidate(ray, st, bvh_hit(bvh_tri_ids(n.first + i, tri), t, bary, inst), limit);
        }
    }
}

// The world ray in instance b's object space: the same t along it (the
// direction is not renormalised), so limits carry over.
Ray bvh_to_object(BvhInstance b, Ray w) {
    Ray o = w;
    vec4 r0 = b.to_object[0], r1 = b.to_object[1], r2 = b.to_object[2];
    o.origin = vec3(dot(r0.xyz, w.origin) + r0.w, dot(r1.xyz, w.origin) + r1.w,
                    dot(r2.xyz, w.origin) + r2.w);
    o.dir = vec3(dot(r0.xyz, w.dir), dot(r1.xyz, w.dir), dot(r2.xyz, w.dir));
    return o;
}

// Into instance `i` of a two-level BVH: the ray in its mesh's space (the
// caller pushes BVH_WORLD to come back); returns the mesh's root node.
// `inst`: the scene instance and its first key (the id table's K), which
// its mesh tree's keys are ranks from.
BvhRef bvh_enter(uint i, Ray world, out Ray r, out RaySetup rs, out uvec2 inst) {
    BvhInstance b = BvhInstanceRef(pc.bvh_instances + BVH_INSTANCE_SIZE * uint64_t(i)).v;
    r = bvh_to_object(b, world);
    rs = ray_setup(r);
    inst = uvec2(b.inst, id_word(uint64_t(id_word(2ul)) + uint64_t(b.inst)));
    return bvh_ref_at(b.root);
}

// Pushes node reference `ref` and the ray's entry distance into it onto
// bvh_trace's stack (stack, stack_t and sp; a full stack drops
// it). The reference is what traversal needs to enter the node (its first
// child or triangle and count), so a pop loads nothing: soup 512x512, all
// hits, packets: 302 -> 294 ms (shells and m35 within the noise).
// The reference is one 64-bit entry (first, count): on a CPU device each
// access to a private array at a varying index is a loop over the lanes,
// whatever its width.
#define BVH_PUSH_REF(ref, t)                                         \
    if (sp < BVH_STACK) {                                            \
        BvhRef pushed = ref;                                         \
        stack[sp] = packUint2x32(uvec2(pushed.first, pushed.count)); \
        stack_t[sp] = t;                                             \
        sp++;                                                        \
    }
BvhRef bvh_popped(uint64_t e) {
    uvec2 w = unpackUint2x32(e);
    return BvhRef(w.x, w.y);
}

#ifdef BVH_PACKET
// Packet traversal: the lanes of a subgroup (neighbouring rays) walk the
// tree together; a node is entered when any lane's ray enters it, the near
// child by majority vote, and every lane tests every triangle of a visited
// leaf against its own ray and limit. The node stream is subgroup-uniform:
// every branch is taken by all lanes, so a node's words are loaded once
// for the subgroup (cooperative loads, bvh_node_at). Lanes
// without a ray take part with an empty interval (lo > hi). Each lane keeps
// the (uniform) stack of node references and its own entry distance into
// each, so a pop loads nothing.

void bvh_trace(uint ray, Ray world, inout BVH_STATE st, float lo, float hi, bool live) {
    // The ray in the space being traversed: world, or an instance's.
    Ray r = world;
    RaySetup world_rs = ray_setup(r);
    RaySetup rs = world_rs;
    uvec2 inst = uvec2(0u);
    uint64_t stack[BVH_STACK];
    float stack_t[BVH_STACK];
    uint sp = 0u;
    float limit = live ? hi : -1.0;
    float lo_ = live ? lo : 1.0;
    BvhNode root = BvhNodeRef(pc.bvh_nodes).v;
    BvhRef n = bvh_ref(root);
    bool go = bvh_any_lane(!isinf(box_entry(rs.olo, rs.ohi, rs.inv, root.lo, root.hi, lo_, limit)));
    uint steps = bvh_max_steps();
    while (go) {
        if (steps-- == 0u) {
            bvh_abort(live);
            break;
        }
        bool descend = false;
        if (n.count == BVH_INSTANCE_LEAF) {
            // Into the instance: its mesh's BVH with the ray in its space.
            BVH_PUSH_REF(BvhRef(0u, BVH_WORLD), -1.0 / 0.0);
            n = bvh_enter(n.first, world, r, rs, inst);
            descend = true;
        } else if (n.count > 0u) {
            bvh_leaf(ray, r, rs, n, inst, st, lo_, limit);
        } else {
            BvhRef cl, cr;
            vec2 e = bvh_child_entries(n, rs, lo_, limit, cl, cr);
            float el = e.x, er = e.y;
            bool hl = !isinf(el), hr = !isinf(er);
            // Lanes entering each child, and voting for each first.
            uint tally = bvh_lane_counts((hl ? 1u : 0u) | (hr ? 0x100u : 0u) |
                                      (hl && el <= er ? 0x10000u : 0u) |
                                      (hr && er < el ? 0x1000000u : 0u));
            bool anyl = (tally & 0xffu) != 0u, anyr = (tally & 0xff00u) != 0u;
            if (anyl || anyr) {
                uint votes_l = (tally >> 16) & 0xffu;
                uint votes_r = tally >> 24;
                bool left_first = anyl && (!anyr || votes_l >= votes_r);
                if (anyl && anyr) {
                    BVH_PUSH_REF(left_first ? cr : cl, left_first ? er : el);
                }
                n = left_first ? cl : cr;
                descend = true;
            }
        }
        if (!descend) {
            // Pop the next node some lane still enters.
            go = false;
            while (sp > 0u) {
                sp--;
                BvhRef e = bvh_popped(stack[sp]);
                if (e.count == BVH_WORLD) {
                    r = world;
                    rs = world_rs;
                    continue;
                }
                // box_entry's test against the limit as it is now.
                if (bvh_any_lane(stack_t[sp] <= limit * 1.0000004)) {
                    n = e;
                    go = true;
                    break;
                }
            }
        }
    }
}
#elif defined(BVH_WIDE)
// Wide traversal, one ray per subgroup ("lanes are children", as Embree
// walks a BVH8 on a CPU): every lane of the subgroup calls bvh_trace with
// the same ray and state, so all control flow here is subgroup-uniform.
// The tree is the BVH2 collapsed into groups of 8 child records (src/bvh/
// wide.rs, in pc.bvh_nodes for this kernel): lane k tests child k's box,
// the hit children are pushed far to near (max over the lanes) and the
// nearest is entered; a leaf's triangles are tested one per lane and its
// hits handed on nearest first, one at a time, by every lane alike (the
// state stays identical across lanes). Slots without a child have count
// BVH_WIDE_EMPTY. The world tree's group is 0; an instance's root is a
// record (first: its group, count 0) like any inner child.

// The wide kernel's reductions over the subgroup, by BVH_B8 on subgroups
// of 8 (subgroupMin, ballots and a shuffle from a varying lane are each a
// loop over the lanes on lavapipe); other sizes take the built-ins. Every
// lane takes part, as the wide kernel's control flow is subgroup-uniform.
// Lanes where b holds.
uint bvh_wide_count(bool b) {
    if (gl_SubgroupSize != 8u) return subgroupBallotBitCount(subgroupBallot(b));
    uint v = b ? 1u : 0u;
    return BVH_B8(v, bvh_add);
}
float bvh_wide_min(float x) {
    if (gl_SubgroupSize != 8u) return subgroupMin(x);
    return BVH_B8(x, min);
}
// The lowest lane where b holds (the subgroup size where none does).
uint bvh_wide_first(bool b) {
    if (gl_SubgroupSize != 8u) {
        uvec4 m = subgroupBallot(b);
        return subgroupBallotBitCount(m) == 0u ? gl_SubgroupSize : subgroupBallotFindLSB(m);
    }
    uint v = b ? gl_SubgroupInvocationID : 8u;
    return BVH_B8(v, min);
}
// Lane j's v, bit for bit.
uint bvh_wide_pick(uint v, uint j) {
    if (gl_SubgroupSize != 8u) return subgroupShuffle(v, j);
    uint mine = gl_SubgroupInvocationID == j ? v : 0u;
    return BVH_B8(mine, bvh_or);
}
float bvh_wide_pickf(float v, uint j) { return uintBitsToFloat(bvh_wide_pick(floatBitsToUint(v), j)); }

// Every triangle of leaf n, one per lane, hits to bvh_candidate nearest first.
void bvh_wide_leaf(uint ray, Ray r, RaySetup rs, BvhRef n, uvec2 inst, inout BVH_STATE st,
                   float lo, inout float limit) {
    uint lane = gl_SubgroupInvocationID;
    for (uint base = 0u; base < n.count; base += 8u) {
        uint i = base + lane;
        float t = 1.0 / 0.0;
        vec2 bary = vec2(0.0);
        bool hit = false;
        BvhTriLoad tri;
        tri.ids = uvec4(0u);
        if (lane < 8u && i < n.count) {
            tri = bvh_tri_at(n.first + i);
            hit = hit_triangle(r.origin, r.dir, rs.k, rs.s, tri.v0, tri.v1, tri.v2, lo, limit, t,
                               bary);
        }
        while (bvh_wide_count(hit) > 0u) {
            float tm = bvh_wide_min(hit ? t : 1.0 / 0.0);
            uint j = bvh_wide_first(hit && t == tm);
            vec2 bj = vec2(bvh_wide_pickf(bary.x, j), bvh_wide_pickf(bary.y, j));
            if (lane == j) hit = false;
            uint k = n.first + base + j;
            // Lane j loaded the ids with the vertices: no reload but the key.
            BvhTriLoad tj;
            tj.ids = uvec4(bvh_wide_pick(tri.ids.x, j), bvh_wide_pick(tri.ids.y, j),
                           bvh_wide_pick(tri.ids.z, j), 0u);
            bvh_candidate(ray, st, bvh_hit(bvh_tri_ids(k, tj), tm, bj, inst), limit);
            // Culling may have lowered the limit past the rest.
            hit = hit && t <= limit;
        }
    }
}

// The subgroup's stack, in shared memory so the hit children of a node are
// pushed at once, each by its own lane (a private stack would need every
// lane to write every entry): child records (group * 8 + slot) with the
// ray's entry into each. Subgroups have 8 lanes or more, so a workgroup of
// 64 has at most 8.
#define BVH_WIDE_SUBGROUPS 8u
shared uint bvh_wide_stack[BVH_WIDE_SUBGROUPS * BVH_STACK];
shared float bvh_wide_stack_t[BVH_WIDE_SUBGROUPS * BVH_STACK];

void bvh_trace(uint ray, Ray world, inout BVH_STATE st, float lo, float hi, bool live) {
    uint lane = gl_SubgroupInvocationID;
    uint base = gl_SubgroupID * BVH_STACK;
    Ray r = world;
    RaySetup world_rs = ray_setup(r);
    RaySetup rs = world_rs;
    uvec2 inst = uvec2(0u);
    uint sp = 0u;
    float limit = hi;
    BvhRef n = BvhRef(0u, 0u);
    uint steps = bvh_max_steps();
    while (true) {
        if (steps-- == 0u) {
            bvh_abort(lane == 0u);
            break;
        }
        if (n.count == BVH_INSTANCE_LEAF) {
            if (sp < BVH_STACK) {
                if (lane == 0u) bvh_wide_stack[base + sp] = BVH_WORLD;
                sp++;
            }
            subgroupMemoryBarrierShared();
            n = bvh_enter(n.first, world, r, rs, inst);
            continue;
        } else if (n.count > 0u) {
            bvh_wide_leaf(ray, r, rs, n, inst, st, lo, limit);
        } else {
            BvhNode c;
            float e = 1.0 / 0.0;
            if (lane < 8u) {
                c = bvh_node_at(n.first * 8u + lane);
                if (c.count != BVH_WIDE_EMPTY) e = box_entry(rs.olo, rs.ohi, rs.inv, c.lo, c.hi, lo, limit);
            }
            bool h = !isinf(e);
            uint nh = bvh_wide_count(h);
            if (nh > 0u) {
                // Rank among the hit children, far to near (ties by slot):
                // all but the nearest go onto the stack at once, the
                // nearest (rank nh - 1) is entered. Slot k's entry by a
                // broadcast from lane k (a constant: one extract).
                uint rank = 0u;
#define BVH_RANK(k)                                                            \
    {                                                                          \
        float ek = subgroupBroadcast(e, k);                                    \
        if (!isinf(ek) && (ek > e || (ek == e && k < lane))) rank++;           \
    }
                BVH_RANK(0u) BVH_RANK(1u) BVH_RANK(2u) BVH_RANK(3u)
                BVH_RANK(4u) BVH_RANK(5u) BVH_RANK(6u) BVH_RANK(7u)
#undef BVH_RANK
                if (h && rank + 1u < nh && sp + rank < BVH_STACK) {
                    bvh_wide_stack[base + sp + rank] = n.first * 8u + lane;
                    bvh_wide_stack_t[base + sp + rank] = e;
                }
                subgroupMemoryBarrierShared();
                sp = min(sp + nh - 1u, BVH_STACK);
                uint j = bvh_wide_first(h && rank + 1u == nh);
                n = BvhRef(bvh_wide_pick(c.first, j), bvh_wide_pick(c.count, j));
                continue;
            }
        }
        bool found = false;
        while (sp > 0u) {
            sp--;
            uint at = bvh_wide_stack[base + sp];
            if (at == BVH_WORLD) {
                r = world;
                rs = world_rs;
                continue;
            }
            if (bvh_wide_stack_t[base + sp] <= limit * 1.0000004) {
                n = bvh_ref_at(at);
                found = true;
                break;
            }
        }
        if (!found) break;
    }
}
#else
// Every candidate of ray `ray` in [lo, hi] to bvh_candidate, which may
// lower the limit and so prune nodes. `live`: the packet variant's flag
// for lanes without a ray (always true here).
void bvh_trace(uint ray, Ray world, inout BVH_STATE st, float lo, float hi, bool live) {
    // The ray in the space being traversed: world, or an instance's.
    Ray r = world;
    RaySetup world_rs = ray_setup(r);
    RaySetup rs = world_rs;
    uvec2 inst = uvec2(0u);
    // Pushed nodes with the ray's entry distance into each: a pop tests it
    // against the limit as it is then, with no load.
    uint64_t stack[BVH_STACK];
    float stack_t[BVH_STACK];
    uint sp = 0u;
    float limit = hi;
    BvhNode root = BvhNodeRef(pc.bvh_nodes).v;
    if (isinf(box_entry(rs.olo, rs.ohi, rs.inv, root.lo, root.hi, lo, limit))) return;
    BvhRef n = bvh_ref(root);
    uint steps = bvh_max_steps();
    while (true) {
        if (steps-- == 0u) {
            bvh_abort(true);
            break;
        }
        if (n.count == BVH_INSTANCE_LEAF) {
            // Into the instance: its mesh's BVH with the ray in its space.
            BVH_PUSH_REF(BvhRef(0u, BVH_WORLD), -1.0 / 0.0);
            n = bvh_enter(n.first, world, r, rs, inst);
            continue;
        } else if (n.count > 0u) {
            bvh_leaf(ray, r, rs, n, inst, st, lo, limit);
        } else {
            BvhRef cl, cr;
            vec2 e = bvh_child_entries(n, rs, lo, limit, cl, cr);
            float el = e.x, er = e.y;
            bool left_first = el <= er;
            float en = min(el, er), ef = max(el, er);
            if (!isinf(en)) {
                if (!isinf(ef)) {
                    BVH_PUSH_REF(left_first ? cr : cl, ef);
                }
                n = left_first ? cl : cr;
                continue;
            }
        }
        // Pop the next node still in range (entries may now be past the
        // shrunken limit: culling prunes them here; box_entry's test).
        bool found = false;
        while (sp > 0u) {
            sp--;
            BvhRef e = bvh_popped(stack[sp]);
            if (e.count == BVH_WORLD) {
                r = world;
                rs = world_rs;
                continue;
            }
            if (stack_t[sp] <= limit * 1.0000004) {
                n = e;
                found = true;
                break;
            }
        }
        if (!found) break;
    }
}
#endif
