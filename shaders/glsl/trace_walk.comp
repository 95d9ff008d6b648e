// The GPU tracer's walk and march stages (ALGORITHMS.md §14). Without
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
// included. Every finished ray leaves a deposit record.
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

#include "trace_scene.glsl"
#include "trace_volume.glsl"
#include "trace_surface.glsl"

// kernel::advance in resident cell c.
void advance_cell(uint s, uint c) {
    RayWalk r = walk[s];
    float t_exit;
    vec3 next;
    uint entered = cell_step(c, r.at.xyz, r.at.w, r.dir.xyz, t_exit, next);
    float seg = entered == OUTSIDE ? r.dir.w : min(t_exit, r.dir.w);
    float t_end = origin_of[s].ends.x;
    bool reached = t_end <= seg;
    if (march_volume(s, min(seg, t_end)) == MARCH_TERMINATED) {
        finish_ray(s, false, false);
        return;
    }
    if (settle_reached(s, reached)) {
        return;
    }
    walk[s].at = vec4(next, t_exit);
    route(s, pass_empty(s, entered));
}

void main() {
    uint stride = gl_NumWorkGroups.x * GROUP;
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
            if (c == sh.slots.x) {
                advance_outside(s);
            } else {
                advance_cell(s, c);
            }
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
