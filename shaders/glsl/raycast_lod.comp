// Level-of-detail ray cast (`render --lod auto`): one pass over the whole
// image from the bricks of every pyramid level the pool holds. Each
// sample's level follows the pixel footprint (see lod_params.glsl for the
// bands); its position, skipping and request follow that *wanted* level's
// page entry. A wanted brick that is not resident is requested (a bit, a
// priority and a ray count per page entry, the first ray to set the bit
// listing it) and its samples read the finest resident coarser level at
// the same position; the coarsest level is pinned, so there always is
// one. Samples are composited with the opacity of the wanted level's
// step. At level 0 every expression is the bricked pass's, so a view that
// wants level 0 everywhere gives its bits.
#version 460
#extension GL_GOOGLE_include_directive : require
#include "raycast_params.glsl"
#include "brick_params.glsl"
#include "lod_params.glsl"

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

layout(constant_id = 0) const bool SHADING = false;
layout(constant_id = 1) const bool BLOCK_SKIP = false;
layout(constant_id = 2) const bool TF_TABLE = false;
// Atlas images the pool holds (1..8), chosen by the entry's atlas bits.
layout(constant_id = 3) const uint ATLASES = 1u;
// Shading normals: central differences of the exact trilinear field
// (GRADIENT_EXACT, 48 texel reads), or of the texture unit's filtered
// samples (GRADIENT_FILTERED, 6 reads).
layout(constant_id = 4) const uint GRADIENT = GRADIENT_EXACT;

layout(std140, set = 0, binding = 0) uniform Params { RaycastParams p; };
layout(set = 0, binding = 1) uniform sampler3D atlas;
layout(std430, set = 0, binding = 2) readonly buffer Tf { TfPoint points[]; };
layout(set = 0, binding = 3, rgba32f) uniform writeonly image2D accum;
layout(std430, set = 0, binding = 4) buffer Counters {
    uint total_samples;
    uint fallback_samples;  // samples whose data came from a coarser level than wanted
    uint counters_pad[2];
    uint level_samples[MAX_LEVELS];  // samples per level their data came from
};
layout(std140, set = 0, binding = 5) uniform Lod { LodParams l; };
// Every level's page entries, level after level (`levels[l].dims.w`).
layout(std430, set = 0, binding = 6) readonly buffer Pages { uvec2 pages[]; };
// Per slot: one bit per 8^3 block of its brick, set when transparent.
layout(std430, set = 0, binding = 7) readonly buffer SlotBits { uint slot_bits[]; };
// Per level, a TF table with that level's opacity correction (TF_TABLE).
layout(std430, set = 0, binding = 8) readonly buffer TfTable { vec4 tf_table[]; };
layout(std430, set = 0, binding = 9) buffer Requests {
    uint req_count;
    uint req_capacity;
    uint req_pad[2];
    uint req_list[];
};
layout(std430, set = 0, binding = 10) buffer ReqBits { uint req_bits[]; };
layout(std430, set = 0, binding = 11) buffer ReqPriority { uint req_priority[]; };
layout(std430, set = 0, binding = 12) buffer ReqRays { uint req_rays[]; };
// One bit per slot: sampled this frame (the host's LRU).
layout(std430, set = 0, binding = 13) buffer Used { uint used_bits[]; };
layout(set = 0, binding = 14) uniform sampler3D atlas1;
layout(set = 0, binding = 15) uniform sampler3D atlas2;
layout(set = 0, binding = 16) uniform sampler3D atlas3;
layout(set = 0, binding = 17) uniform sampler3D atlas4;
layout(set = 0, binding = 18) uniform sampler3D atlas5;
layout(set = 0, binding = 19) uniform sampler3D atlas6;
layout(set = 0, binding = 20) uniform sampler3D atlas7;
// The region this render covers (a render node's run of cells): boxes in
// level-0 voxel-grid units (lo, hi pairs; a face on the volume's border is
// infinite). A sample belongs to the box holding its level-0 coordinates
// + 1/2, half-open, at every level (tile g of level l owns level-0 v in
// [g*P*2^l, (g+1)*P*2^l)).
layout(std430, set = 0, binding = 21) readonly buffer Region { vec4 region_boxes[]; };

#include "raycast_common.glsl"

// The brick being sampled: its level's grid, the volume voxel of its
// record's first texel, its atlas texel, or its constant value.
ivec3 g_dims;
vec3 g_spacing;
ivec3 g_record_lo;
ivec3 g_slot_lo;
uint g_atlas;
bool g_constant;
float g_value;
// Opacity exponent of the wanted level's step; its TF table's first entry.
float g_exponent;
uint g_table;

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

