// Which 16x16-pixel cells of the image still hold a live ray (resume
// index not RAY_DONE) after a ray-cast pass: one bit per cell. The frame
// reads it (two passes later, so nothing waits) to leave out batches whose
// screen rectangle no live ray reaches: bricks behind opaque surfaces are
// never uploaded (ALGORITHMS.md §12).
#version 460
#extension GL_GOOGLE_include_directive : require
#include "brick_params.glsl"

layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;

layout(set = 0, binding = 0, r32ui) uniform readonly uimage2D resume;
layout(std430, set = 0, binding = 1) buffer Live { uint live[]; };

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
    }
}
