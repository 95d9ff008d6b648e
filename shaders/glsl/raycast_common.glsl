// Shared by the ray-cast passes (whole-volume oracle and bricked): the
// math of docs/algorithms.md §9 that must be identical in both, so that
// bricked = single texture on the exact path. The including shader
// declares `p` (RaycastParams), `points[]` (TfPoint, or TF_POINT) and defines
// `sample_volume` and `gradient` (`central_gradient` on the exact path).
#ifndef RAYCAST_COMMON_GLSL
#define RAYCAST_COMMON_GLSL

float sample_volume(vec3 u);
vec3 gradient(vec3 u);

// Transfer-function point i; an includer holding several functions in one
// buffer defines its own.
#ifndef TF_POINT
#define TF_POINT(i) points[i]
#endif

// a*(1-t) + b*t, spelled out so that no driver's mix() formula can
// overflow for large finite values (the CPU reference uses the same).
float lerp(float a, float b, float t) {
    return a * (1.0 - t) + b * t;
}

// Piecewise-linear transfer function: i is the first point whose value
// exceeds v; ends clamp; NaN is transparent (checked by the caller).
vec4 transfer(float v) {
    uint n = p.dims.w;
    if (v < TF_POINT(0u).value.x) {
        return TF_POINT(0u).rgba;
    }
    for (uint i = 1u; i < n; ++i) {
        if (v < TF_POINT(i).value.x) {
            TfPoint a = TF_POINT(i - 1u);
            TfPoint b = TF_POINT(i);
            float t = (v - a.value.x) / (b.value.x - a.value.x);
            return a.rgba + t * (b.rgba - a.rgba);
        }
    }
    return TF_POINT(n - 1u).rgba;
}

// Central differences of the reconstructed field, data units per world unit.
vec3 central_gradient(vec3 u) {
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

// Cuts [t0, t1] to the closed box [lo, hi]; a zero direction component
// never divides.
bool box_cut(vec3 lo, vec3 hi, vec3 o, vec3 d, inout float t0, inout float t1) {
    for (int a = 0; a < 3; ++a) {
        if (d[a] == 0.0) {
            if (o[a] < lo[a] || o[a] > hi[a]) {
                return false;
            }
        } else {
            float ta = (lo[a] - o[a]) / d[a];
            float tb = (hi[a] - o[a]) / d[a];
            t0 = max(t0, min(ta, tb));
            t1 = min(t1, max(ta, tb));
        }
    }
    return t0 <= t1;
}

// The ray's interval inside the volume box and what the frame's clip keeps
// (a box, and the half-space n·x <= d): every pass cuts here, so samples
// outside are never taken. The CPU's own version is `Clip::cut`.
bool clip(vec3 o, vec3 d, out float t0, out float t1) {
    t0 = -1.0 / 0.0;
    t1 = 1.0 / 0.0;
    if (!box_cut(p.box_lo.xyz, p.box_hi.xyz, o, d, t0, t1)) {
        return false;
    }
    if (p.clip_lo.w > 0.5 && !box_cut(p.clip_lo.xyz, p.clip_hi.xyz, o, d, t0, t1)) {
        return false;
    }
    if (p.clip_hi.w > 0.5) {
        float nd = dot(p.clip_plane.xyz, d);
        float at = p.clip_plane.w - dot(p.clip_plane.xyz, o);
        if (nd > 0.0) {
            t1 = min(t1, at / nd);
        } else if (nd < 0.0) {
            t0 = max(t0, at / nd);
        } else if (at < 0.0) {
            return false;
        }
    }
    return t0 <= t1;
}

// The ray of pixel px: origin and unit direction.
void pixel_ray(uvec2 px, out vec3 o, out vec3 d) {
    float sx = 2.0 * (float(px.x) + 0.5) / float(p.image.x) - 1.0;
    float sy = 1.0 - 2.0 * (float(px.y) + 0.5) / float(p.image.y);
    if (p.eye.w > 0.5) {
        o = p.eye.xyz;
        d = normalize(p.forward.xyz + sx * p.right.xyz + sy * p.up.xyz);
    } else {
        o = p.eye.xyz + sx * p.right.xyz + sy * p.up.xyz;
        d = p.forward.xyz;
    }
}

// Step-corrected opacity of TF opacity a.
float step_alpha(float a) {
    return a >= 1.0 ? 1.0 : 1.0 - pow(1.0 - a, p.right.w);
}

#endif
