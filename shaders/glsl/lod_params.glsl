// Host/GPU shared: the parameters of the level-of-detail ray cast
// (`raycast_lod.comp`) and its request gathering (`lod_requests.comp`).
// Mirrored by `flexblock_shaders::LodParams`; only uvec4/vec4 members.
//
// Every level of the pyramid has its own grid, tiles and block of page
// entries in one table. A ray samples level l at t = j * ds_l (ds_l =
// ds * 2^l): the finest level for j in [first sample, 2M), every coarser
// level for j in [M, 2M), the coarsest for j >= M, where M (`bands.x`) is
// the sample count that makes a pixel's footprint at t cover about one
// voxel of the level (the host computes it from the camera and the bias).
// Band edges M * ds_l are multiples of both levels' steps, so no interval
// is left out or counted twice.
#ifndef LOD_PARAMS_GLSL
#define LOD_PARAMS_GLSL

const uint MAX_LEVELS = 16u;
// A page entry not resident and not yet classified by the host: rays
// request it and read the finest resident coarser level instead.
const uint PAGE_MISSING = 5u;
// Transmittance is quantised to this for the requests' priority.
const float PRIORITY_SCALE = 65535.0;

struct LodLevel {
    uvec4 dims;    // xyz: voxels of the level; w: its first page entry
    uvec4 tiles;   // xyz: tiles per axis; w: unused
    vec4 origin;   // xyz: centre of voxel 0 (world); w: opacity exponent ds_l / ds_ref
    vec4 spacing;  // xyz: voxel spacing (world); w: the level's sample step ds_l
};

struct LodParams {
    uvec4 bands;   // x: M; y: finest level sampled; z: coarsest level sampled; w: TF table entries per level
    uvec4 atlas;   // xyz: slots per axis of an atlas; w: slot side P + 2*APRON
    uvec4 bits;    // x: block-bit words per slot; y: blocks per tile side; z: tile side P; w: the pinned (coarsest) level
    vec4 table;    // x: value of table entry 0; y: entries per data unit; z: atlas slots (per atlas); w: unused
    uvec4 rect;    // pixels [rect.xy, rect.zw) rendered
    uvec4 region;  // x: boxes of the render's region (0: the whole volume)
    LodLevel levels[MAX_LEVELS];
};

#endif
