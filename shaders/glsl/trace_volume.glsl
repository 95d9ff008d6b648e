// The GPU tracer's volume samples (ALGORITHMS.md §14): the march of one
// ray through its samples k·Δs inside a resident cell, compositing front to
// back as the CPU tracer's kernel::march does for a scene of one volume
// without iso-surfaces or volume shadows. Classification, shading and the
// opacity correction are raycast_common.glsl's, so the tracer and the ray
// casters compute the same samples. Included by trace_walk.comp after
// trace_common.glsl.
#ifndef TRACE_VOLUME_GLSL
#define TRACE_VOLUME_GLSL
#include "raycast_params.glsl"

layout(std430, set = 0, binding = 15) buffer RayOrigins { RayOrigin origin_of[]; };
layout(std430, set = 0, binding = 16) buffer RayShades { RayShade shade_of[]; };
// The volume: box (box_lo/hi), voxel placement, step (forward.w), opacity
// exponent (right.w), shading and the transfer function's size.
layout(std430, set = 0, binding = 17) readonly buffer VolumeParams { RaycastParams vp; };
layout(std430, set = 0, binding = 18) readonly buffer TfPoints { TfPoint points[]; };
layout(std430, set = 0, binding = 19) readonly buffer Values { float values[]; };

// raycast_common.glsl reads its parameters as `p`, which is the tracer's
// here: its functions are compiled against the volume's instead.
#define p vp
#include "raycast_common.glsl"
#undef p

float value_at(uint x, uint y, uint z) {
    return values[(z * vp.dims.y + y) * vp.dims.x + x];
}

// Exact trilinear value at voxel coordinates u, clamped to the grid of
// voxel centres (a port of Reference::sample).
float sample_volume(vec3 u) {
    uvec3 i0, i1;
    vec3 f;
    for (uint a = 0u; a < 3u; a++) {
        float hi = float(vp.dims[a] - 1u);
        float c = clamp(u[a], 0.0, hi);
        float fl = floor(c);
        i0[a] = uint(fl);
        i1[a] = min(i0[a] + 1u, vp.dims[a] - 1u);
        precise float fr = c - fl;
        f[a] = fr;
    }
    float c00 = lerp(value_at(i0.x, i0.y, i0.z), value_at(i1.x, i0.y, i0.z), f.x);
    float c10 = lerp(value_at(i0.x, i1.y, i0.z), value_at(i1.x, i1.y, i0.z), f.x);
    float c01 = lerp(value_at(i0.x, i0.y, i1.z), value_at(i1.x, i0.y, i1.z), f.x);
    float c11 = lerp(value_at(i0.x, i1.y, i1.z), value_at(i1.x, i1.y, i1.z), f.x);
    return lerp(lerp(c00, c10, f.y), lerp(c01, c11, f.y), f.z);
}

vec3 gradient(vec3 u) {
    return central_gradient(u);
}

// The closed volume box grown by 10⁻⁵ of its size (kernel::inside).
bool in_volume(vec3 q) {
    vec3 lo = vp.box_lo.xyz, hi = vp.box_hi.xyz;
    vec3 e = hi - lo;
    float tol = 1e-5 * max(max(e.x, e.y), e.z);
    return all(greaterThanEqual(q, lo - tol)) && all(lessThanEqual(q, hi + tol));
}

// Takes ray s's samples with k·Δs < end; true when it became opaque
// enough (early termination: the ray is done).
bool march_volume(uint s, float end, bool shading) {
    RayOrigin o = origin_of[s];
    vec3 org = o.origin.xyz;
    vec3 dir = walk[s].dir.xyz;
    float alpha = o.ends.y;
    float stop = o.ends.z;
    vec3 color = shade_of[s].color.xyz;
    uint64_t k = uint64_t(ids[s].b.z) | (uint64_t(ids[s].b.w) << 32);
    float step = vp.forward.w;
    bool done = false;
    for (;;) {
        precise float t = float(k) * step;
        if (t >= end) {
            break;
        }
        k += 1ul;
        precise vec3 q = org + t * dir;
        if (in_volume(q)) {
            precise vec3 u = (q - vp.origin.xyz) / vp.spacing.xyz;
            float v = sample_volume(u);
            if (!isnan(v)) {
                vec4 c = transfer(v);
                float a = step_alpha(c.a);
                if (a > 0.0) {
                    vec3 rgb = shading ? shade(c.rgb, u, dir) : c.rgb;
                    precise float w = (1.0 - alpha) * a;
                    precise vec3 e = w * rgb;
                    color += e;
                    alpha += w;
                }
            }
        }
        if (alpha >= stop) {
            done = true;
            break;
        }
    }
    origin_of[s].ends.y = alpha;
    shade_of[s].color.xyz = color;
    ids[s].b.zw = uvec2(uint(k), uint(k >> 32));
    return done;
}

#endif
