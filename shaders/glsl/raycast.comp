// Ray-cast pass over one whole-volume texture (docs/algorithms.md §9): the
// oracle the bricked pass is tested against. One invocation per pixel. Samples at
// global ray parameters t_k = k*ds inside [max(t_enter, 0), t_exit), exact
// trilinear reconstruction (or the texture unit's, HW_FILTER), transfer
// function in data units, opacity correction, optional Phong shading,
// front-to-back premultiplied compositing, early ray termination.
// The CPU reference (raytrace::integrator) implements the same rules.
#version 460
#extension GL_GOOGLE_include_directive : require
#include "raycast_params.glsl"

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

// Variants compiled per pipeline: effects not asked for cost nothing.
layout(constant_id = 0) const bool SHADING = false;
layout(constant_id = 1) const bool HW_FILTER = false;

layout(std140, set = 0, binding = 0) uniform Params { RaycastParams p; };
layout(set = 0, binding = 1) uniform sampler3D volume_tex;
layout(std430, set = 0, binding = 2) readonly buffer Tf { TfPoint points[]; };
layout(set = 0, binding = 3, rgba32f) uniform writeonly image2D out_image;
layout(std430, set = 0, binding = 4) buffer Counters { uint row_samples[]; };

#include "raycast_common.glsl"

float texel(ivec3 i) {
    return texelFetch(volume_tex, i, 0).r * p.box_lo.w + p.box_hi.w;
}

// Reconstructed value at continuous voxel coordinates u (integers at
// voxel centres), clamped to the grid of centres.
float sample_volume(vec3 u) {
    vec3 hi = vec3(p.dims.xyz) - 1.0;
    vec3 c = clamp(u, vec3(0.0), hi);
    if (HW_FILTER) {
        return texture(volume_tex, (c + 0.5) / vec3(p.dims.xyz)).r * p.box_lo.w + p.box_hi.w;
    }
    vec3 fl = floor(c);
    ivec3 i0 = ivec3(fl);
    ivec3 i1 = min(i0 + 1, ivec3(p.dims.xyz) - 1);
    vec3 f = c - fl;
    float c00 = lerp(texel(ivec3(i0.x, i0.y, i0.z)), texel(ivec3(i1.x, i0.y, i0.z)), f.x);
    float c10 = lerp(texel(ivec3(i0.x, i1.y, i0.z)), texel(ivec3(i1.x, i1.y, i0.z)), f.x);
    float c01 = lerp(texel(ivec3(i0.x, i0.y, i1.z)), texel(ivec3(i1.x, i0.y, i1.z)), f.x);
    float c11 = lerp(texel(ivec3(i0.x, i1.y, i1.z)), texel(ivec3(i1.x, i1.y, i1.z)), f.x);
    return lerp(lerp(c00, c10, f.y), lerp(c01, c11, f.y), f.z);
}

vec3 gradient(vec3 u) {
    return central_gradient(u);
}

void main() {
    uvec2 px = gl_GlobalInvocationID.xy;
    if (px.x >= p.image.x || px.y >= p.image.y) {
        return;
    }
    vec3 o;
    vec3 d;
    pixel_ray(px, o, d);

    vec4 acc = vec4(0.0);
    uint samples = 0u;
    float t_enter;
    float t_exit;
    if (clip(o, d, t_enter, t_exit)) {
        float ds = p.forward.w;
        float t0 = max(t_enter, 0.0);
        float k = ceil(t0 / ds);
        // A bound the loop never reaches when the host's range check holds.
        uint cap = uint(max(ceil((t_exit - t0) / ds), 0.0)) + 2u;
        for (uint n = 0u; n < cap; ++n) {
            float t = k * ds;
            if (t >= t_exit) {
                break;
            }
            k += 1.0;
            samples += 1u;
            vec3 u = (o + t * d - p.origin.xyz) / p.spacing.xyz;
            float v = sample_volume(u);
            if (isnan(v)) {
                continue;
            }
            vec4 c = transfer(v);
            float alpha = step_alpha(c.a);
            if (alpha <= 0.0) {
                continue;
            }
            vec3 rgb = c.rgb;
            if (SHADING) {
                rgb = shade(rgb, u, d);
            }
            float w = (1.0 - acc.a) * alpha;
            acc.rgb += w * rgb;
            acc.a += w;
            if (acc.a >= p.up.w) {
                break;
            }
        }
    }
    imageStore(out_image, ivec2(px), acc);
    atomicAdd(row_samples[px.y], samples);
}
