// The GPU tracer's queue stages (docs/algorithms.md §14): paged per-cell queues
// over a pool of fixed-size pages, with no locks and no spinning.
//   ARGS_WALK / ARGS_SCATTER / ARGS_NEWRAY (one invocation): indirect
//     dispatch sizes from the resident cell's queue length / the
//     exit-record count / the shadow requests of the batch;
//   ADMIN (one workgroup): the processed cell's pages go back to the free
//     stack, then every cell receiving rays gets the pages it needs (an
//     explicit overflow flag when the pool is exhausted, never a lost ray);
//   SCATTER: each exit record is appended to its cell's queue.
#version 460
#include "trace_common.glsl"
#include "trace_scene.glsl"

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

layout(constant_id = 0) const uint MODE = 0u;
const uint ARGS_WALK = 0u;
const uint ADMIN = 1u;
const uint SCATTER = 2u;
const uint ARGS_SCATTER = 3u;
const uint ARGS_NEWRAY = 4u;

uvec4 groups_for(uint n) {
    return uvec4(clamp((n + GROUP - 1u) / GROUP, 1u, 65535u), 1u, 1u, 0u);
}

void main() {
    uint lid = gl_LocalInvocationID.x;
    if (MODE == ARGS_WALK) {
        if (gl_GlobalInvocationID.x == 0u) {
            walk_args = p.cell == IDLE
                ? uvec4(0u, 1u, 1u, 0u)
                : groups_for(p.cell == ROOT ? p.rays : queue_len[p.cell]);
        }
    } else if (MODE == ARGS_SCATTER) {
        if (gl_GlobalInvocationID.x == 0u) {
            scatter_args = groups_for(min(exit_count, p.exit_capacity));
        }
    } else if (MODE == ARGS_NEWRAY) {
        if (gl_GlobalInvocationID.x == 0u) {
            newray_args = groups_for(min(req_count, sh.slots.w));
        }
    } else if (MODE == ADMIN) {
        uint c = p.cell;
        if (c != ROOT && c != IDLE) {
            uint np = queue_pages[c];
            int top = free_top;
            for (uint j = lid; j < np; j += GROUP) {
                free_page[uint(top) + j] = page_of[c * p.max_pages + j];
            }
            memoryBarrierBuffer();
            barrier();
            if (lid == 0u) {
                free_top = top + int(np);
                queue_pages[c] = 0u;
                queue_len[c] = 0u;
            }
            memoryBarrierBuffer();
            barrier();
        }
        // Every cell, and the outside region's queue after them.
        for (uint n = lid; n <= p.n.w; n += GROUP) {
            uint want = (queue_len[n] + incoming[n] + p.page_size - 1u) / p.page_size;
            uint have = queue_pages[n];
            if (want <= have) {
                continue;
            }
            uint need = want - have;
            int old = atomicAdd(free_top, -int(need));
            if (old < int(need) || want > p.max_pages) {
                atomicOr(overflow, 1u);
                continue;
            }
            for (uint k = 0u; k < need; k++) {
                page_of[n * p.max_pages + have + k] = free_page[uint(old) - need + k];
            }
            queue_pages[n] = want;
        }
    } else {
        uint stride = gl_NumWorkGroups.x * GROUP;
        uint n = min(exit_count, p.exit_capacity);
        for (uint i = gl_GlobalInvocationID.x; i < n; i += stride) {
            uvec2 e = exit_rec[i];
            uint pos = atomicAdd(queue_len[e.y], 1u);
            uint k = pos / p.page_size;
            if (k >= queue_pages[e.y]) {
                atomicOr(overflow, 1u);
                continue;
            }
            page_slot[page_of[e.y * p.max_pages + k] * p.page_size + pos % p.page_size] = e.x;
            place[e.x] = e.y;
        }
    }
}
