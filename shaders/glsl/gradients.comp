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

// Atlases of the pool (see raycast_bricked.comp): a slot's atlas and its
// gradient atlas are chosen by a switch on the slot's atlas bits.
layout(constant_id = 0) const uint ATLASES = 1u;

layout(std140, set = 0, binding = 0) uniform Bricks { BrickParams q; };
layout(set = 0, binding = 1) uniform sampler3D atlas;
layout(set = 0, binding = 2, rgba16f) uniform writeonly image3D gradients;
layout(std430, set = 0, binding = 3) readonly buffer Slots { uint slots[]; };
layout(set = 0, binding = 4) uniform sampler3D atlas1;
layout(set = 0, binding = 5) uniform sampler3D atlas2;
layout(set = 0, binding = 6) uniform sampler3D atlas3;
layout(set = 0, binding = 7) uniform sampler3D atlas4;
layout(set = 0, binding = 8) uniform sampler3D atlas5;
layout(set = 0, binding = 9) uniform sampler3D atlas6;
layout(set = 0, binding = 10) uniform sampler3D atlas7;
layout(set = 0, binding = 11, rgba16f) uniform writeonly image3D gradients1;
layout(set = 0, binding = 12, rgba16f) uniform writeonly image3D gradients2;
layout(set = 0, binding = 13, rgba16f) uniform writeonly image3D gradients3;
layout(set = 0, binding = 14, rgba16f) uniform writeonly image3D gradients4;
layout(set = 0, binding = 15, rgba16f) uniform writeonly image3D gradients5;
layout(set = 0, binding = 16, rgba16f) uniform writeonly image3D gradients6;
layout(set = 0, binding = 17, rgba16f) uniform writeonly image3D gradients7;

float fetch(uint a, ivec3 i) {
    switch (ATLASES == 1u ? 0u : a) {
    case 1u: return texelFetch(atlas1, i, 0).r;
    case 2u: return texelFetch(atlas2, i, 0).r;
    case 3u: return texelFetch(atlas3, i, 0).r;
    case 4u: return texelFetch(atlas4, i, 0).r;
    case 5u: return texelFetch(atlas5, i, 0).r;
    case 6u: return texelFetch(atlas6, i, 0).r;
    case 7u: return texelFetch(atlas7, i, 0).r;
    default: return texelFetch(atlas, i, 0).r;
    }
}

void store(uint a, ivec3 i, vec4 g) {
    switch (ATLASES == 1u ? 0u : a) {
    case 1u: imageStore(gradients1, i, g); break;
    case 2u: imageStore(gradients2, i, g); break;
    case 3u: imageStore(gradients3, i, g); break;
    case 4u: imageStore(gradients4, i, g); break;
    case 5u: imageStore(gradients5, i, g); break;
    case 6u: imageStore(gradients6, i, g); break;
    case 7u: imageStore(gradients7, i, g); break;
    default: imageStore(gradients, i, g); break;
    }
}

void main() {
    uint side = q.atlas.w;
    uint groups = (side + 3u) / 4u;
    uint n = gl_WorkGroupID.z / groups;
    uvec3 r = uvec3(gl_GlobalInvocationID.xy, gl_GlobalInvocationID.z - n * groups * 4u);
    if (any(greaterThanEqual(r, uvec3(side)))) {
        return;
    }
    uint atlas_index = slots[n] >> PAGE_ATLAS_SHIFT;
    uint slot = slots[n] & PAGE_LOCAL_SLOT;
    ivec3 lo = ivec3(uvec3(slot % q.atlas.x, (slot / q.atlas.x) % q.atlas.y, slot / (q.atlas.x * q.atlas.y)) * side);
    ivec3 i = ivec3(r);
    ivec3 last = ivec3(side - 1u);
    vec3 g;
    for (int a = 0; a < 3; ++a) {
        ivec3 e = ivec3(0);
        e[a] = 1;
        float hi = fetch(atlas_index, lo + clamp(i + e, ivec3(0), last));
        float lo_v = fetch(atlas_index, lo + clamp(i - e, ivec3(0), last));
        g[a] = 0.5 * (hi - lo_v);
    }
    store(atlas_index, lo + i, vec4(g, 0.0));
}
