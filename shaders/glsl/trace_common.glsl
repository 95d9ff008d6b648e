// The GPU ray tracer's shared state (docs/algorithms.md §14): parameters, the
// ray record in structure-of-arrays streams, paged per-cell queues, exit
// records, the cell-tree hash and the cell walk. Host mirrors of every
// struct are in shaders/src/trace.rs, tested against this SPIR-V.
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#extension GL_EXT_shader_atomic_int64 : require

const uint ROOT = 0xffffffffu;    // cell-tree root / "no node"
const uint OUTSIDE = 0xffffffffu; // the outside region, as a place
const uint IDLE = 0xfffffffeu;    // no cell: a GPU-scheduled frame is done or halted
const uint MAX_CELLS = 512u;
const uint GROUP = 64u;
const uint64_t EMPTY_KEY = 0xffffffffffffffffUL;

struct TraceParams {
    vec4 lo;          // grid bounds
    vec4 hi;
    uvec4 n;          // cells per axis; w: cell count
    uint cell;        // cell processed by this batch (ROOT: none)
    uint rays;        // ray slots
    uint page_size;   // ray slots per queue page
    uint max_pages;   // pages in the pool (and the page-table stride)
    uint tree_capacity; // cell-tree hash slots (a power of two)
    uint exit_capacity;
    uint free_head;   // traced frames: where the free ray slots start in their ring
    uint free_avail;  // and how many were free when the batch began
};

// The ray record, one stream per group of fields (each 16-byte aligned),
// the same state as the CPU tracer's TraceRay.
struct RayWalk {
    vec4 at;     // xyz: where the walk is (snapped onto cell faces); w: t_at
    vec4 dir;    // xyz: unit direction; w: box_out
};
struct RayIds {
    uvec4 a;     // tag, pixel, kind | depth << 8 | entered << 16, hit
    uvec4 b;     // id (lo, hi), next_k (lo, hi)
};
struct RayOrigin {
    vec4 origin; // xyz: ray origin; w: box_in
    vec4 ends;   // t_end, alpha, alpha_stop, unused
};
struct RayShade {
    vec4 color;  // premultiplied colour gathered; w unused
    vec4 weight; // throughput (shadow rays: the contribution carried)
    vec4 normal; // surface normal at t_end
    vec4 prev;   // last sample value per volume (NaN: none)
};

layout(std430, set = 0, binding = 0) readonly buffer Params { TraceParams p; };
layout(std430, set = 0, binding = 1) buffer RayWalks { RayWalk walk[]; };
layout(std430, set = 0, binding = 2) buffer RayIdss { RayIds ids[]; };
layout(std430, set = 0, binding = 3) buffer Places { uint place[]; };
layout(std430, set = 0, binding = 4) buffer TreeKeys { uint64_t tree_key[]; };
layout(std430, set = 0, binding = 5) buffer TreeNodes { uvec4 tree_node[]; }; // cell, parent, generation, rays
layout(std430, set = 0, binding = 6) buffer Queues {
    uint queue_len[MAX_CELLS];
    uint queue_pages[MAX_CELLS];
    uint incoming[MAX_CELLS];
};
layout(std430, set = 0, binding = 7) buffer PageTable { uint page_of[]; };
layout(std430, set = 0, binding = 8) buffer PageData { uint page_slot[]; };
layout(std430, set = 0, binding = 9) buffer FreePages { int free_top; uint free_pad[3]; uint free_page[]; };
layout(std430, set = 0, binding = 10) buffer Exits { uint exit_count; uint exit_pad[3]; uvec2 exit_rec[]; };
layout(std430, set = 0, binding = 11) buffer Control {
    uint overflow;   // bit 0: queue pages, 1: exit records, 2: cell-tree hash
    uint finished;   // rays that left the volume box this frame
    uint tree_nodes; // nodes created
    uint walked;     // ray steps taken
};
layout(std430, set = 0, binding = 12) buffer Args { uvec4 walk_args; uvec4 scatter_args; uvec4 newray_args; };
// Fixed paths (the PATHS variant of the walk): each ray's cells in order.
layout(std430, set = 0, binding = 13) readonly buffer Paths { uint path_cell[]; };
layout(std430, set = 0, binding = 14) buffer PathPos { uvec4 path_of[]; }; // start, length, position

// --- The cell walk (a port of CellGrid::step; `precise` keeps the
// arithmetic unfused, as on the CPU) -------------------------------------

uvec3 cell_coords(uint c) {
    return uvec3(c % p.n.x, c / p.n.x % p.n.y, c / (p.n.x * p.n.y));
}

