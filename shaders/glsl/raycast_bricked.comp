// Bricked ray-cast pass (docs/algorithms.md §12): one dispatch per pass over
// the screen rectangle of the pass's batch of bricks. A ray resumes at its
// saved sample index k (samples at t_k = k*ds, as in the whole-volume
// pass), finds the tile owning each sample from the sample's own position
// (tile g owns [g*P - 1/2, (g+1)*P - 1/2), far volume faces closed),
// samples resident bricks through the atlas with global trilinear weights,
// samples constant tiles without a brick, jumps over transparent tiles,
// (BLOCK_SKIP) transparent 8^3 blocks and, in a tile cut by the region's
// faces, other regions' samples, and at a tile of a later pass saves
// its state and stops. Meeting a tile of an earlier pass is counted: it
// would mean the visibility order is wrong.
#version 460
#extension GL_GOOGLE_include_directive : require
#include "raycast_params.glsl"
#include "brick_params.glsl"

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

layout(constant_id = 0) const bool SHADING = false;
layout(constant_id = 1) const bool HW_FILTER = false;
layout(constant_id = 2) const bool BLOCK_SKIP = false;
layout(constant_id = 3) const uint GRADIENT = GRADIENT_EXACT;
layout(constant_id = 4) const bool TF_TABLE = false;
layout(constant_id = 5) const uint COLOUR = COLOUR_SCALAR;
// Back to front (alternate frames): samples from the last to the first,
// composited under, no early termination.
layout(constant_id = 6) const bool REVERSE = false;
// Atlas images the pool holds (1..8), each bound on its own and chosen by
// a switch on the page entry's atlas bits (no non-uniform indexing).
layout(constant_id = 7) const uint ATLASES = 1u;

layout(std140, set = 0, binding = 0) uniform Params { RaycastParams p; };
layout(set = 0, binding = 1) uniform sampler3D atlas;
layout(std430, set = 0, binding = 2) readonly buffer Tf { TfPoint points[]; };
layout(set = 0, binding = 3, rgba32f) uniform image2D accum;
layout(set = 0, binding = 4, r32ui) uniform uimage2D resume;
layout(std430, set = 0, binding = 5) buffer Counters {
    uint earlier_pass_hits;
    uint total_lookups;  // iterations of the rays' loop: jumps and runs of samples
    uint counters_pad[2];
    uint row_samples[];
};
layout(std140, set = 0, binding = 6) uniform Bricks { BrickParams q; };
// The pass's header, then (after every pass's header) the frame's one page
// table, bound at this pass's header: `pages[pass_info.y + tile]`.
layout(std430, set = 0, binding = 7) readonly buffer Pages {
    uvec4 rect;       // pixels [rect.xy, rect.zw) this pass runs on
    uvec4 pass_info;  // x: this pass's index, y: the table's first entry
    uvec2 pages[];
};
layout(std430, set = 0, binding = 8) readonly buffer BlockSkip { uint block_bits[]; };
// Per-voxel gradients (GRADIENT_PRECOMPUTED), texel units, slots as in `atlas`.
layout(set = 0, binding = 9) uniform sampler3D gradients;
// Transfer function as a table with the opacity correction baked in (TF_TABLE).
layout(std430, set = 0, binding = 10) readonly buffer TfTable { vec4 tf_table[]; };
// One bit per macro cell of MACRO^3 tiles, set when every tile is skipped.
layout(std430, set = 0, binding = 11) readonly buffer MacroSkip { uint macro_bits[]; };
// The region this render covers (render nodes, docs/algorithms.md §13): boxes
// in voxel-grid units (lo, hi pairs; a face on the volume's border is
// infinite). A sample at u belongs to the box holding u + 1/2, half-open;
// only tiles whose entry has PAGE_CUT set test it (the others lie inside
// one box, or are skipped). The ray caster counts its loop's iterations
// (jumps and runs of samples) in `total_lookups`, for the cost model.
layout(std430, set = 0, binding = 12) readonly buffer Region {
    uvec4 region_count;
    vec4 region_boxes[];
};

