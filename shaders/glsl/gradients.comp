// Precomputed gradients (GRADIENT_PRECOMPUTED): for every texel of the
// slots just uploaded, the central differences of the brick's voxels in
// texel units, (v(i+1) - v(i-1)) / 2 per axis, into an RGBA16F atlas with
// the same slot layout. Texels on a record's outer face use the nearest
// inner neighbour; the bricked pass never reads them (samples owned by a
// tile interpolate record texels 1..P+2 only).
#version 460
#extension GL_GOOGLE_include_directive : require
#include "brick_params.glsl"

layout(local_size_x = 4, local_size_y = 4, local_size_z = 4) in;

layout(std140, set = 0, binding = 0) uniform Bricks { BrickParams q; };
layout(set = 0, binding = 1) uniform sampler3D atlas;
layout(set = 0, binding = 2, rgba16f) uniform writeonly image3D gradients;
layout(std430, set = 0, binding = 3) readonly buffer Slots { uint slots[]; };

void main() {
    uint side = q.atlas.w;
    uint groups = (side + 3u) / 4u;
    uint n = gl_WorkGroupID.z / groups;
    uvec3 r = uvec3(gl_GlobalInvocationID.xy, gl_GlobalInvocationID.z - n * groups * 4u);
    if (any(greaterThanEqual(r, uvec3(side)))) {
        return;
    }
    uint slot = slots[n];
    ivec3 lo = ivec3(uvec3(slot % q.atlas.x, (slot / q.atlas.x) % q.atlas.y, slot / (q.atlas.x * q.atlas.y)) * side);
    ivec3 i = ivec3(r);
    ivec3 last = ivec3(side - 1u);
    vec3 g;
    for (int a = 0; a < 3; ++a) {
        ivec3 e = ivec3(0);
        e[a] = 1;
        float hi = texelFetch(atlas, lo + clamp(i + e, ivec3(0), last), 0).r;
        float lo_v = texelFetch(atlas, lo + clamp(i - e, ivec3(0), last), 0).r;
        g[a] = 0.5 * (hi - lo_v);
    }
    imageStore(gradients, lo + i, vec4(g, 0.0));
}
