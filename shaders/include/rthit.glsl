// rthit.glsl: the candidate or closest hit of a ray tracing hit stage, in
// the caller's ids. `bary` is the stage's hitAttributeEXT. Included after
// multihit.glsl by the any-hit and closest-hit shaders.
Hit driver_hit(vec2 bary) {
    Hit h;
    h.t = gl_HitTEXT;
    h.prim = uint(gl_PrimitiveID);
    h.geom = uint(gl_GeometryIndexEXT);
    h.inst = uint(gl_InstanceCustomIndexEXT);
#ifdef BARY_ON
    h.bary = bary;
#endif
    return caller_ids(h);
}