// Voxel i of the brick being sampled, in data units (the bricked pass's
// expression).
float texel(ivec3 i) {
    if (g_constant) {
        return g_value;
    }
    return atlas_fetch(g_slot_lo + (i - g_record_lo)).r * p.box_lo.w + p.box_hi.w;
}

// Exact trilinear reconstruction on the sampled level's grid.
float sample_volume(vec3 u) {
    vec3 hi = vec3(g_dims) - 1.0;
    vec3 c = clamp(u, vec3(0.0), hi);
    vec3 fl = floor(c);
    ivec3 i0 = ivec3(fl);
    ivec3 i1 = min(i0 + 1, g_dims - 1);
    vec3 f = c - fl;
    float c00 = lerp(texel(ivec3(i0.x, i0.y, i0.z)), texel(ivec3(i1.x, i0.y, i0.z)), f.x);
    float c10 = lerp(texel(ivec3(i0.x, i1.y, i0.z)), texel(ivec3(i1.x, i1.y, i0.z)), f.x);
    float c01 = lerp(texel(ivec3(i0.x, i0.y, i1.z)), texel(ivec3(i1.x, i0.y, i1.z)), f.x);
    float c11 = lerp(texel(ivec3(i0.x, i1.y, i1.z)), texel(ivec3(i1.x, i1.y, i1.z)), f.x);
    return lerp(lerp(c00, c10, f.y), lerp(c01, c11, f.y), f.z);
}

// The sampled brick's atlas filtered by the texture unit at voxel
// coordinates u of its level (clamped to the voxel-centre grid).
float filtered(vec3 u) {
    if (g_constant) {
        return g_value;
    }
    vec3 c = clamp(u, vec3(0.0), vec3(g_dims) - 1.0);
    vec3 extent = vec3(l.atlas.xyz * l.atlas.w);
    vec3 at = (vec3(g_slot_lo) + (c - vec3(g_record_lo)) + 0.5) / extent;
    vec4 t;
    switch (ATLASES == 1u ? 0u : g_atlas) {
    case 1u: t = texture(atlas1, at); break;
    case 2u: t = texture(atlas2, at); break;
    case 3u: t = texture(atlas3, at); break;
    case 4u: t = texture(atlas4, at); break;
    case 5u: t = texture(atlas5, at); break;
    case 6u: t = texture(atlas6, at); break;
    case 7u: t = texture(atlas7, at); break;
    default: t = texture(atlas, at); break;
    }
    return t.r * p.box_lo.w + p.box_hi.w;
}

// Central differences on the sampled level's grid, data units per world unit.
vec3 gradient(vec3 u) {
    if (GRADIENT == GRADIENT_FILTERED) {
        vec3 g;
        g.x = (filtered(u + vec3(1, 0, 0)) - filtered(u - vec3(1, 0, 0))) / (2.0 * g_spacing.x);
        g.y = (filtered(u + vec3(0, 1, 0)) - filtered(u - vec3(0, 1, 0))) / (2.0 * g_spacing.y);
        g.z = (filtered(u + vec3(0, 0, 1)) - filtered(u - vec3(0, 0, 1))) / (2.0 * g_spacing.z);
        return g;
    }
    vec3 g;
    g.x = (sample_volume(u + vec3(1, 0, 0)) - sample_volume(u - vec3(1, 0, 0))) / (2.0 * g_spacing.x);
    g.y = (sample_volume(u + vec3(0, 1, 0)) - sample_volume(u - vec3(0, 1, 0))) / (2.0 * g_spacing.y);
    g.z = (sample_volume(u + vec3(0, 0, 1)) - sample_volume(u - vec3(0, 0, 1))) / (2.0 * g_spacing.z);
    return g;
}

vec4 classify(float v) {
    if (TF_TABLE) {
        uint n = l.bands.w;
        float x = clamp((v - l.table.x) * l.table.y, 0.0, float(n - 1u));
        uint i = min(uint(x), n - 2u);
        float f = x - float(i);
        return mix(tf_table[g_table + i], tf_table[g_table + i + 1u], f);
    }
    vec4 c = transfer(v);
    float a = c.a >= 1.0 ? 1.0 : 1.0 - pow(1.0 - c.a, g_exponent);
    return vec4(c.rgb, a);
}

