// Gathers the level-of-detail requests of one frame (`raycast_lod.comp`)
// for the host: per listed page entry its priority and ray count, and
// clears exactly what the frame set (its bit, priority and count), so a
// frame's GPU work on requests is bounded by the requests, never by the
// volume's tiles. The count itself is reset by the frame afterwards.
#version 460
#extension GL_GOOGLE_include_directive : require

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

layout(std430, set = 0, binding = 0) buffer Requests {
    uint req_count;
    uint req_capacity;
    uint req_pad[2];
    uint req_list[];
};
layout(std430, set = 0, binding = 1) buffer ReqBits { uint req_bits[]; };
layout(std430, set = 0, binding = 2) buffer ReqPriority { uint req_priority[]; };
layout(std430, set = 0, binding = 3) buffer ReqRays { uint req_rays[]; };
// x: requests made (may exceed the capacity), y: listed; then per listed
// request (page entry, priority, rays, 0).
layout(std430, set = 0, binding = 4) writeonly buffer Gathered {
    uvec4 header;
    uvec4 entries[];
};

void main() {
    uint i = gl_GlobalInvocationID.x;
    uint n = min(req_count, req_capacity);
    if (i == 0u) {
        header = uvec4(req_count, n, 0u, 0u);
    }
    if (i >= n) {
        return;
    }
    uint e = req_list[i];
    entries[i] = uvec4(e, req_priority[e], req_rays[e], 0u);
    req_priority[e] = 0u;
    req_rays[e] = 0u;
    atomicAnd(req_bits[e >> 5], ~(1u << (e & 31u)));
}
