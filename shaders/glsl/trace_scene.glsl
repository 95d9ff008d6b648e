// The GPU tracer's scene (docs/algorithms.md §14): what a World holds besides
// its volumes — image settings, primitives, materials, lights — and the
// frame's outputs: ray slots handed to new rays, rays created and finished
// per kind, and the image every finished ray deposits into: per pixel and
// channel a 64-bit fixed-point sum (2^-32 units), added by atomics. Integer
// addition is associative, so the image does not depend on the order the
// invocations ran in, with no records to sort.
// Host mirrors in shaders/src/trace.rs. Included after trace_common.glsl.
#ifndef TRACE_SCENE_GLSL
#define TRACE_SCENE_GLSL

const uint MAX_VOLUMES = 4u;
const uint KIND_EYE = 0u;
const uint KIND_SHADOW = 1u;
const uint KIND_REFLECTION = 2u;
const uint KIND_REFRACTION = 3u;
const uint NO_HIT = 0xffffffffu;
// Overflow bits beyond trace_common.glsl's three.
const uint OVERFLOW_RAYS = 8u;
const uint OVERFLOW_DEPOSITS = 16u;

struct SceneHeader {
    vec4 background; // xyz: background colour; w: ambient
    vec4 misc;       // x: throughput cut-off, y: scene extent, z: step, w: shadow requests per sample
    uvec4 counts;    // x: objects, y: lights, z: volumes, w: max depth
    uvec4 slots;     // x: the outside queue (= cells), y: ray slots, z: pixels, w: shadow requests per wave
};
struct VolumeSpan {
    uvec4 off;       // x: first TF point, y: first value, z: first block, w: shaded (1/0)
    vec4 iso;        // x: iso-surface value, y: its material, z: 1 when declared, w: 1 with volume shadows
};
struct SceneObject {
    vec4 a;          // plane: point; rectangle: corner; sphere: centre (w: radius); box: min
    vec4 b;          // plane: normal; rectangle: edge u; box: max
    vec4 c;          // rectangle: edge v
    uvec4 info;      // x: kind (0 plane, 1 rectangle, 2 sphere, 3 box), y: material, z: two-sided
};
struct SceneMaterial {
    vec4 diffuse;    // xyz: diffuse colour; w: specular
    vec4 k;          // shininess, reflect, transmit, ior
};
struct SceneLight {
    vec4 at;         // xyz: position (w = 1, point) or direction it shines (w = 0)
    vec4 color;      // xyz: colour; w: casts shadows (1/0)
};
// A shadow ray a volume sample asks for (volume shadows): made by the
// new-ray stage after the march, so a batch makes at most one wave of them.
struct ShadowRequest {
    vec4 origin;     // xyz: the sample; w: distance to the light
    vec4 dir;        // xyz: towards the light
    vec4 weight;     // xyz: the contribution it carries
    uvec4 a;         // ray id (lo, hi), cell-tree tag, pixel
    uvec4 b;         // x: depth, y: 1 when asked for (0: an unused reservation)
};

layout(std430, set = 0, binding = 15) buffer RayOrigins { RayOrigin origin_of[]; };
layout(std430, set = 0, binding = 16) buffer RayShades { RayShade shade_of[]; };
layout(std430, set = 0, binding = 21) readonly buffer SceneInfo {
    SceneHeader sh;
    VolumeSpan span[MAX_VOLUMES];
};
layout(std430, set = 0, binding = 22) readonly buffer Objects { SceneObject objects[]; };
layout(std430, set = 0, binding = 23) readonly buffer Materials { SceneMaterial materials[]; };
layout(std430, set = 0, binding = 24) readonly buffer Lights { SceneLight lights[]; };
layout(std430, set = 0, binding = 25) buffer Accumulated { int64_t acc[]; };
layout(std430, set = 0, binding = 27) buffer Requests { uint req_count; uint req_pad[3]; ShadowRequest req[]; };
// Ray slots of finished rays, in a ring the host keeps the ends of: a
// batch takes slots freed by earlier batches (from free_head, at most
// free_avail) and appends those it frees after them, so no slot is reused
// in the batch that freed it.
layout(std430, set = 0, binding = 28) buffer FreeSlots { uint freed; uint taken; uint fs_pad[2]; uint ring[]; };
layout(std430, set = 0, binding = 26) buffer Tally {
    uint ray_next;   // the next fresh ray slot
    uint pool_misses; // ray steps that read outside the resident cell's region (must stay 0)
    uint tally_pad[2];
    uint created_k[4];
    uint finished_k[4];
};