// Samples the brick being sampled at u (its level's voxel coordinates)
// and composites front to back; true when the ray is opaque.
bool composite(vec3 u, vec3 d, inout vec4 acc) {
    float v = sample_volume(u);
    if (isnan(v)) {
        return false;
    }
    vec4 c = classify(v);
    float alpha = c.a;
    if (alpha <= 0.0) {
        return false;
    }
    vec3 rgb = c.rgb;
    if (SHADING) {
        rgb = shade(rgb, u, d);
    }
    float w = (1.0 - acc.a) * alpha;
    acc.rgb += w * rgb;
    acc.a += w;
    return acc.a >= p.up.w;
}

// Voxel coordinates of world point x on level lv's grid (at level 0 the
// bricked pass's expression).
vec3 level_coords(uint lv, vec3 x) {
    return (x - l.levels[lv].origin.xyz) / l.levels[lv].spacing.xyz;
}

// The tile of level lv owning u: v = u + 1/2 in [g*P, (g+1)*P), by exact
// comparisons (as the bricked pass).
ivec3 tile_of(uint lv, vec3 u) {
    float side = float(l.bits.z);
    vec3 uh = u + 0.5;
    ivec3 tile = ivec3(floor(uh / side));
    tile -= ivec3(lessThan(uh, vec3(tile) * side));
    tile += ivec3(greaterThanEqual(uh, vec3(tile + 1) * side));
    return clamp(tile, ivec3(0), ivec3(l.levels[lv].tiles.xyz) - 1);
}

uint entry_index(uint lv, ivec3 tile) {
    uvec3 n = l.levels[lv].tiles.xyz;
    return l.levels[lv].dims.w + (uint(tile.z) * n.y + uint(tile.y)) * n.x + uint(tile.x);
}

// Where the ray (o, d) leaves the voxel-space box [lo, hi) of level cl.
float exit_t(uint cl, vec3 o, vec3 d, vec3 lo, vec3 hi) {
    vec3 uo = (o - l.levels[cl].origin.xyz) / l.levels[cl].spacing.xyz;
    vec3 ud = d / l.levels[cl].spacing.xyz;
    float te = 1.0 / 0.0;
    for (int a = 0; a < 3; ++a) {
        if (ud[a] != 0.0) {
            te = min(te, max((lo[a] - uo[a]) / ud[a], (hi[a] - uo[a]) / ud[a]));
        }
    }
    return te;
}

// The first sample index of level lv worth visiting from sample j once
// the ray is past t = te: one before (so no sample after te is passed
// over by rounding), at least j + 1 (the bricked `jump`).
// A jump never passes the band's edge (sample 2M of a level that is not
// the coarsest): the next level starts there, and what is transparent at
// this level's resolution need not be at the next one's.
uint index_before(uint lv, uint j, float te) {
    float kj = ceil(te / l.levels[lv].spacing.w) - 1.0;
    uint next = j + 1u;
    if (kj > float(j + 1u) && !isinf(kj)) {
        next = uint(min(kj, 4.0e9));
    }
    if (lv < l.bands.z) {
        next = min(next, 2u * l.bands.x);
    }
    return next;
}

// The first sample index of level lv worth visiting after leaving the
// box [lo, hi) of that level's voxel space from sample j.
uint jump(uint lv, uint j, vec3 o, vec3 d, vec3 lo, vec3 hi) {
    return index_before(lv, j, exit_t(lv, o, d, lo, hi));
}

// True when 8^3 block b (level voxel coordinates) of the brick in the
// slot of entry x, tile `tile` of its level, is transparent.
bool block_transparent(uvec2 x, ivec3 tile, ivec3 b) {
    uint bpt = l.bits.y;
    ivec3 lb = b - tile * int(bpt);
    if (any(lessThan(lb, ivec3(0))) || any(greaterThanEqual(lb, ivec3(bpt)))) {
        return false;
    }
    uint slot = x.x & PAGE_SLOT;
    uint flat_slot = (slot >> PAGE_ATLAS_SHIFT) * uint(l.table.z) + (slot & PAGE_LOCAL_SLOT);
    uint bit = (uint(lb.z) * bpt + uint(lb.y)) * bpt + uint(lb.x);
    uint word = slot_bits[flat_slot * l.bits.x + (bit >> 5)];
    return (word & (1u << (bit & 31u))) != 0u;
}

// Sample j of level lv moved into the band that holds it: coarser levels
// take over at sample 2M (their sample M), rounding up.
void settle(inout uint lv, inout uint j) {
    uint m2 = 2u * l.bands.x;
    while (lv < l.bands.z && j >= m2) {
        j = (j + 1u) / 2u;
        lv += 1u;
    }
}

