// Which 16x16-pixel cells of the image still hold a live ray (resume
// index not RAY_DONE) after a ray-cast pass: one bit per cell. A live cell
// that meets the next pass's screen rectangle turns that pass's indirect
// dispatch on (it is 0 groups until then), so a pass no live ray reaches
// is skipped on the GPU, in the same frame. The host reads the bits when
// they are already there (nothing waits) to leave out later batches'
// uploads: bricks behind opaque surfaces need not be uploaded.
#version 460
#extension GL_GOOGLE_include_directive : require
#include "brick_params.glsl"

layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;

layout(set = 0, binding = 0, r32ui) uniform readonly uimage2D resume;
layout(std430, set = 0, binding = 1) buffer Live { uint live[]; };
// The next pass's header in the page buffer (see raycast_bricked.comp).
layout(std430, set = 0, binding = 2) readonly buffer Next {
    uvec4 next_rect;
    uvec4 next_info;  // x: its index, z, w: its groups
};
// Per pass: its VkDispatchIndirectCommand (x, y, z) and a pad.
layout(std430, set = 0, binding = 3) buffer Args { uint args[]; };

void main() {
    ivec2 px = ivec2(gl_GlobalInvocationID.xy);
    ivec2 size = imageSize(resume);
    if (px.x >= size.x || px.y >= size.y) {
        return;
    }
    if (imageLoad(resume, px).r != RAY_DONE) {
        uint cells_x = (uint(size.x) + 15u) / 16u;
        uint cell = gl_WorkGroupID.y * cells_x + gl_WorkGroupID.x;
        atomicOr(live[cell >> 5], 1u << (cell & 31u));
        uvec2 lo = gl_WorkGroupID.xy * 16u;
        if (all(lessThan(lo, next_rect.zw)) && all(greaterThan(lo + 16u, next_rect.xy))) {
            uint at = next_info.x * 4u;
            atomicMax(args[at], next_info.z);
            atomicMax(args[at + 1u], next_info.w);
            atomicMax(args[at + 2u], 1u);
        }
    }
}
