// The GPU tracer's walk and march stages (docs/algorithms.md §14). Without
// VOLUME, the fixed-path kernel of contract (a): every ray of the resident
// cell's queue takes one step of the cell walk; a ray entering another cell
// is tagged with the cell-tree node of that cell and leaves an exit record
// for the scatter stage; a ray leaving the volume box finishes. START
// places the rays in their first cells instead (tagged with the root's
// child). PATHS moves each ray to the next cell of a given path instead of
// stepping through the grid (paths may revisit cells: the cell-tree's
// generations).
//
// With VOLUME, the tracer itself, as the CPU tracer's kernel::advance: a
// ray of the resident cell takes its volume samples there
// (trace_volume.glsl), then ends (opaque enough), meets its surface — shaded
// there, spawning what the effects allow (trace_surface.glsl) — or moves on
// to the next place with work. The batch of the outside region
// (p.cell = the outside queue) enters rays into the grid or settles them;
// the start batch queues every eye ray where it starts, the outside region
// included. Every finished ray adds what it carries into its pixel.
#version 460
#include "trace_common.glsl"

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

layout(constant_id = 0) const bool START = false;
layout(constant_id = 1) const bool PATHS = false;
layout(constant_id = 2) const bool VOLUME = false;
layout(constant_id = 3) const bool SHADING = false;
layout(constant_id = 4) const bool SURFACES = false;
layout(constant_id = 5) const bool SHADOWS = false;
layout(constant_id = 6) const bool REFLECTION = false;
layout(constant_id = 7) const bool REFRACTION = false;
// The scene's volume count (a constant, so the loops over volumes unroll
// and one volume's parameters are read from a fixed place) and whether
// any declares an iso-surface.
layout(constant_id = 8) const uint VOLUMES = 1u;
layout(constant_id = 9) const bool ISO = false;
// Volume shadows: the march asks for shadow rays, and the NEWRAY variant
// (the new-ray stage, dispatched after the march) makes them.
layout(constant_id = 10) const bool VSHADOWS = false;
layout(constant_id = 11) const bool NEWRAY = false;

#include "trace_scene.glsl"
#include "trace_volume.glsl"
#include "trace_surface.glsl"

// kernel::advance in resident cell c: STEP_MOVES with the next place,
// STEP_SURFACE with the surface to shade, or STEP_DONE.
uint advance_cell(uint s, uint c, out uint next_place, out Surface sf) {
    RayWalk r = walk[s];
    float t_exit;
    vec3 next;
    next_place = cell_step(c, r.at.xyz, r.at.w, r.dir.xyz, t_exit, next);
    float seg = next_place == OUTSIDE ? r.dir.w : min(t_exit, r.dir.w);
    float t_end = origin_of[s].ends.x;
    bool reached = t_end <= seg;
    IsoCrossing iso;
    uint marched = march_volume(s, min(seg, t_end), iso);
    if (marched == MARCH_TERMINATED) {
        finish_ray(s, false, false);
        return STEP_DONE;
    }
    if (VSHADOWS && marched == MARCH_WAVE) {
        return STEP_WAVE;
    }
    if (ISO && marched == MARCH_ISO) {
        sf = iso_surface(s, iso);
        return STEP_SURFACE;
    }
    uint step = settle_reached(s, reached, sf);
    if (step == STEP_MOVES) {
        walk[s].at = vec4(next, t_exit);
    }
    return step;
}