#include "raycast_common.glsl"

// The region's box holding the sample at u, or -1 outside the region.
int region_box(vec3 u) {
    vec3 v = u + 0.5;
    for (uint i = 0u; i < region_count.x; ++i) {
        vec3 lo = region_boxes[2u * i].xyz;
        vec3 hi = region_boxes[2u * i + 1u].xyz;
        if (all(greaterThanEqual(v, lo)) && all(lessThan(v, hi))) {
            return int(i);
        }
    }
    return -1;
}

// The tile being sampled: volume voxel of its record's first texel, atlas
// texel of its slot, or its constant value.
ivec3 g_record_lo;
ivec3 g_slot_lo;
uint g_atlas;
bool g_constant;
float g_value;

// The pool's further atlases (and their gradient atlases): the same slot
// grid as `atlas`; unused bindings hold atlas 0.
layout(set = 0, binding = 13) uniform sampler3D atlas1;
layout(set = 0, binding = 14) uniform sampler3D atlas2;
layout(set = 0, binding = 15) uniform sampler3D atlas3;
layout(set = 0, binding = 16) uniform sampler3D atlas4;
layout(set = 0, binding = 17) uniform sampler3D atlas5;
layout(set = 0, binding = 18) uniform sampler3D atlas6;
layout(set = 0, binding = 19) uniform sampler3D atlas7;
layout(set = 0, binding = 20) uniform sampler3D gradients1;
layout(set = 0, binding = 21) uniform sampler3D gradients2;
layout(set = 0, binding = 22) uniform sampler3D gradients3;
layout(set = 0, binding = 23) uniform sampler3D gradients4;
layout(set = 0, binding = 24) uniform sampler3D gradients5;
layout(set = 0, binding = 25) uniform sampler3D gradients6;
layout(set = 0, binding = 26) uniform sampler3D gradients7;

// Texel i of the sampled tile's atlas.
vec4 atlas_fetch(ivec3 i) {
    switch (ATLASES == 1u ? 0u : g_atlas) {
    case 1u: return texelFetch(atlas1, i, 0);
    case 2u: return texelFetch(atlas2, i, 0);
    case 3u: return texelFetch(atlas3, i, 0);
    case 4u: return texelFetch(atlas4, i, 0);
    case 5u: return texelFetch(atlas5, i, 0);
    case 6u: return texelFetch(atlas6, i, 0);
    case 7u: return texelFetch(atlas7, i, 0);
    default: return texelFetch(atlas, i, 0);
    }
}

// The sampled tile's atlas filtered at normalised coordinates c.
vec4 atlas_filter(vec3 c) {
    switch (ATLASES == 1u ? 0u : g_atlas) {
    case 1u: return texture(atlas1, c);
    case 2u: return texture(atlas2, c);
    case 3u: return texture(atlas3, c);
    case 4u: return texture(atlas4, c);
    case 5u: return texture(atlas5, c);
    case 6u: return texture(atlas6, c);
    case 7u: return texture(atlas7, c);
    default: return texture(atlas, c);
    }
}

// Texel i of the sampled tile's gradient atlas.
vec4 gradient_fetch(ivec3 i) {
    switch (ATLASES == 1u ? 0u : g_atlas) {
    case 1u: return texelFetch(gradients1, i, 0);
    case 2u: return texelFetch(gradients2, i, 0);
    case 3u: return texelFetch(gradients3, i, 0);
    case 4u: return texelFetch(gradients4, i, 0);
    case 5u: return texelFetch(gradients5, i, 0);
    case 6u: return texelFetch(gradients6, i, 0);
    case 7u: return texelFetch(gradients7, i, 0);
    default: return texelFetch(gradients, i, 0);
    }
}

// The precomputed gradient of voxel i (texel units).
vec3 gradient_texel(ivec3 i) {
    return gradient_fetch(g_slot_lo + (i - g_record_lo)).xyz;
}

