// Ray-cast pass (ALGORITHMS.md §9): one invocation per pixel. Samples at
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

// a*(1-t) + b*t, spelled out so that no driver's mix() formula can
// overflow for large finite values (the CPU reference uses the same).
float lerp(float a, float b, float t) {
    return a * (1.0 - t) + b * t;
}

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

// Piecewise-linear transfer function: i is the first point whose value
// exceeds v; ends clamp; NaN is transparent (checked by the caller).
vec4 transfer(float v) {
    uint n = p.dims.w;
    if (v < points[0].value.x) {
        return points[0].rgba;
    }
    for (uint i = 1u; i < n; ++i) {
        if (v < points[i].value.x) {
            TfPoint a = points[i - 1u];
            TfPoint b = points[i];
            float t = (v - a.value.x) / (b.value.x - a.value.x);
            return a.rgba + t * (b.rgba - a.rgba);
        }
    }
    return points[n - 1u].rgba;
}

vec3 gradient(vec3 u) {
    vec3 g;
    g.x = (sample_volume(u + vec3(1, 0, 0)) - sample_volume(u - vec3(1, 0, 0))) / (2.0 * p.spacing.x);
    g.y = (sample_volume(u + vec3(0, 1, 0)) - sample_volume(u - vec3(0, 1, 0))) / (2.0 * p.spacing.y);
    g.z = (sample_volume(u + vec3(0, 0, 1)) - sample_volume(u - vec3(0, 0, 1))) / (2.0 * p.spacing.z);
    return g;
}

// Two-sided Phong with a headlight; zero or non-finite gradient: ambient only.
vec3 shade(vec3 c, vec3 u, vec3 dir) {
    vec3 g = gradient(u);
    float len = length(g);
    bool finite = !(isnan(len) || isinf(len));
    if (!finite || len < p.spacing.w) {
        return clamp(c * p.phong.x, 0.0, 1.0);
    }
    float ndl = min(abs(dot(g, dir) / len), 1.0);
    float spec = p.phong.z * pow(ndl, p.phong.w);
    return clamp(c * (p.phong.x + p.phong.y * ndl) + spec, 0.0, 1.0);
}

// Closed-box clip; a zero direction component never divides.
bool clip(vec3 o, vec3 d, out float t0, out float t1) {
    t0 = -1.0 / 0.0;
    t1 = 1.0 / 0.0;
    for (int a = 0; a < 3; ++a) {
        if (d[a] == 0.0) {
            if (o[a] < p.box_lo[a] || o[a] > p.box_hi[a]) {
                return false;
            }
        } else {
            float ta = (p.box_lo[a] - o[a]) / d[a];
            float tb = (p.box_hi[a] - o[a]) / d[a];
            t0 = max(t0, min(ta, tb));
            t1 = min(t1, max(ta, tb));
        }
    }
    return t0 <= t1;
}

void main() {
    uvec2 px = gl_GlobalInvocationID.xy;
    if (px.x >= p.image.x || px.y >= p.image.y) {
        return;
    }
    float sx = 2.0 * (float(px.x) + 0.5) / float(p.image.x) - 1.0;
    float sy = 1.0 - 2.0 * (float(px.y) + 0.5) / float(p.image.y);
    vec3 o;
    vec3 d;
    if (p.eye.w > 0.5) {
        o = p.eye.xyz;
        d = normalize(p.forward.xyz + sx * p.right.xyz + sy * p.up.xyz);
    } else {
        o = p.eye.xyz + sx * p.right.xyz + sy * p.up.xyz;
        d = p.forward.xyz;
    }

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
            float alpha = c.a >= 1.0 ? 1.0 : 1.0 - pow(1.0 - c.a, p.right.w);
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
