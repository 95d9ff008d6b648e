// The GPU tracer's volume samples (docs/algorithms.md §14): the march of one
// ray through its samples k·Δs inside a resident cell, compositing front to
// back over every volume whose box holds the sample, in volume order, as
// the CPU tracer's kernel::march does (shadow rays only attenuate: no
// colour, no shading). Classification, shading and the opacity correction
// are raycast_common.glsl's, so the tracer and the ray casters compute the
// same samples. A ray other than a shadow ray stops at a declared
// iso-surface crossing (the last sample value per volume is in the ray
// record). In a volume with volume shadows a visible sample keeps only its
// ambient share and asks for a shadow ray per shadow-casting light
// (kernel::sample_shadows), in request slots reserved before the sample;
// when the batch's wave of requests is full the ray stops before the
// sample and resumes in the next batch. Included by trace_walk.comp after
// trace_scene.glsl.
#ifndef TRACE_VOLUME_GLSL
#define TRACE_VOLUME_GLSL
#include "raycast_params.glsl"

// Per volume: box (box_lo/hi), voxel placement, step (forward.w), opacity
// exponent (right.w), shading and the transfer function's size; image.xyz:
// its 8³ blocks per axis (0: none), image.w: SKIP_EMPTY | PASS_EMPTY (the
// same for all). TF points, values and blocks of all volumes back to back
// (VolumeSpan gives each volume's first).
layout(std430, set = 0, binding = 17) readonly buffer VolumeParams { RaycastParams vols[]; };
layout(std430, set = 0, binding = 18) readonly buffer TfPoints { TfPoint tf_all[]; };
// The cell pool: per volume, K slots each holding one cell's region of
// voxels (trace/cells.rs); `resident` says where the resident cell's
// region of each volume is: first voxel and slot offset, then its size.
layout(std430, set = 0, binding = 19) readonly buffer Values { float values[]; };
layout(std430, set = 0, binding = 29) readonly buffer Resident { uvec4 resident[2 * MAX_VOLUMES]; };
// Per 8³ block (x fastest): 1 when no sample in it can be visible.
layout(std430, set = 0, binding = 20) readonly buffer Blocks { uint block_empty[]; };

const uint SKIP_EMPTY = 1u; // jump over empty blocks while marching
const uint PASS_EMPTY = 2u; // pass through cells whose samples are all empty
const uint BLOCK = 8u;
const uint MARCH_REACHED = 0u;    // every sample before the end taken
const uint MARCH_TERMINATED = 1u; // opaque enough: early termination
const uint MARCH_ISO = 2u;        // crossed a declared iso-surface
const uint MARCH_WAVE = 3u;       // stopped before a sample: the wave of shadow requests is full
// Sets volume-sample shadow rays' ids apart (kernel::VOLUME_SHADOW_SALT).
const uint64_t VOLUME_SHADOW_SALT = 0x8000000000000000UL;

// Where a march stopped at an iso-surface: volume, parameter, and whether
// the value rises along the ray there.
struct IsoCrossing {
    uint vol;
    float t;
    bool entering;
};

// The volume the functions below read (raycast_common.glsl's `p`, too).
uint cv = 0u;
// A voxel outside the resident cell's region was read (must never be).
bool missed = false;
#define vp vols[cv]
#define TF_POINT(i) tf_all[span[cv].off.x + (i)]
#define p vp
#include "raycast_common.glsl"
#undef p

// Exact trilinear value at voxel coordinates u, clamped to the grid of
// voxel centres (a port of Reference::sample), read from the resident
// cell's region of volume cv: its 2×2×2 voxels are checked against the
// region once.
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
    uvec4 o = resident[2u * cv];
    uvec3 n = resident[2u * cv + 1u].xyz;
    uvec3 l0 = i0 - o.xyz; // below the region: wraps above it
    uvec3 l1 = i1 - o.xyz;
    // Outside the region: noted (trace_one counts it once per ray step)
    // and read clamped into it, without a branch on the hot path.
    missed = missed || any(greaterThanEqual(l0, n)) || any(greaterThanEqual(l1, n));
    l0 = min(l0, n - 1u);
    l1 = min(l1, n - 1u);
    uint base = span[cv].off.y + o.w;
    uint sy = n.x;
    uint sz = n.x * n.y;
    uint x0 = l0.x;
    uint x1 = l1.x;
    uint r00 = base + l0.z * sz + l0.y * sy;
    uint r10 = base + l0.z * sz + l1.y * sy;
    uint r01 = base + l1.z * sz + l0.y * sy;
    uint r11 = base + l1.z * sz + l1.y * sy;
    float c00 = lerp(values[r00 + x0], values[r00 + x1], f.x);
    float c10 = lerp(values[r10 + x0], values[r10 + x1], f.x);
    float c01 = lerp(values[r01 + x0], values[r01 + x1], f.x);
    float c11 = lerp(values[r11 + x0], values[r11 + x1], f.x);
    return lerp(lerp(c00, c10, f.y), lerp(c01, c11, f.y), f.z);
}