// The texel of the atlas (or gradient atlas) at clamped voxel coordinates c.
vec3 atlas_coord(vec3 c) {
    return (vec3(g_slot_lo) + (c - vec3(g_record_lo)) + 0.5) / q.extent.xyz;
}

// Colour data: RGBA in [0, 1]; a constant tile of a colour volume holds 0.
vec4 texel4(ivec3 i) {
    if (g_constant) {
        return vec4(0.0);
    }
    return atlas_fetch(g_slot_lo + (i - g_record_lo));
}

// Data units of a colour: luminance in 0..255, as the brick ranges hold.
float luminance(vec4 c) {
    return (0.299 * c.r + 0.587 * c.g + 0.114 * c.b) * 255.0;
}

// Exact trilinear colour at voxel coordinates u (as sample_volume).
vec4 sample_colour(vec3 u) {
    vec3 c = clamp(u, vec3(0.0), vec3(p.dims.xyz) - 1.0);
    vec3 fl = floor(c);
    ivec3 i0 = ivec3(fl);
    ivec3 i1 = min(i0 + 1, ivec3(p.dims.xyz) - 1);
    vec3 f = c - fl;
    vec4 c00 = mix(texel4(ivec3(i0.x, i0.y, i0.z)), texel4(ivec3(i1.x, i0.y, i0.z)), f.x);
    vec4 c10 = mix(texel4(ivec3(i0.x, i1.y, i0.z)), texel4(ivec3(i1.x, i1.y, i0.z)), f.x);
    vec4 c01 = mix(texel4(ivec3(i0.x, i0.y, i1.z)), texel4(ivec3(i1.x, i0.y, i1.z)), f.x);
    vec4 c11 = mix(texel4(ivec3(i0.x, i1.y, i1.z)), texel4(ivec3(i1.x, i1.y, i1.z)), f.x);
    return mix(mix(c00, c10, f.y), mix(c01, c11, f.y), f.z);
}

// Voxel i of the tile being sampled, in data units: the same expression
// as the whole-volume pass's `texel`, so both compute the same bits (a
// version that branched once per reconstruction instead was 8% faster on
// lavapipe but rounded shaded samples differently by an ulp).
float texel(ivec3 i) {
    if (g_constant) {
        return g_value;
    }
    return atlas_fetch(g_slot_lo + (i - g_record_lo)).r * p.box_lo.w + p.box_hi.w;
}

