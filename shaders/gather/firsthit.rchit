#version 460
// Closest-hit of the first-hit baseline: hand the hit back to ray generation.
#extension GL_EXT_ray_tracing : require
#define HIT_MEMORY shadercallcoherent
#include "multihit.glsl"
#include "rthit.glsl"

layout(location = 0) rayPayloadInEXT Hit closest;
hitAttributeEXT vec2 attribs;

void main() {
    closest = driver_hit(attribs);
}