uint cell_flat(uvec3 k) {
    return (k.z * p.n.y + k.y) * p.n.x + k.x;
}

// Plane position of boundary k on axis a.
float cell_plane(uint a, uint k) {
    if (k == p.n[a]) {
        return p.hi[a];
    }
    precise float size = (p.hi[a] - p.lo[a]) / float(p.n[a]);
    precise float x = p.lo[a] + float(k) * size;
    return x;
}

// One step of the walk: from cell c at point `at` (parameter t) along dir,
// out through the nearest face(s); returns the place entered and sets the
// exit parameter and point. Every axis whose face is reached moves one cell.
uint cell_step(uint c, vec3 at, float t, vec3 dir, out float t_exit, out vec3 next) {
    uvec3 k = cell_coords(c);
    float inf = uintBitsToFloat(0x7f800000u);
    precise float tf[3];
    for (uint a = 0u; a < 3u; a++) {
        tf[a] = inf;
        if (dir[a] != 0.0) {
            float plane = dir[a] > 0.0 ? cell_plane(a, k[a] + 1u) : cell_plane(a, k[a]);
            precise float q = (plane - at[a]) / dir[a];
            tf[a] = t + q;
        }
    }
    t_exit = max(min(min(tf[0], tf[1]), tf[2]), t);
    ivec3 kn = ivec3(k);
    for (uint a = 0u; a < 3u; a++) {
        precise float x = at[a] + (t_exit - t) * dir[a];
        next[a] = x;
        if (dir[a] != 0.0 && tf[a] <= t_exit) {
            next[a] = dir[a] > 0.0 ? cell_plane(a, k[a] + 1u) : cell_plane(a, k[a]);
            kn[a] += dir[a] > 0.0 ? 1 : -1;
        }
    }
    if (any(lessThan(kn, ivec3(0))) || any(greaterThanEqual(kn, ivec3(p.n.xyz)))) {
        return OUTSIDE;
    }
    uvec3 ku = uvec3(kn);
    for (uint a = 0u; a < 3u; a++) {
        next[a] = clamp(next[a], cell_plane(a, ku[a]), cell_plane(a, ku[a] + 1u));
    }
    return cell_flat(ku);
}

// --- The cell-tree: a wait-free hash keyed on (parent, cell) -------------
// One 64-bit compare-and-swap per insert and at most `tree_capacity`
// probes; the slot is the node id. No invocation waits for another: the
// creator writes the node's cell, parent and generation after winning the
// slot, and only later batches read them (parents always come from an
// earlier dispatch).

uint64_t tree_hash(uint64_t x) {
    x ^= x >> 33;
    x *= 0xff51afd7ed558ccdUL;
    x ^= x >> 33;
    x *= 0xc4ceb9fe1a85ec53UL;
    x ^= x >> 33;
    return x;
}

// The node of `parent`'s child of `cell` (created if missing), with its
// ray count incremented; ROOT (and the overflow flag) when the table is full.
uint tree_enter(uint parent, uint cell) {
    uint64_t key = (uint64_t(parent + 1u) << 32) | uint64_t(cell);
    uint mask = p.tree_capacity - 1u;
    uint h = uint(tree_hash(key)) & mask;
    for (uint probe = 0u; probe < p.tree_capacity; probe++) {
        uint64_t old = atomicCompSwap(tree_key[h], EMPTY_KEY, key);
        if (old == EMPTY_KEY) {
            // Generation: one more than the nearest ancestor of this cell.
            uint gen = 1u;
            uint a = parent;
            for (uint guard = 0u; a != ROOT && guard < p.tree_capacity; guard++) {
                if (tree_node[a].x == cell) {
                    gen = tree_node[a].z + 1u;
                    break;
                }
                a = tree_node[a].y;
            }
            tree_node[h].x = cell;
            tree_node[h].y = parent;
            tree_node[h].z = gen;
            atomicAdd(tree_node[h].w, 1u);
            atomicAdd(tree_nodes, 1u);
            return h;
        }
        if (old == key) {
            atomicAdd(tree_node[h].w, 1u);
            return h;
        }
        h = (h + 1u) & mask;
    }
    atomicOr(overflow, 4u);
    return ROOT;
}

// Appends an exit record: ray `slot` goes to the queue of cell `cell`.
void push_exit(uint slot, uint cell) {
    uint i = atomicAdd(exit_count, 1u);
    if (i >= p.exit_capacity) {
        atomicOr(overflow, 2u);
        return;
    }
    exit_rec[i] = uvec2(slot, cell);
    atomicAdd(incoming[cell], 1u);
}