uint64_t ray_id(uint s) {
    return uint64_t(ids[s].b.x) | (uint64_t(ids[s].b.y) << 32);
}

uint ray_kind(uint s) {
    return ids[s].a.z & 0xffu;
}

uint ray_depth(uint s) {
    return (ids[s].a.z >> 8) & 0xffu;
}

// The id of child k of a ray with id `parent` (ray::child_id, splitmix64).
uint64_t child_id(uint64_t parent, uint64_t k) {
    uint64_t z = parent ^ ((k + 1ul) * 0x9e3779b97f4a7c15UL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9UL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebUL;
    return z ^ (z >> 31);
}

// One in 2^32 of a channel: a deposit loses less than this to rounding.
const float FIXED_ONE = 4294967296.0;

// Adds what a ray deposits to `pixel`; a pixel outside the image or a
// value that is not finite (a bug either way) raises OVERFLOW_DEPOSITS.
void deposit(uint pixel, vec4 rgba) {
    if (pixel >= sh.slots.z) {
        atomicOr(overflow, OVERFLOW_DEPOSITS);
        return;
    }
    if (any(isnan(rgba)) || any(greaterThan(abs(rgba), vec4(1e9)))) {
        atomicOr(overflow, OVERFLOW_DEPOSITS);
        return;
    }
    for (uint c = 0u; c < 4u; c++) {
        int64_t v = int64_t(rgba[c] * FIXED_ONE);
        if (v != 0l) {
            atomicAdd(acc[4u * pixel + c], v);
        }
    }
}

// A slot for a new ray: one freed by an earlier batch, else a fresh one
// (NO_SLOT when there is none: the overflow flag says so).
const uint NO_SLOT = 0xffffffffu;
uint take_slot() {
    uint i = atomicAdd(taken, 1u);
    if (i < p.free_avail) {
        return ring[(p.free_head + i) % sh.slots.y];
    }
    uint s = atomicAdd(ray_next, 1u);
    if (s >= sh.slots.y) {
        atomicOr(overflow, OVERFLOW_RAYS);
        return NO_SLOT;
    }
    return s;
}

// Slot s is free again from the next batch on.
void release_slot(uint s) {
    uint j = atomicAdd(freed, 1u);
    ring[(p.free_head + p.free_avail + j) % sh.slots.y] = s;
}

// The ray in slot s is done (kernel::finish): what it carries goes to its
// pixel — a shadow ray its contribution if it escaped, other rays their
// gathered colour and, escaped, the background behind it.
void finish_ray(uint s, bool escaped, bool surface) {
    uint kind = ray_kind(s);
    atomicAdd(finished_k[kind], 1u);
    float alpha = origin_of[s].ends.y;
    precise float transmit = 1.0 - alpha;
    vec3 w = shade_of[s].weight.xyz;
    vec3 rgb;
    if (kind == KIND_SHADOW) {
        rgb = escaped ? w * transmit : vec3(0.0);
    } else {
        precise vec3 c = w * shade_of[s].color.xyz;
        if (escaped) {
            precise vec3 b = w * transmit;
            c += b * sh.background.xyz;
        }
        rgb = c;
    }
    float a = kind == KIND_EYE ? (surface ? 1.0 : alpha) : 0.0;
    if (rgb != vec3(0.0) || a != 0.0) {
        deposit(ids[s].a.y, vec4(rgb, a));
    }
    release_slot(s);
}

#endif
