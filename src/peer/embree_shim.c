// A small C shim over Embree 3 for multihit's peer comparison and timing
// (src/peer/embree.rs): every triangle a ray meets, through an intersection
// filter that records each candidate and rejects it, so traversal goes on
// (Embree's all-hits idiom, as its next_hit tutorial's single pass); the
// N closest with culling (a filter that keeps a sorted list and, once it
// is full, accepts with tfar set to the N-th, so Embree culls past it);
// and Embree's own first hit (no filter). The filter is the context's, so
// one scene serves every mode. Robust (watertight) mode. Built only with
// the `embree` feature.
#include <embree3/rtcore.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    float t;
    unsigned geom;
    unsigned prim;
} mh_hit;

typedef struct {
    RTCDevice device;
    RTCScene scene;
    char error[256];
} mh_embree;

// A ray stream's context: hits of ray `id` (RTCRay::id, the index in the
// block) go to out[id * cap ..], their number to counts[id].
typedef struct {
    struct RTCIntersectContext ctx;
    mh_hit* out;
    unsigned* counts;
    size_t cap;
    unsigned keep;
} mh_stream_context;

static void record_error(void* user, enum RTCError code, const char* str) {
    mh_embree* e = (mh_embree*)user;
    if (e->error[0] == 0) {
        strncpy(e->error, str ? str : "Embree error", sizeof(e->error) - 1);
    }
    (void)code;
}

// rtcore_ray.h's RTCRayN_tfar / RTCHitN_primID / RTCHitN_geomID are C++
// only (they return references); the same SoA layout, read in C.
static float ray_tfar(const struct RTCRayN* ray, unsigned N, unsigned i) {
    return ((const float*)ray)[8 * N + i];
}
static unsigned hit_prim(const struct RTCHitN* hit, unsigned N, unsigned i) {
    return ((const unsigned*)hit)[5 * N + i];
}
static unsigned hit_geom(const struct RTCHitN* hit, unsigned N, unsigned i) {
    return ((const unsigned*)hit)[6 * N + i];
}
static unsigned ray_id(const struct RTCRayN* ray, unsigned N, unsigned i) {
    return ((const unsigned*)ray)[10 * N + i];
}
static void set_ray_tfar(struct RTCRayN* ray, unsigned N, unsigned i, float t) {
    ((float*)ray)[8 * N + i] = t;
}

// (t, geometry, primitive) order: a deterministic order under ties.
static int hit_before(const mh_hit* a, const mh_hit* b) {
    if (a->t != b->t) return a->t < b->t;
    if (a->geom != b->geom) return a->geom < b->geom;
    return a->prim < b->prim;
}

// Stream all-hits: every candidate recorded (up to cap; counted past it)
// and rejected.
static void gather_stream(const struct RTCFilterFunctionNArguments* args) {
    mh_stream_context* c = (mh_stream_context*)args->context;
    for (unsigned i = 0; i < args->N; i++) {
        if (args->valid[i] == 0) continue;
        unsigned id = ray_id(args->ray, args->N, i);
        unsigned n = c->counts[id];
        if (n < c->cap) {
            mh_hit* h = &c->out[id * c->cap + n];
            h->t = ray_tfar(args->ray, args->N, i);
            h->geom = hit_geom(args->hit, args->N, i);
            h->prim = hit_prim(args->hit, args->N, i);
        }
        c->counts[id] = n + 1;
        args->valid[i] = 0;
    }
}

// Stream N closest with culling: a sorted insertion into the ray's list of
// at most `keep`; rejected while the list has room (tfar stays), accepted
// with tfar = the N-th once it is full, so Embree prunes every node and
// triangle past it (Embree restores tfar for rejected hits only).
static void closest_stream(const struct RTCFilterFunctionNArguments* args) {
    mh_stream_context* c = (mh_stream_context*)args->context;
    for (unsigned i = 0; i < args->N; i++) {
        if (args->valid[i] == 0) continue;
        unsigned id = ray_id(args->ray, args->N, i);
        mh_hit* list = &c->out[id * c->cap];
        unsigned n = c->counts[id];
        mh_hit h;
        h.t = ray_tfar(args->ray, args->N, i);
        h.geom = hit_geom(args->hit, args->N, i);
        h.prim = hit_prim(args->hit, args->N, i);
        // A triangle Embree reports twice (robust mode may) counts once.
        int seen = 0;
        for (unsigned j = 0; j < n; j++) {
            if (list[j].geom == h.geom && list[j].prim == h.prim) seen = 1;
        }
        if (!seen && (n < c->keep || hit_before(&h, &list[n - 1]))) {
            unsigned j = n < c->keep ? n : n - 1;
            while (j > 0 && hit_before(&h, &list[j - 1])) {
                list[j] = list[j - 1];
                j--;
            }
            list[j] = h;
            if (n < c->keep) c->counts[id] = ++n;
        }
        if (n == c->keep) {
            set_ray_tfar(args->ray, args->N, i, list[n - 1].t);
        } else {
            args->valid[i] = 0;
        }
    }
}