vec3 gradient(vec3 u) {
    return central_gradient(u);
}

// The volume box grown by 10⁻⁵ of its size (kernel::tolerant).
void tolerant_box(out vec3 lo, out vec3 hi) {
    vec3 e = vp.box_hi.xyz - vp.box_lo.xyz;
    precise float tol = 1e-5 * max(max(e.x, e.y), e.z);
    precise vec3 l = vp.box_lo.xyz - tol;
    precise vec3 h = vp.box_hi.xyz + tol;
    lo = l;
    hi = h;
}

// The closed tolerant box holds q (kernel::inside).
bool in_volume(vec3 q) {
    vec3 lo, hi;
    tolerant_box(lo, hi);
    return all(greaterThanEqual(q, lo)) && all(lessThanEqual(q, hi));
}

// The volume takes a sample at q: inside its tolerant box and kept by its
// clip (SceneVolume::keeps; a box and a plane in RaycastParams' clip
// fields). Empty-space skipping asks the box alone (in_volume).
bool keeps(vec3 q) {
    if (!in_volume(q)) {
        return false;
    }
    if (vp.clip_lo.w > 0.5
        && (any(lessThan(q, vp.clip_lo.xyz)) || any(greaterThan(q, vp.clip_hi.xyz)))) {
        return false;
    }
    return !(vp.clip_hi.w > 0.5 && dot(vp.clip_plane.xyz, q) > vp.clip_plane.w);
}

// The parameter of sample k (ray::sample_t).
float sample_at(uint64_t k) {
    precise float t = float(k) * sh.misc.z;
    return t;
}

// The first sample index ≥ from whose parameter is ≥ t (ray::
// first_sample_from): an estimate, then exact steps to the unique answer.
uint64_t first_sample_from(uint64_t from, float t) {
    if (isnan(t) || sample_at(from) >= t) {
        return from;
    }
    uint64_t k = max(uint64_t(max(ceil(t / sh.misc.z), 0.0)), from);
    while (k > from && sample_at(k - 1ul) >= t) {
        k -= 1ul;
    }
    while (sample_at(k) < t) {
        k += 1ul;
    }
    return k;
}

// Aabb::clip: the parameters where the ray meets the closed box.
bool box_clip(vec3 lo, vec3 hi, vec3 o, vec3 d, out float t0, out float t1) {
    t0 = -1.0 / 0.0;
    t1 = 1.0 / 0.0;
    for (uint a = 0u; a < 3u; a++) {
        if (d[a] == 0.0) {
            if (o[a] < lo[a] || o[a] > hi[a]) {
                return false;
            }
        } else {
            precise float ta = (lo[a] - o[a]) / d[a];
            precise float tb = (hi[a] - o[a]) / d[a];
            t0 = max(t0, min(ta, tb));
            t1 = min(t1, max(ta, tb));
        }
    }
    return t0 <= t1;
}

// EmptyBlocks::empty_until: when q lies in an empty block, where the ray
// leaves that block.
bool empty_until(vec3 o, vec3 d, vec3 q, out float t_exit) {
    t_exit = 1.0 / 0.0;
    uvec3 n = vp.image.xyz;
    if (n.x == 0u) {
        return false;
    }
    precise vec3 u = (q - vp.origin.xyz) / vp.spacing.xyz;
    uvec3 b;
    for (uint a = 0u; a < 3u; a++) {
        b[a] = min(uint(max(u[a], 0.0) / float(BLOCK)), n[a] - 1u);
    }
    if (block_empty[span[cv].off.z + (b.z * n.y + b.y) * n.x + b.x] == 0u) {
        return false;
    }
    for (uint a = 0u; a < 3u; a++) {
        if (d[a] == 0.0) {
            continue;
        }
        float face;
        if (d[a] > 0.0) {
            face = b[a] + 1u == n[a] ? float(vp.dims[a]) - 0.5 : float((b[a] + 1u) * BLOCK);
        } else {
            face = b[a] == 0u ? -0.5 : float(b[a] * BLOCK);
        }
        precise float w = vp.origin[a] + face * vp.spacing[a];
        precise float te = (w - o[a]) / d[a];
        t_exit = min(t_exit, te);
    }
    return true;
}

