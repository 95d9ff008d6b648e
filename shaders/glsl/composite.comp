// Sort-last compositing (docs/algorithms.md §13): one step of
// F(front, back) = (C1 + (1 - a1) C2, a1 + (1 - a1) a2) on premultiplied
// RGBA images that each cover a screen rectangle (transparent outside it).
// A step runs over the pixels of `area` only. IN_PLACE (chain): the
// destination is the front image, read and written per pixel; otherwise
// (tree) front and back are read and the destination written.
#version 460

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

layout(constant_id = 0) const bool IN_PLACE = false;

// Rectangles [x0, y0, x1, y1) in frame pixels; an image holds its
// rectangle's first pixel at its origin.
layout(std430, set = 0, binding = 0) readonly buffer Step {
    ivec4 area;
    ivec4 front_rect;
    ivec4 back_rect;
    ivec4 dst_rect;
};
layout(set = 0, binding = 1, rgba32f) uniform readonly image2D front;
layout(set = 0, binding = 2, rgba32f) uniform readonly image2D back;
layout(set = 0, binding = 3, rgba32f) uniform image2D dst;

bool inside(ivec2 px, ivec4 r) {
    return px.x >= r.x && px.y >= r.y && px.x < r.z && px.y < r.w;
}

void main() {
    ivec2 px = area.xy + ivec2(gl_GlobalInvocationID.xy);
    if (px.x >= area.z || px.y >= area.w) {
        return;
    }
    vec4 f = vec4(0.0);
    if (IN_PLACE) {
        f = imageLoad(dst, px - dst_rect.xy);
    } else if (inside(px, front_rect)) {
        f = imageLoad(front, px - front_rect.xy);
    }
    vec4 b = inside(px, back_rect) ? imageLoad(back, px - back_rect.xy) : vec4(0.0);
    imageStore(dst, px - dst_rect.xy, f + (1.0 - f.a) * b);
}
