// A frame's premultiplied RGBA32F image onto a swapchain-sized image of
// 8-bit texels, on the GPU (the viewer's present path, no readback): each
// target texel takes the source pixel (x * sw / tw, y * sh / th) (nearest,
// as the host path scales), composited over the background and encoded
// with the PNG writer's formula (`Image::to_rgb8`: alpha clamped, non-finite
// values 0, the sRGB curve, v * 255 + 0.5 truncated). Texels are packed
// into one uint in the swapchain's byte order, so a copy into the
// swapchain image keeps the bytes as they are.
#version 460

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image2D src;
layout(set = 0, binding = 1, r32ui) uniform writeonly uimage2D dst;
layout(std140, set = 0, binding = 2) uniform Params {
    vec4 background;
    uvec4 info;  // x: 1 for BGRA byte order, 0 for RGBA
};

bool finite(float v) {
    return !isnan(v) && !isinf(v);
}

uint to_srgb8(float linear) {
    float v = finite(linear) ? clamp(linear, 0.0, 1.0) : 0.0;
    float s = v <= 0.0031308 ? 12.92 * v : 1.055 * pow(v, 1.0 / 2.4) - 0.055;
    return uint(s * 255.0 + 0.5);
}

void main() {
    ivec2 t = ivec2(gl_GlobalInvocationID.xy);
    ivec2 tsize = imageSize(dst);
    if (t.x >= tsize.x || t.y >= tsize.y) {
        return;
    }
    ivec2 ssize = imageSize(src);
    ivec2 s = min(ivec2((uvec2(t) * uvec2(ssize)) / uvec2(tsize)), ssize - 1);
    vec4 p = imageLoad(src, s);
    float a = finite(p.a) ? clamp(p.a, 0.0, 1.0) : 0.0;
    uint r = to_srgb8(p.r + (1.0 - a) * background.r);
    uint g = to_srgb8(p.g + (1.0 - a) * background.g);
    uint b = to_srgb8(p.b + (1.0 - a) * background.b);
    uint texel = info.x == 1u
        ? (b | (g << 8) | (r << 16) | (255u << 24))
        : (r | (g << 8) | (b << 16) | (255u << 24));
    imageStore(dst, t, uvec4(texel, 0u, 0u, 0u));
}