// One ray of the resident place's queue (the tracer proper): its step
// there, the shading at its surface if it ends on one, then the queuing of
// the ray itself (if it goes on) and of every ray it spawned, each passing
// through cells with no work first. A ray in the outside region (or
// leaving the box for it) is not queued there: what the outside region's
// batch would do to it — enter the box, or settle at its surface, light or
// away, spawning — is done here at once (it depends on nothing but the
// ray), so mirrors outside the box cost no extra batches. One call site per
// stage keeps the inlined shader small: the rays to handle are a stack
// linked through path_of[].x.
void trace_one(uint s, uint c) {
    uint next = OUTSIDE;
    Surface sf;
    uint step = STEP_MOVES;
    // The march, outside the loop below (which only enters, settles and
    // queues rays): a smaller loop body for the compiler.
    if (c != sh.slots.x) {
        step = advance_cell(s, c, next, sf);
    }
    if (missed) {
        atomicAdd(pool_misses, 1u);
    }
    uint x = s;
    uint todo = NO_CHILD;
    for (;;) {
        if (x != s) {
            next = place[x]; // a ray spawned here: where it starts
            step = STEP_MOVES;
        }
        // At most: pass through cells, enter from outside, pass through
        // again, settle.
        for (uint round = 0u; round < 3u && step == STEP_MOVES; round++) {
            if (next == OUTSIDE) {
                step = advance_outside(x, next, sf);
            }
            if (step == STEP_MOVES) {
                next = pass_empty(x, next);
                if (next != OUTSIDE) {
                    break;
                }
            }
        }
        if (step == STEP_MOVES) {
            route(x, next);
        }
        if (VSHADOWS && step == STEP_WAVE) {
            push_exit(x, c); // its cell again: no new cell-tree node
        }
        if (SURFACES && step == STEP_SURFACE) {
            // Its children go on the stack.
            uint chain = shade_surface(x, sf);
            for (uint y = chain; y != NO_CHILD;) {
                uint after = path_of[y].x;
                path_of[y].x = todo;
                todo = y;
                y = after;
            }
        }
        if (todo == NO_CHILD) {
            return;
        }
        x = todo;
        todo = path_of[x].x;
    }
}

// The new-ray stage: the shadow rays this batch's volume samples asked
// for, made (TraceRay::new; light hidden by opaque geometry: finished at
// once) and queued. A shadow ray from a sample starts one step on: the
// sample it comes from is not in its own way.
void new_rays(uint i) {
    ShadowRequest rq = req[i];
    if (rq.b.y == 0u) {
        return;
    }
    vec3 o = rq.origin.xyz;
    vec3 l = rq.dir.xyz;
    float geo = transmission(o, l, rq.origin.w);
    uint chain = NO_CHILD;
    uint64_t id = uint64_t(rq.a.x) | (uint64_t(rq.a.y) << 32);
    spawn(rq.a.z, rq.a.w, o, l, KIND_SHADOW, rq.b.x, id, rq.weight.xyz, rq.origin.w, geo, chain);
    if (chain != NO_CHILD) {
        if (ids[chain].b.z == 0u && ids[chain].b.w == 0u) {
            ids[chain].b.z = 1u;
        }
        route(chain, pass_empty(chain, place[chain]));
    }
}

void main() {
    uint stride = gl_NumWorkGroups.x * GROUP;
    if (NEWRAY) {
        uint n = min(req_count, sh.slots.w);
        for (uint i = gl_GlobalInvocationID.x; i < n; i += stride) {
            new_rays(i);
        }
        return;
    }
    if (VOLUME && p.cell == ROOT) {
        for (uint s = gl_GlobalInvocationID.x; s < p.rays; s += stride) {
            route(s, place[s]);
        }
        return;
    }
    if (START) {
        for (uint s = gl_GlobalInvocationID.x; s < p.rays; s += stride) {
            uint c = place[s];
            if (c == OUTSIDE) {
                continue;
            }
            ids[s].a.x = tree_enter(ROOT, c);
            push_exit(s, c);
        }
        return;
    }
    uint c = p.cell;
    uint n = queue_len[c];
    for (uint i = gl_GlobalInvocationID.x; i < n; i += stride) {
        uint page = page_of[c * p.max_pages + i / p.page_size];
        uint s = page_slot[page * p.page_size + i % p.page_size];
        atomicAdd(walked, 1u);
        if (VOLUME) {
            trace_one(s, c);
            continue;
        }
        uint entered;
        if (PATHS) {
            uvec4 path = path_of[s];
            entered = path.z + 1u < path.y ? path_cell[path.x + path.z + 1u] : OUTSIDE;
            path_of[s].z = path.z + 1u;
        } else {
            RayWalk r = walk[s];
            float t_exit;
            vec3 next;
            entered = cell_step(c, r.at.xyz, r.at.w, r.dir.xyz, t_exit, next);
            walk[s].at = vec4(next, t_exit);
        }
        if (entered == OUTSIDE) {
            place[s] = OUTSIDE;
            atomicAdd(finished, 1u);
        } else {
            ids[s].a.x = tree_enter(ids[s].a.x, entered);
            push_exit(s, entered);
        }
    }
}