// A point v (level-0 voxel-grid units) in the region.
bool in_region(vec3 v) {
    for (uint i = 0u; i < l.region.x; ++i) {
        vec3 lo = region_boxes[2u * i].xyz;
        vec3 hi = region_boxes[2u * i + 1u].xyz;
        if (all(greaterThanEqual(v, lo)) && all(lessThan(v, hi))) {
            return true;
        }
    }
    return false;
}

// How tile `tile` of level lv meets the region: 0 outside every box, 1
// inside one, 2 cut by a face (its samples test the region).
uint region_overlap(uint lv, ivec3 tile) {
    float side = float(l.bits.z) * float(1u << lv);
    vec3 lo = vec3(tile) * side;
    vec3 hi = lo + side;
    bool meets = false;
    for (uint i = 0u; i < l.region.x; ++i) {
        vec3 blo = region_boxes[2u * i].xyz;
        vec3 bhi = region_boxes[2u * i + 1u].xyz;
        if (all(greaterThanEqual(lo, blo)) && all(lessThanEqual(hi, bhi))) {
            return 1u;
        }
        meets = meets || (all(lessThan(lo, bhi)) && all(greaterThan(hi, blo)));
    }
    return meets ? 2u : 0u;
}

// Requests page entry e (once per ray and entry): the first ray lists it.
uint g_last_request = 0xFFFFFFFFu;
void request(uint e, float transmittance) {
    if (e == g_last_request) {
        return;
    }
    g_last_request = e;
    uint bit = 1u << (e & 31u);
    uint old = atomicOr(req_bits[e >> 5], bit);
    if ((old & bit) == 0u) {
        uint n = atomicAdd(req_count, 1u);
        if (n < req_capacity) {
            req_list[n] = e;
        }
    }
    atomicMax(req_priority[e], uint(clamp(transmittance, 0.0, 1.0) * PRIORITY_SCALE));
    atomicAdd(req_rays[e], 1u);
}

// Makes entry x (RESIDENT or CONSTANT, of level lv) the brick sampled.
void use_brick(uint lv, ivec3 tile, uvec2 x) {
    g_dims = ivec3(l.levels[lv].dims.xyz);
    g_spacing = l.levels[lv].spacing.xyz;
    g_constant = (x.x >> 28) == PAGE_CONSTANT;
    g_value = uintBitsToFloat(x.y) * p.box_lo.w + p.box_hi.w;
    g_record_lo = tile * int(l.bits.z) - int(APRON);
    uint slot = x.x & PAGE_SLOT;
    g_atlas = slot >> PAGE_ATLAS_SHIFT;
    uint local = slot & PAGE_LOCAL_SLOT;
    uvec3 s = uvec3(local % l.atlas.x, (local / l.atlas.x) % l.atlas.y, local / (l.atlas.x * l.atlas.y));
    g_slot_lo = ivec3(s * l.atlas.w);
    if (!g_constant) {
        uint flat_slot = g_atlas * uint(l.table.z) + local;
        atomicOr(used_bits[flat_slot >> 5], 1u << (flat_slot & 31u));
    }
}

