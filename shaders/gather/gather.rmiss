#version 460
// Miss: nothing to do; gathering and first-hit state lives in the payload.
#extension GL_EXT_ray_tracing : require

void main() {}