// The same reconstruction as the whole-volume pass: clamp to the grid of
// voxel centres, global weights; only texel indices move into the slot.
float sample_volume(vec3 u) {
    if (COLOUR != COLOUR_SCALAR) {
        return luminance(sample_colour(u));
    }
    vec3 hi = vec3(p.dims.xyz) - 1.0;
    vec3 c = clamp(u, vec3(0.0), hi);
    if (HW_FILTER && !g_constant) {
        return atlas_filter(atlas_coord(c)).r * p.box_lo.w + p.box_hi.w;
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

float filtered(vec3 u) {
    if (g_constant) {
        return g_value;
    }
    vec3 c = clamp(u, vec3(0.0), vec3(p.dims.xyz) - 1.0);
    return atlas_filter(atlas_coord(c)).r * p.box_lo.w + p.box_hi.w;
}

vec3 gradient(vec3 u) {
    if (GRADIENT == GRADIENT_PRECOMPUTED) {
        if (g_constant) {
            return vec3(0.0);
        }
        // Filtered here, not by the sampler: its weights come from
        // coordinates normalised by the atlas's extent, which round
        // differently for atlases of other sizes (and have as few as 8
        // fractional bits on some GPUs); these depend on u alone.
        vec3 c = clamp(u, vec3(0.0), vec3(p.dims.xyz) - 1.0);
        vec3 fl = floor(c);
        ivec3 i0 = ivec3(fl);
        ivec3 i1 = min(i0 + 1, ivec3(p.dims.xyz) - 1);
        vec3 f = c - fl;
        vec3 g00 = mix(gradient_texel(ivec3(i0.x, i0.y, i0.z)), gradient_texel(ivec3(i1.x, i0.y, i0.z)), f.x);
        vec3 g10 = mix(gradient_texel(ivec3(i0.x, i1.y, i0.z)), gradient_texel(ivec3(i1.x, i1.y, i0.z)), f.x);
        vec3 g01 = mix(gradient_texel(ivec3(i0.x, i0.y, i1.z)), gradient_texel(ivec3(i1.x, i0.y, i1.z)), f.x);
        vec3 g11 = mix(gradient_texel(ivec3(i0.x, i1.y, i1.z)), gradient_texel(ivec3(i1.x, i1.y, i1.z)), f.x);
        vec3 g = mix(mix(g00, g10, f.y), mix(g01, g11, f.y), f.z);
        return g * p.box_lo.w / p.spacing.xyz;
    }
    if (GRADIENT == GRADIENT_FILTERED) {
        vec3 g;
        g.x = (filtered(u + vec3(1, 0, 0)) - filtered(u - vec3(1, 0, 0))) / (2.0 * p.spacing.x);
        g.y = (filtered(u + vec3(0, 1, 0)) - filtered(u - vec3(0, 1, 0))) / (2.0 * p.spacing.y);
        g.z = (filtered(u + vec3(0, 0, 1)) - filtered(u - vec3(0, 0, 1))) / (2.0 * p.spacing.z);
        return g;
    }
    return central_gradient(u);
}

// Colour and step-corrected opacity of value v: exact, or from the table.
vec4 classify(float v) {
    if (TF_TABLE) {
        float x = clamp((v - q.table.x) * q.table.y, 0.0, float(q.blocks.w - 1u));
        uint i = min(uint(x), q.blocks.w - 2u);
        float f = x - float(i);
        return mix(tf_table[i], tf_table[i + 1u], f);
    }
    vec4 c = transfer(v);
    return vec4(c.rgb, step_alpha(c.a));
}

// The first sample index worth visiting after leaving the voxel-space box
// [lo, hi) along u(t) = uo + t*ud, from sample k: one before the exit (so
// no sample of the next region is passed over by rounding), at least k+1.
uint jump(uint k, vec3 uo, vec3 ud, vec3 lo, vec3 hi) {
    float te = 1.0 / 0.0;
    for (int a = 0; a < 3; ++a) {
        if (ud[a] != 0.0) {
            te = min(te, max((lo[a] - uo[a]) / ud[a], (hi[a] - uo[a]) / ud[a]));
        }
    }
    float kj = ceil(te / p.forward.w) - 1.0;
    if (!(kj > float(k + 1u)) || isinf(kj)) {
        return k + 1u;
    }
    return uint(kj);
}

// Back to front: the first sample index worth visiting before entering the
// box [lo, hi) from sample k, one after the entry (so no sample outside the
// box is passed over by rounding), at most k - 1; RAY_DONE below sample 0.
uint jump_back(uint k, vec3 uo, vec3 ud, vec3 lo, vec3 hi) {
    float ts = -1.0 / 0.0;
    for (int a = 0; a < 3; ++a) {
        if (ud[a] != 0.0) {
            ts = max(ts, min((lo[a] - uo[a]) / ud[a], (hi[a] - uo[a]) / ud[a]));
        }
    }
    float kj = floor(ts / p.forward.w) + 1.0;
    if (k == 0u) {
        return RAY_DONE;
    }
    if (!(kj < float(k - 1u)) || isinf(kj)) {
        return k - 1u;
    }
    return kj < 0.0 ? RAY_DONE : uint(kj);
}

// The next sample index after k, or the jump over [lo, hi), in the
// frame's direction.
uint step_from(uint k) {
    if (REVERSE) {
        return k == 0u ? RAY_DONE : k - 1u;
    }
    return k + 1u;
}

uint skip_box(uint k, vec3 uo, vec3 ud, vec3 lo, vec3 hi) {
    if (REVERSE) {
        return jump_back(k, uo, ud, lo, hi);
    }
    return jump(k, uo, ud, lo, hi);
}

// Where u(t) = uo + t*ud, in a cut tile [lo, hi) (voxel-space, as
// skip_box takes it), meets the region next in the frame's direction from
// sample k (outside the region): the tile's exit, or the nearest entry
// into one of the region's boxes before it. Returns the t to jump to and
// false, or true when the ray is inside a box already (rounding: step).
bool region_gap(uint k, vec3 uo, vec3 ud, vec3 lo, vec3 hi, out float tn) {
    float t = float(k) * p.forward.w;
    float te = REVERSE ? -1.0 / 0.0 : 1.0 / 0.0;
    for (int a = 0; a < 3; ++a) {
        if (ud[a] != 0.0) {
            float x = (lo[a] - uo[a]) / ud[a];
            float y = (hi[a] - uo[a]) / ud[a];
            te = REVERSE ? max(te, min(x, y)) : min(te, max(x, y));
        }
    }
    tn = te;
    for (uint i = 0u; i < region_count.x; ++i) {
        // The box in sample coordinates: v = u + 1/2 in [blo, bhi).
        vec3 blo = region_boxes[2u * i].xyz - 0.5;
        vec3 bhi = region_boxes[2u * i + 1u].xyz - 0.5;
        float t_in = -1.0 / 0.0;
        float t_out = 1.0 / 0.0;
        bool never = false;
        for (int a = 0; a < 3; ++a) {
            if (ud[a] != 0.0) {
                float x = (blo[a] - uo[a]) / ud[a];
                float y = (bhi[a] - uo[a]) / ud[a];
                t_in = max(t_in, min(x, y));
                t_out = min(t_out, max(x, y));
            } else if (uo[a] < blo[a] || uo[a] >= bhi[a]) {
                never = true;
            }
        }
        if (never || t_in >= t_out) {
            continue;
        }
        if (t_in <= t && t < t_out) {
            return true;
        }
        if (REVERSE) {
            if (t_out <= t) {
                tn = max(tn, t_out);
            }
        } else if (t_in > t) {
            tn = min(tn, t_in);
        }
    }
    return false;
}

// From sample k outside the region in a cut tile [lo, hi): the first
// sample index worth visiting, in the frame's direction. Only samples of
// other regions are passed over: the jump stops one sample short of the
// next box entry (or the tile's exit), as `jump` does at a box's exit.
uint region_skip(uint k, vec3 uo, vec3 ud, vec3 lo, vec3 hi) {
    float tn;
    if (region_gap(k, uo, ud, lo, hi, tn) || isinf(tn)) {
        return step_from(k);
    }
    float ds = p.forward.w;
    if (REVERSE) {
        if (k == 0u) {
            return RAY_DONE;
        }
        float kj = floor(tn / ds) + 1.0;
        if (!(kj < float(k - 1u))) {
            return k - 1u;
        }
        return kj < 0.0 ? RAY_DONE : uint(kj);
    }
    float kj = ceil(tn / ds) - 1.0;
    if (!(kj > float(k + 1u))) {
        return k + 1u;
    }
    return uint(kj);
}

// Samples the tile being sampled at u and composites the sample into acc
// (front to back, or under when REVERSE); true when the ray is opaque.
bool composite(vec3 u, vec3 d, inout vec4 acc) {
    vec4 data = vec4(0.0);
    float v;
    if (COLOUR != COLOUR_SCALAR) {
        data = sample_colour(u);
        v = luminance(data);
    } else {
        v = sample_volume(u);
    }
    if (isnan(v)) {
        return false;
    }
    vec4 c = classify(v);
    if (COLOUR != COLOUR_SCALAR) {
        // Colour from the data; opacity from the TF or the alpha channel.
        c.rgb = data.rgb;
        if (COLOUR == COLOUR_ALPHA) {
            c.a = step_alpha(data.a);
        }
    }
    float alpha = c.a;
    if (alpha <= 0.0) {
        return false;
    }
    vec3 rgb = c.rgb;
    if (SHADING) {
        rgb = shade(rgb, u, d);
    }
    if (REVERSE) {
        acc.rgb = alpha * rgb + (1.0 - alpha) * acc.rgb;
        acc.a = alpha + (1.0 - alpha) * acc.a;
        return false;
    }
    float w = (1.0 - acc.a) * alpha;
    acc.rgb += w * rgb;
    acc.a += w;
    return acc.a >= p.up.w;
}

void main() {
    uvec2 px = rect.xy + gl_GlobalInvocationID.xy;
    if (px.x >= rect.z || px.y >= rect.w) {
        return;
    }
    uint k = imageLoad(resume, ivec2(px)).r;
    if (k == RAY_DONE) {
        return;
    }
    vec3 o;
    vec3 d;
    pixel_ray(px, o, d);
    float t_enter;
    float t_exit;
    if (!clip(o, d, t_enter, t_exit)) {
        imageStore(resume, ivec2(px), uvec4(RAY_DONE));
        return;
    }
    float ds = p.forward.w;
    uint k_first = uint(ceil(max(t_enter, 0.0) / ds));
    if (k == RAY_START) {
        k = k_first;
        if (REVERSE) {
            // The last k with k*ds < t_exit, exactly as the forward loop ends.
            k = uint(max(ceil(t_exit / ds), 0.0)) + 1u;
            while (k > 0u && float(k) * ds >= t_exit) {
                k -= 1u;
            }
            if (k < k_first || float(k) * ds >= t_exit) {
                imageStore(resume, ivec2(px), uvec4(RAY_DONE));
                return;
            }
        }
    }
    vec4 acc = imageLoad(accum, ivec2(px));
    vec3 uo = (o - p.origin.xyz) / p.spacing.xyz;
    vec3 ud = d / p.spacing.xyz;
    float side = float(q.tiles.w);
    ivec3 last_tile = ivec3(q.tiles.xyz) - 1;
    // A bound the loop never reaches when the host's range check holds.
    uint cap = uint(max(ceil(t_exit / ds), 0.0)) + 2u;
    uint samples = 0u;
    uint lookups = 0u;
    bool done = true;
    while (REVERSE ? (k != RAY_DONE && k >= k_first) : k < cap) {
        float t = float(k) * ds;
        if (t >= t_exit) {
            if (REVERSE) {
                k = step_from(k);
                continue;
            }
            break;
        }
        lookups += 1u;
        vec3 u = (o + t * d - p.origin.xyz) / p.spacing.xyz;
        // Tile g owns v = u + 1/2 in [g*P, (g+1)*P), decided by exact
        // comparisons (the division may round across a face when P is not
        // a power of two), so that it agrees with the region's boxes.
        vec3 uh = u + 0.5;
        ivec3 tile = ivec3(floor(uh / side));
        tile -= ivec3(lessThan(uh, vec3(tile) * side));
        tile += ivec3(greaterThanEqual(uh, vec3(tile + 1) * side));
        tile = clamp(tile, ivec3(0), last_tile);
        uvec3 mc = uvec3(tile) / MACRO;
        uvec3 mgrid = (q.tiles.xyz + MACRO - 1u) / MACRO;
        uint mi = (mc.z * mgrid.y + mc.y) * mgrid.x + mc.x;
        if ((macro_bits[mi >> 5] & (1u << (mi & 31u))) != 0u) {
            vec3 lo = vec3(mc * MACRO) * side - 0.5;
            k = skip_box(k, uo, ud, lo, lo + side * float(MACRO));
            continue;
        }
        uint ti = (uint(tile.z) * q.tiles.y + uint(tile.y)) * q.tiles.x + uint(tile.x);
        uvec2 e = pages[pass_info.y + ti];
        uint state = e.x >> 28;
        if (state == PAGE_RESIDENT && e.y != pass_info.x) {
            state = e.y > pass_info.x ? PAGE_LATER : PAGE_EARLIER;
        }
        if (state == PAGE_LATER) {
            done = false;
            break;
        }
        if (state == PAGE_SKIP || state == PAGE_EARLIER) {
            if (state == PAGE_EARLIER) {
                atomicAdd(earlier_pass_hits, 1u);
            }
            vec3 lo = vec3(tile) * side - 0.5;
            k = skip_box(k, uo, ud, lo, lo + side);
            continue;
        }
        // In a tile cut by the region's faces: the box of the region
        // holding the sample bounds its run; a sample of another region
        // jumps to this region's next box (or the tile's exit).
        int box = -1;
        if ((e.x & PAGE_CUT) != 0u) {
            box = region_box(u);
            if (box < 0) {
                vec3 lo = vec3(tile) * side - 0.5;
                k = region_skip(k, uo, ud, lo, lo + side);
                continue;
            }
        }
        g_constant = state == PAGE_CONSTANT;
        g_value = uintBitsToFloat(e.y) * p.box_lo.w + p.box_hi.w;
        g_record_lo = tile * int(q.tiles.w) - int(APRON);
        uint slot = e.x & PAGE_SLOT;
        g_atlas = slot >> PAGE_ATLAS_SHIFT;
        slot &= PAGE_LOCAL_SLOT;
        uvec3 s = uvec3(slot % q.atlas.x, (slot / q.atlas.x) % q.atlas.y, slot / (q.atlas.x * q.atlas.y));
        g_slot_lo = ivec3(s * q.atlas.w);
        if (BLOCK_SKIP && !g_constant) {
            ivec3 b = ivec3(floor(clamp(u, vec3(0.0), vec3(p.dims.xyz) - 1.0))) / int(BLOCK);
            uint bi = (uint(b.z) * q.blocks.y + uint(b.y)) * q.blocks.x + uint(b.x);
            if ((block_bits[bi >> 5] & (1u << (bi & 31u))) != 0u) {
                vec3 lo = vec3(b * int(BLOCK));
                k = skip_box(k, uo, ud, lo, lo + float(BLOCK));
                continue;
            }
        }
        // A run of samples in this tile (and this 8^3 block when blocks are
        // skipped): later samples of the run need no lookup, only the exact
        // comparisons that decide their tile and block (the same ones as
        // above, so a run ends exactly where the lookup would change).
        vec3 tlo = mix(vec3(tile) * side, vec3(-1.0 / 0.0), equal(tile, ivec3(0)));
        vec3 thi = mix(vec3(tile + 1) * side, vec3(1.0 / 0.0), equal(tile, last_tile));
        if (box >= 0) {
            // The run also ends where the sample leaves its box (the same
            // comparisons as region_box).
            tlo = max(tlo, region_boxes[2u * uint(box)].xyz);
            thi = min(thi, region_boxes[2u * uint(box) + 1u].xyz);
        }
        vec3 blo = vec3(-1.0 / 0.0);
        vec3 bhi = vec3(1.0 / 0.0);
        if (BLOCK_SKIP && !g_constant) {
            ivec3 b = ivec3(floor(clamp(u, vec3(0.0), vec3(p.dims.xyz) - 1.0))) / int(BLOCK);
            blo = vec3(b * int(BLOCK));
            bhi = blo + float(BLOCK);
        }
        bool finished = false;
        for (;;) {
            k = step_from(k);
            samples += 1u;
            if (composite(u, d, acc)) {
                finished = true;
                break;
            }
            if (REVERSE ? (k == RAY_DONE || k < k_first) : k >= cap) {
                break;
            }
            t = float(k) * ds;
            if (t >= t_exit) {
                break;
            }
            u = (o + t * d - p.origin.xyz) / p.spacing.xyz;
            vec3 c = clamp(u, vec3(0.0), vec3(p.dims.xyz) - 1.0);
            if (any(lessThan(u + 0.5, tlo)) || any(greaterThanEqual(u + 0.5, thi))
                || any(lessThan(c, blo)) || any(greaterThanEqual(c, bhi))) {
                break;
            }
        }
        if (finished) {
            break;
        }
    }
    imageStore(accum, ivec2(px), acc);
    imageStore(resume, ivec2(px), uvec4(done ? RAY_DONE : k));
    atomicAdd(row_samples[px.y], samples);
    atomicAdd(total_lookups, lookups);
}
