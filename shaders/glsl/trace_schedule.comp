// The GPU tracer's scheduler (one invocation, run after every batch of a
// frame scheduled on the GPU): it does what the host loop of a
// host-scheduled frame does after reading a batch's queue lengths back —
// the free ray slots' ring advanced, overflow stopped on, the outside
// region's queue drained, the picked cell's queue drained, then the next
// cell chosen: the next cell of the planned schedule with rays queued
// (skipping empty ones), else max-work (the longest queue, ties to the
// lowest cell, as on the CPU) — and the pick recorded, the LRU of resident
// cells touched (a fetch when the cell was not resident). A fetch whose
// cell data must come from the host halts the loop (the host uploads it
// and resumes) unless a pool slot still holds the cell's voxels from an
// earlier frame; a resident cell's data table is switched here. Halted or
// done, it sets the cell to IDLE and the stages after it do nothing.
#version 460

layout(local_size_x = 1, local_size_y = 1, local_size_z = 1) in;

const uint IDLE = 0xfffffffeu;
const uint NONE = 0xffffffffu;
const uint MAX_CELLS = 512u;
const uint MAX_LRU = 64u;
const uint RUNNING = 0u;
const uint DONE = 1u;
const uint FETCH = 2u;
const uint OVERFLOWED = 3u;
const uint PICKS_FULL = 4u;

struct TraceParams {
    vec4 lo;
    vec4 hi;
    uvec4 n;
    uint cell;
    uint rays;
    uint page_size;
    uint max_pages;
    uint tree_capacity;
    uint exit_capacity;
    uint free_head;
    uint free_avail;
};

layout(std430, set = 0, binding = 0) buffer Params { TraceParams p; };
layout(std430, set = 0, binding = 6) readonly buffer Queues {
    uint queue_len[MAX_CELLS];
    uint queue_pages[MAX_CELLS];
    uint incoming[MAX_CELLS];
};
layout(std430, set = 0, binding = 11) readonly buffer Control {
    uint overflow;
    uint finished;
    uint tree_nodes;
    uint walked;
};
layout(std430, set = 0, binding = 28) readonly buffer FreeSlots { uint freed; uint taken; };
layout(std430, set = 0, binding = 29) buffer Resident { uvec4 resident[8]; };
// The scheduler's state (host mirror: GpuSchedule in walker/gpu_schedule.rs).
layout(std430, set = 0, binding = 30) buffer Sched {
    uint status;
    uint cur;        // the cell being drained (NONE before the first pick)
    uint pos;        // next entry of the planned schedule
    uint list_len;
    uint peeled;     // 1: picks past the schedule count as leftovers
    uint picks;
    uint fetches;
    uint batches;
    uint leftovers;
    uint capacity;   // resident cells (the LRU's size)
    uint lru_n;
    uint ring;       // ray slots in the free ring (0: none)
    uint needs_data; // 1: a fetched cell's data come from the host
    uint volumes;
    uint picks_cap;
    uint want;       // the cell to fetch (FETCH), the overflow flags (OVERFLOWED)
    uvec4 stride;    // per volume: voxels per pool slot
    uint lru[MAX_LRU];         // least recently used first
    uint slot_of[MAX_CELLS];   // the pool slot holding each resident cell
    uint held[MAX_LRU];        // the cell whose voxels each slot holds (NONE: none)
    uint kept;                 // fetches whose cell its slot still held
};
// One buffer (stages may bind at most 32 storage buffers): the planned
// schedule (LIST_CAP words), the picks (PICKS_CAP words), then per cell
// and volume its region's origin and size (xyz), two uvec4.
layout(std430, set = 0, binding = 31) buffer SchedData { uint data[]; };
const uint LIST_CAP = 65536u;
const uint PICKS_AT = LIST_CAP;
const uint PICKS_CAP = 65536u;
const uint REGIONS_AT = PICKS_AT + PICKS_CAP;

uvec4 region_word(uint i) {
    uint at = REGIONS_AT + 4u * i;
    return uvec4(data[at], data[at + 1u], data[at + 2u], data[at + 3u]);
}

void halt(uint why) {
    status = why;
    p.cell = IDLE;
}

// Touches cell c in the LRU; true when it was not resident (a fetch).
bool touch(uint c) {
    for (uint i = 0u; i < lru_n; i++) {
        if (lru[i] == c) {
            for (uint j = i; j + 1u < lru_n; j++) {
                lru[j] = lru[j + 1u];
            }
            lru[lru_n - 1u] = c;
            return false;
        }
    }
    if (lru_n == capacity) {
        for (uint j = 0u; j + 1u < lru_n; j++) {
            lru[j] = lru[j + 1u];
        }
        lru_n -= 1u;
    }
    lru[lru_n] = c;
    lru_n += 1u;
    return true;
}

void main() {
    if (status != RUNNING) {
        p.cell = IDLE;
        return;
    }
    if (p.cell != IDLE) {
        // The batch that just ran: the ring of free ray slots, as the host
        // loop advances it (those taken leave its head, those freed join).
        if (ring > 0u) {
            uint t = min(taken, p.free_avail);
            p.free_head = (p.free_head + t) % ring;
            p.free_avail = p.free_avail - t + freed;
        }
        if (overflow != 0u) {
            want = overflow;  // for the host's error naming what is full
            halt(OVERFLOWED);
            return;
        }
    }
    uint cells = p.n.w;
    if (queue_len[cells] > 0u) {
        p.cell = cells;
        batches += 1u;
        return;
    }
    if (cur != NONE && queue_len[cur] > 0u) {
        p.cell = cur;
        batches += 1u;
        return;
    }
    uint c = NONE;
    while (pos < list_len) {
        uint x = data[pos];
        pos += 1u;
        if (x < cells && queue_len[x] > 0u) {
            c = x;
            break;
        }
    }
    if (c == NONE) {
        uint best = 0u;
        for (uint i = 0u; i < cells; i++) {
            if (queue_len[i] > best) {
                best = queue_len[i];
                c = i;
            }
        }
        if (c != NONE && peeled == 1u) {
            leftovers += 1u;
        }
    }
    if (c == NONE) {
        halt(DONE);
        return;
    }
    if (picks >= picks_cap) {
        halt(PICKS_FULL);
        return;
    }
    data[PICKS_AT + picks] = c;
    picks += 1u;
    bool fetched = touch(c);
    fetches += fetched ? 1u : 0u;
    cur = c;
    if (needs_data == 1u) {
        if (fetched) {
            // Still in a slot from an earlier frame (the host's Slots
            // never reuse a slot that holds a resident cell): no upload.
            uint at = NONE;
            for (uint i = 0u; i < capacity; i++) {
                if (held[i] == c) {
                    at = i;
                }
            }
            if (at == NONE) {
                want = c;
                halt(FETCH);
                return;
            }
            slot_of[c] = at;
            kept += 1u;
        }
        // A resident cell: point the march's data table at its slot.
        for (uint v = 0u; v < volumes; v++) {
            uvec4 o = region_word((c * 4u + v) * 2u);
            uvec4 s = region_word((c * 4u + v) * 2u + 1u);
            resident[2u * v] = uvec4(o.xyz, slot_of[c] * stride[v]);
            resident[2u * v + 1u] = uvec4(s.xyz, 0u);
        }
    }
    p.cell = c;
    batches += 1u;
}
