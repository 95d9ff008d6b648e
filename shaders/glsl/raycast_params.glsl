// Host/GPU shared: the per-frame parameters of the ray-cast pass.
// Mirrored by `flexblock_shaders::RaycastParams` (#[repr(C)]); only vec4 and
// uvec4 members, so std140 and std430 agree, and the layout is tested
// against the SPIR-V's member offsets.
#ifndef RAYCAST_PARAMS_GLSL
#define RAYCAST_PARAMS_GLSL

struct RaycastParams {
    vec4 eye;      // xyz: eye or eye-plane centre; w: 1 perspective, 0 orthographic
    vec4 forward;  // xyz: view direction; w: step ds (world units)
    vec4 right;    // xyz: image-plane half width; w: ds / ds_ref
    vec4 up;       // xyz: image-plane half height; w: early-termination threshold
    vec4 box_lo;   // xyz: volume box; w: data value = texel * scale + bias: scale
    vec4 box_hi;   // xyz: volume box; w: bias
    vec4 origin;   // xyz: centre of voxel (0,0,0); w: unused
    vec4 spacing;  // xyz: voxel spacing; w: minimum gradient length for shading
    vec4 phong;    // ka, kd, ks, shininess
    uvec4 dims;    // xyz: voxel counts; w: transfer-function control points
    uvec4 image;   // x: width, y: height, z, w: unused
    vec4 clip_lo;  // xyz: the kept box (world); w: 1 when a box clips
    vec4 clip_hi;  // xyz: the kept box (world); w: 1 when a plane clips
    vec4 clip_plane; // xyz: normal n, w: offset d (world): keeps n·x <= d
};

struct TfPoint {
    vec4 rgba;   // straight colour, opacity per ds_ref
    vec4 value;  // x: data value
};

#endif