void main() {
    uvec2 px = l.rect.xy + gl_GlobalInvocationID.xy;
    if (px.x >= l.rect.z || px.y >= l.rect.w) {
        return;
    }
    vec3 o;
    vec3 d;
    pixel_ray(px, o, d);
    vec4 acc = vec4(0.0);
    float t_enter;
    float t_exit;
    if (!clip(o, d, t_enter, t_exit)) {
        imageStore(accum, ivec2(px), acc);
        return;
    }
    uint lv = l.bands.y;
    uint j = uint(ceil(max(t_enter, 0.0) / l.levels[lv].spacing.w));
    settle(lv, j);
    uint samples = 0u;
    uint fallback = 0u;
    uint iterations = 0u;
    for (;;) {
        // A bound no ray reaches: every iteration advances j.
        if (++iterations > (1u << 24)) {
            break;
        }
        float t = float(j) * l.levels[lv].spacing.w;
        if (t >= t_exit) {
            break;
        }
        vec3 x = o + t * d;
        vec3 u = level_coords(lv, x);
        ivec3 tile = tile_of(lv, u);
        uint ei = entry_index(lv, tile);
        uvec2 e = pages[ei];
        uint state = e.x >> 28;
        float side = float(l.bits.z);
        vec3 tile_lo = vec3(tile) * side - 0.5;
        // A region render: tiles outside it are jumped over (never
        // requested), samples of a cut tile outside it are passed.
        bool cut = false;
        if (l.region.x > 0u) {
            uint overlap = region_overlap(lv, tile);
            if (overlap == 0u) {
                j = jump(lv, j, o, d, tile_lo, tile_lo + side);
                settle(lv, j);
                continue;
            }
            cut = overlap == 2u;
            if (cut && !in_region(level_coords(0u, x) + 0.5)) {
                j += 1u;
                settle(lv, j);
                continue;
            }
        }
        if (state == PAGE_SKIP) {
            j = jump(lv, j, o, d, tile_lo, tile_lo + side);
            settle(lv, j);
            continue;
        }
        // The level the data comes from: the wanted one, or the finest
        // resident coarser one.
        uint dl = lv;
        ivec3 dtile = tile;
        uvec2 de = e;
        if (state == PAGE_MISSING) {
            request(ei, 1.0 - acc.a);
            uint found = PAGE_MISSING;
            for (uint c = lv + 1u; c <= l.bits.w; ++c) {
                ivec3 ct = tile_of(c, level_coords(c, x));
                uvec2 ce = pages[entry_index(c, ct)];
                uint cs = ce.x >> 28;
                if (cs != PAGE_MISSING) {
                    found = cs;
                    dl = c;
                    dtile = ct;
                    de = ce;
                    break;
                }
            }
            if (found == PAGE_SKIP || found == PAGE_MISSING) {
                // Transparent at the coarser level over all of this tile
                // (a finer tile lies inside its ancestor).
                j = jump(lv, j, o, d, tile_lo, tile_lo + side);
                settle(lv, j);
                continue;
            }
        }
        use_brick(dl, dtile, de);
        g_exponent = l.levels[lv].origin.w;
        g_table = lv * l.bands.w;
        // In-brick block skipping. Where the wanted level is resident, over
        // its transparent blocks; where a coarser level stands in, over
        // its transparent blocks but not past the wanted tile (whose
        // neighbours must still be looked up and requested).
        vec3 blo = vec3(-1.0 / 0.0);
        vec3 bhi = vec3(1.0 / 0.0);
        if (BLOCK_SKIP && !g_constant) {
            vec3 ub = dl == lv ? u : level_coords(dl, x);
            ivec3 b = ivec3(floor(clamp(ub, vec3(0.0), vec3(g_dims) - 1.0))) / int(BLOCK);
            if (block_transparent(de, dtile, b)) {
                vec3 lo = vec3(b * int(BLOCK));
                float te = exit_t(dl, o, d, lo, lo + float(BLOCK));
                if (dl != lv) {
                    te = min(te, exit_t(lv, o, d, tile_lo, tile_lo + side));
                }
                j = index_before(lv, j, te);
                settle(lv, j);
                continue;
            }
            if (dl == lv) {
                blo = vec3(b * int(BLOCK));
                bhi = blo + float(BLOCK);
            }
        }
        // A run of samples in this tile of the wanted level (and block),
        // ending where the band changes level.
        ivec3 last_tile = ivec3(l.levels[lv].tiles.xyz) - 1;
        vec3 tlo = mix(vec3(tile) * side, vec3(-1.0 / 0.0), equal(tile, ivec3(0)));
        vec3 thi = mix(vec3(tile + 1) * side, vec3(1.0 / 0.0), equal(tile, last_tile));
        uint m2 = 2u * l.bands.x;
        uint wanted = lv;
        bool finished = false;
        uint run = 0u;
        for (;;) {
            vec3 ud = dl == lv ? u : level_coords(dl, x);
            j += 1u;
            run += 1u;
            if (composite(ud, d, acc)) {
                finished = true;
                break;
            }
            if (lv < l.bands.z && j >= m2) {
                settle(lv, j);
                break;
            }
            if (cut) {
                // The next sample may leave the region: look it up again.
                break;
            }
            t = float(j) * l.levels[lv].spacing.w;
            if (t >= t_exit) {
                break;
            }
            x = o + t * d;
            u = level_coords(lv, x);
            vec3 c = clamp(u, vec3(0.0), vec3(g_dims) - 1.0);
            if (any(lessThan(u + 0.5, tlo)) || any(greaterThanEqual(u + 0.5, thi))
                || any(lessThan(c, blo)) || any(greaterThanEqual(c, bhi))) {
                break;
            }
        }
        samples += run;
        atomicAdd(level_samples[dl], run);
        if (dl != wanted) {
            fallback += run;
        }
        if (finished) {
            break;
        }
    }
    imageStore(accum, ivec2(px), acc);
    atomicAdd(total_samples, samples);
    if (fallback > 0u) {
        atomicAdd(fallback_samples, fallback);
    }
}