mh_embree* mh_embree_new(void) {
    mh_embree* e = (mh_embree*)calloc(1, sizeof(mh_embree));
    if (!e) return NULL;
    e->device = rtcNewDevice(NULL);
    if (!e->device) {
        strncpy(e->error, "rtcNewDevice failed", sizeof(e->error) - 1);
        return e;
    }
    rtcSetDeviceErrorFunction(e->device, record_error, e);
    e->scene = rtcNewScene(e->device);
    rtcSetSceneFlags(e->scene, RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
    rtcSetSceneBuildQuality(e->scene, RTC_BUILD_QUALITY_MEDIUM);
    return e;
}

const char* mh_embree_error(const mh_embree* e) { return e->error[0] ? e->error : NULL; }

// One triangle mesh in world space; returns its geometry id.
unsigned mh_embree_add_mesh(mh_embree* e, const float* vertices, size_t nv,
                            const unsigned* indices, size_t nt) {
    RTCGeometry g = rtcNewGeometry(e->device, RTC_GEOMETRY_TYPE_TRIANGLE);
    float* v = (float*)rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                               3 * sizeof(float), nv);
    unsigned* t = (unsigned*)rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0,
                                                     RTC_FORMAT_UINT3, 3 * sizeof(unsigned), nt);
    if (!v || !t) {
        rtcReleaseGeometry(g);
        return RTC_INVALID_GEOMETRY_ID;
    }
    memcpy(v, vertices, 3 * sizeof(float) * nv);
    memcpy(t, indices, 3 * sizeof(unsigned) * nt);
    rtcCommitGeometry(g);
    unsigned id = rtcAttachGeometry(e->scene, g);
    rtcReleaseGeometry(g);
    return id;
}

void mh_embree_commit(mh_embree* e) { rtcCommitScene(e->scene); }

// A block of rays (8 floats each: origin, tnear, direction, tfar) through
// rtcIntersect1M. mode 0: first hit (Embree's own closest hit, no filter;
// counts 0 or 1); 1: every candidate; 2: the `keep` closest, culled. Hits
// of ray i at out[i * cap ..], their number in counts[i] (all-hits counts
// past cap). At most 256 rays per call.
void mh_embree_trace_block(const mh_embree* e, int mode, unsigned keep, const float* rays,
                           size_t n, mh_hit* out, size_t cap, unsigned* counts) {
    struct RTCRayHit rh[256];
    if (n > 256) n = 256;
    for (size_t i = 0; i < n; i++) {
        const float* r = rays + 8 * i;
        rh[i].ray.org_x = r[0];
        rh[i].ray.org_y = r[1];
        rh[i].ray.org_z = r[2];
        rh[i].ray.tnear = r[3];
        rh[i].ray.dir_x = r[4];
        rh[i].ray.dir_y = r[5];
        rh[i].ray.dir_z = r[6];
        rh[i].ray.tfar = r[7];
        rh[i].ray.time = 0.0f;
        rh[i].ray.mask = 0xffffffffu;
        rh[i].ray.id = (unsigned)i;
        rh[i].ray.flags = 0;
        rh[i].hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh[i].hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        counts[i] = 0;
    }
    mh_stream_context c;
    rtcInitIntersectContext(&c.ctx);
    c.ctx.filter = mode == 1 ? gather_stream : mode == 2 ? closest_stream : NULL;
    c.out = out;
    c.counts = counts;
    c.cap = cap;
    c.keep = keep < cap ? keep : (unsigned)cap;
    rtcIntersect1M(e->scene, &c.ctx, rh, (unsigned)n, sizeof(struct RTCRayHit));
    if (mode == 0) {
        for (size_t i = 0; i < n; i++) {
            if (rh[i].hit.geomID == RTC_INVALID_GEOMETRY_ID || cap == 0) continue;
            out[i * cap].t = rh[i].ray.tfar;
            out[i * cap].geom = rh[i].hit.geomID;
            out[i * cap].prim = rh[i].hit.primID;
            counts[i] = 1;
        }
    }
}

void mh_embree_free(mh_embree* e) {
    if (!e) return;
    if (e->scene) rtcReleaseScene(e->scene);
    if (e->device) rtcReleaseDevice(e->device);
    free(e);
}
