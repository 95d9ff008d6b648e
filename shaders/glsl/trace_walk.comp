// The GPU tracer's march stage for the fixed-path kernel (ALGORITHMS.md
// §14, contract (a)): every ray of the resident cell's queue takes one step
// of the cell walk; a ray entering another cell is tagged with the
// cell-tree node of that cell and leaves an exit record for the scatter
// stage; a ray leaving the volume box finishes. START places the eye rays
// in their first cells instead (tagged with the root's child). PATHS moves
// each ray to the next cell of a given path instead of stepping through
// the grid (paths may revisit cells: the cell-tree's generations). VOLUME
// takes the ray's volume samples in the cell before it moves on
// (trace_volume.glsl); a ray that becomes opaque enough finishes there.
#version 460
#include "trace_common.glsl"
#include "trace_volume.glsl"

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

layout(constant_id = 0) const bool START = false;
layout(constant_id = 1) const bool PATHS = false;
layout(constant_id = 2) const bool VOLUME = false;
layout(constant_id = 3) const bool SHADING = false;

void main() {
    uint stride = gl_NumWorkGroups.x * GROUP;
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
            if (VOLUME) {
                // The samples before the ray leaves the cell (or the box);
                // the scene has no surfaces, so t_end is never reached.
                float seg = entered == OUTSIDE ? r.dir.w : min(t_exit, r.dir.w);
                if (march_volume(s, seg, SHADING)) {
                    entered = OUTSIDE;
                } else if (entered != OUTSIDE) {
                    entered = pass_empty(s, entered);
                }
            }
        }
        atomicAdd(walked, 1u);
        if (entered == OUTSIDE) {
            place[s] = OUTSIDE;
            atomicAdd(finished, 1u);
        } else {
            ids[s].a.x = tree_enter(ids[s].a.x, entered);
            push_exit(s, entered);
        }
    }
}
