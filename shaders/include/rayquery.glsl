// rayquery.glsl: reading a hit record out of a ray query (candidate or
// committed), shared by the ray-query entry points.
#ifdef BARY_ON
#define RQ_BARY(h, q, c) h.bary = rayQueryGetIntersectionBarycentricsEXT(q, c)
#else
#define RQ_BARY(h, q, c)
#endif
#define RQ_HIT(h, q, c)                                                    \
    h.t = rayQueryGetIntersectionTEXT(q, c);                               \
    h.prim = uint(rayQueryGetIntersectionPrimitiveIndexEXT(q, c));         \
    h.geom = uint(rayQueryGetIntersectionGeometryIndexEXT(q, c));          \
    h.inst = uint(rayQueryGetIntersectionInstanceCustomIndexEXT(q, c));    \
    RQ_BARY(h, q, c);                                                      \
    h = caller_ids(h)