// skip::empty_run: when every volume holding the sample at t (point q)
// is in an empty block there, the parameter up to which samples stay
// empty — the nearest block exit, or a little before another volume's box
// begins.
bool empty_run(vec3 o, vec3 d, float t, vec3 q, out float run) {
    precise float margin = 1e-4 * abs(t) + 1e-3 * sh.misc.z;
    run = 1.0 / 0.0;
    for (cv = 0u; cv < VOLUMES; cv++) {
        if (in_volume(q)) {
            float te;
            if (!empty_until(o, d, q, te)) {
                return false;
            }
            run = min(run, te);
        } else {
            vec3 lo, hi;
            tolerant_box(lo, hi);
            float t0, t1;
            if (box_clip(lo, hi, o, d, t0, t1) && t0 > t && t0 <= t1) {
                precise float before = t0 - margin;
                run = min(run, before);
            }
        }
    }
    return true;
}

// The last sample values of the iso-surface volumes after samples up to
// (not including) index k were skipped: as if the last one was taken
// (skip::skip_empty).
void skipped_to(vec3 org, vec3 dir, uint64_t k, inout vec4 prev) {
    precise vec3 q = org + sample_at(k - 1ul) * dir;
    for (cv = 0u; cv < VOLUMES; cv++) {
        if (ISO && span[cv].iso.z != 0.0) {
            precise vec3 u = (q - vp.origin.xyz) / vp.spacing.xyz;
            prev[cv] = keeps(q) ? sample_volume(u) : uintBitsToFloat(0x7fc00000u);
        }
    }
}

// kernel::sample_shadows: the light of a visible sample (colour
// `emitted`, the ray in slot s, the sample index k after it) with volume
// shadows — split per channel in proportion to the ambient term and each
// light's colour; the ambient share (and that of lights casting no
// shadow) stays on the ray, each shadow-casting light's share is asked
// for as a shadow ray from the sample, in the request slots from `base`.
void sample_shadows(uint s, vec3 q, vec3 emitted, uint64_t k, uint base, inout uint used,
                    inout vec3 color) {
    vec3 ambient = vec3(sh.background.w);
    vec3 total = ambient;
    for (uint j = 0u; j < sh.counts.y; j++) {
        total += lights[j].color.xyz;
    }
    bvec3 dark = lessThanEqual(total, vec3(0.0));
    vec3 split = mix(emitted / total, vec3(0.0), dark);
    color += mix(split * ambient, emitted, dark);
    vec3 weight = shade_of[s].weight.xyz;
    uint64_t sid = child_id(ray_id(s), VOLUME_SHADOW_SALT | k);
    for (uint j = 0u; j < sh.counts.y; j++) {
        SceneLight light = lights[j];
        vec3 share = split * light.color.xyz;
        vec3 contrib = weight * share;
        if (light.color.w < 0.5 || max(max(contrib.x, contrib.y), contrib.z) <= 0.0) {
            color += share;
            continue;
        }
        vec3 l;
        float dist;
        if (light.at.w > 0.5) {
            vec3 e = light.at.xyz - q;
            dist = length(e);
            l = e / dist;
        } else {
            l = -normalize(light.at.xyz);
            dist = 1.0 / 0.0;
        }
        uint i = base + used;
        used += 1u;
        uint64_t id = child_id(sid, uint64_t(j));
        req[i].origin = vec4(q, dist);
        req[i].dir = vec4(l, 0.0);
        req[i].weight = vec4(contrib, 0.0);
        req[i].a = uvec4(uint(id), uint(id >> 32), ids[s].a.x, ids[s].a.y);
        req[i].b = uvec4(ray_depth(s), 1u, 0u, 0u);
    }
}

