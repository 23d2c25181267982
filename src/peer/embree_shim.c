// A small C shim over Embree 3 for multihit's peer comparison
// (src/peer/embree.rs): every triangle a ray meets, through an intersection
// filter that records each candidate and rejects it, so traversal goes on
// (Embree's all-hits idiom, as its next_hit tutorial's single pass).
// Robust (watertight) mode. Built only with the `embree` feature.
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

// The intersect context with the ray's output behind it: Embree hands the
// filter the context pointer it was given.
typedef struct {
    struct RTCIntersectContext ctx;
    mh_hit* out;
    size_t cap;
    size_t n;
} mh_context;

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

static void gather(const struct RTCFilterFunctionNArguments* args) {
    mh_context* c = (mh_context*)args->context;
    for (unsigned i = 0; i < args->N; i++) {
        if (args->valid[i] == 0) continue;
        mh_hit h;
        h.t = ray_tfar(args->ray, args->N, i);
        h.geom = hit_geom(args->hit, args->N, i);
        h.prim = hit_prim(args->hit, args->N, i);
        if (c->n < c->cap) c->out[c->n] = h;
        c->n++;
        args->valid[i] = 0;  // reject: traversal goes on with tfar unchanged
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
    rtcSetSceneFlags(e->scene, RTC_SCENE_FLAG_ROBUST);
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
    rtcSetGeometryIntersectFilterFunction(g, gather);
    rtcCommitGeometry(g);
    unsigned id = rtcAttachGeometry(e->scene, g);
    rtcReleaseGeometry(g);
    return id;
}

void mh_embree_commit(mh_embree* e) { rtcCommitScene(e->scene); }

// Every candidate of one ray in [tnear, tfar], in Embree's order; writes
// up to `cap` and returns how many there were.
size_t mh_embree_all_hits(const mh_embree* e, const float org[3], const float dir[3],
                          float tnear, float tfar, mh_hit* out, size_t cap) {
    mh_context c;
    rtcInitIntersectContext(&c.ctx);
    c.out = out;
    c.cap = cap;
    c.n = 0;
    struct RTCRayHit rh;
    rh.ray.org_x = org[0];
    rh.ray.org_y = org[1];
    rh.ray.org_z = org[2];
    rh.ray.dir_x = dir[0];
    rh.ray.dir_y = dir[1];
    rh.ray.dir_z = dir[2];
    rh.ray.tnear = tnear;
    rh.ray.tfar = tfar;
    rh.ray.time = 0.0f;
    rh.ray.mask = 0xffffffffu;
    rh.ray.id = 0;
    rh.ray.flags = 0;
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(e->scene, &c.ctx, &rh);
    return c.n;
}

void mh_embree_free(mh_embree* e) {
    if (!e) return;
    if (e->scene) rtcReleaseScene(e->scene);
    if (e->device) rtcReleaseDevice(e->device);
    free(e);
}