// Takes ray s's samples with k·Δs < end (kernel::march); returns
// MARCH_TERMINATED when it became opaque enough, MARCH_ISO (and where)
// when it crossed an iso-surface.
uint march_volume(uint s, float end, out IsoCrossing iso) {
    RayOrigin o = origin_of[s];
    vec3 org = o.origin.xyz;
    vec3 dir = walk[s].dir.xyz;
    float alpha = o.ends.y;
    float stop = o.ends.z;
    vec3 color = shade_of[s].color.xyz;
    vec4 prev = shade_of[s].prev;
    bool shadow = ray_kind(s) == KIND_SHADOW;
    float nan = uintBitsToFloat(0x7fc00000u);
    uint64_t k = uint64_t(ids[s].b.z) | (uint64_t(ids[s].b.w) << 32);
    uint result = MARCH_REACHED;
    bool skip = (vols[0].image.w & SKIP_EMPTY) != 0u;
    float step = sh.misc.z;
    for (;;) {
        float t = sample_at(k);
        if (t >= end) {
            break;
        }
        precise vec3 q = org + t * dir;
        // Request slots for the shadow rays this sample may ask for,
        // reserved before any of its light is taken.
        uint base = 0u;
        uint used = 0u;
        uint reserved = 0u;
        if (VSHADOWS && !shadow) {
            bool lit = false;
            for (cv = 0u; cv < VOLUMES; cv++) {
                lit = lit || (span[cv].iso.w != 0.0 && keeps(q));
            }
            if (lit) {
                reserved = uint(sh.misc.w);
                base = atomicAdd(req_count, reserved);
                if (base + reserved > sh.slots.w) {
                    for (uint i = base; i < min(base + reserved, sh.slots.w); i++) {
                        req[i].b.y = 0u;
                    }
                    result = MARCH_WAVE;
                    break;
                }
            }
        }
        k += 1ul;
        bool visible = false;
        for (cv = 0u; cv < VOLUMES; cv++) {
            if (!keeps(q)) {
                prev[cv] = nan;
                continue;
            }
            precise vec3 u = (q - vp.origin.xyz) / vp.spacing.xyz;
            float v = sample_volume(u);
            if (isnan(v)) {
                prev[cv] = nan;
                continue;
            }
            if (ISO && !shadow && span[cv].iso.z != 0.0) {
                float before = prev[cv];
                float level = span[cv].iso.x;
                prev[cv] = v;
                if (!isnan(before) && (before < level) != (v < level)) {
                    float f = clamp((level - before) / (v - before), 0.0, 1.0);
                    precise float back = t - step;
                    precise float at = back + f * step;
                    iso.vol = cv;
                    iso.t = at;
                    iso.entering = v > before;
                    result = MARCH_ISO;
                    break;
                }
            }
            vec4 c = transfer(v);
            float a = step_alpha(c.a);
            if (a <= 0.0) {
                continue;
            }
            visible = true;
            precise float w = (1.0 - alpha) * a;
            if (!shadow) {
                vec3 rgb = SHADING && span[cv].off.w != 0u ? shade(c.rgb, u, dir) : c.rgb;
                precise vec3 e = w * rgb;
                if (VSHADOWS && span[cv].iso.w != 0.0) {
                    sample_shadows(s, q, e, k, base, used, color);
                } else {
                    color += e;
                }
            }
            alpha += w;
        }
        // Reserved request slots left unused.
        for (uint i = used; i < reserved; i++) {
            req[base + i].b.y = 0u;
        }
        if (result == MARCH_ISO) {
            break;
        }
        if (alpha >= stop) {
            result = MARCH_TERMINATED;
            break;
        }
        // Nothing visible here: jump past the empty blocks ahead.
        float run;
        if (skip && !visible && empty_run(org, dir, t, q, run)) {
            uint64_t next = first_sample_from(k, min(run, end));
            if (ISO && next != k && !shadow) {
                skipped_to(org, dir, next, prev);
            }
            k = next;
        }
    }
    origin_of[s].ends.y = alpha;
    shade_of[s].color.xyz = color;
    shade_of[s].prev = prev;
    ids[s].b.zw = uvec2(uint(k), uint(k >> 32));
    return result;
}

// skip::pass_empty: a ray entering cell c with no work there (every
// sample of its segment empty, not opaque enough to stop) goes straight on;
// repeats until a place with work or the outside. Updates the ray's walk
// and next sample; returns the place it goes to.
uint pass_empty(uint s, uint c) {
    if ((vols[0].image.w & PASS_EMPTY) == 0u || VOLUMES == 0u) {
        return c;
    }
    vec3 org = origin_of[s].origin.xyz;
    vec3 dir = walk[s].dir.xyz;
    float box_out = walk[s].dir.w;
    float t_end = origin_of[s].ends.x;
    float alpha = origin_of[s].ends.y;
    float stop = origin_of[s].ends.z;
    uint64_t k0 = uint64_t(ids[s].b.z) | (uint64_t(ids[s].b.w) << 32);
    while (c != OUTSIDE) {
        vec4 at = walk[s].at;
        float t_exit;
        vec3 next;
        uint after = cell_step(c, at.xyz, at.w, dir, t_exit, next);
        float seg = after == OUTSIDE ? box_out : min(t_exit, box_out);
        if (t_end <= seg) {
            return c;
        }
        uint64_t k = k0;
        for (;;) {
            float t = sample_at(k);
            if (t >= seg) {
                break;
            }
            if (alpha >= stop) {
                return c; // the march would stop here
            }
            precise vec3 q = org + t * dir;
            float run;
            if (!empty_run(org, dir, t, q, run)) {
                return c;
            }
            k = first_sample_from(k + 1ul, min(run, seg));
        }
        k0 = k;
        ids[s].b.zw = uvec2(uint(k), uint(k >> 32));
        walk[s].at = vec4(next, t_exit);
        c = after;
    }
    return c;
}

#endif
