// Host/GPU shared: the brick pool's layout for the bricked ray-cast pass,
// and the page-table entry states (docs/algorithms.md §12). Mirrored by
// `flexblock_shaders::BrickParams`; only uvec4/vec4 members, so std140 and
// std430 agree.
#ifndef BRICK_PARAMS_GLSL
#define BRICK_PARAMS_GLSL

struct BrickParams {
    uvec4 tiles;   // xyz: tiles per axis; w: tile side P
    uvec4 atlas;   // xyz: slots per axis in the atlas; w: slot side P + 2*APRON
    uvec4 blocks;  // xyz: 8^3 blocks per axis; w: transfer-function table entries
    vec4 extent;   // xyz: atlas extent in texels (hardware filtering); w: unused
    vec4 table;    // x: value of table entry 0; y: entries per data unit; zw: unused
};

// Colour modes (specialization constant COLOUR): scalar data; colour from
// rgb(a) data with opacity from the TF over luminance; or from alpha.
const uint COLOUR_SCALAR = 0u;
const uint COLOUR_LUMINANCE = 1u;
const uint COLOUR_ALPHA = 2u;

// Gradient modes (specialization constant GRADIENT).
const uint GRADIENT_EXACT = 0u;       // central differences of the exact trilinear field
const uint GRADIENT_FILTERED = 1u;    // central differences of hardware-filtered samples
const uint GRADIENT_PRECOMPUTED = 2u; // per-voxel central differences, filtered (RGBA16F atlas)

// Page-table entry: x = state << 28 | cut << 27 | slot, y = the pass that
// samples a resident tile, or a constant tile's texel (float bits); cut:
// the tile is cut by a face of the render's region. One table serves every
// pass: a resident tile of another pass reads as PAGE_EARLIER or PAGE_LATER.
const uint PAGE_SKIP = 0u;      // transparent: jump over the tile
const uint PAGE_RESIDENT = 1u;  // in the pool, sampled in pass y
const uint PAGE_CONSTANT = 2u;  // one value, no upload
const uint PAGE_LATER = 3u;     // a later pass: stop and save the ray
const uint PAGE_EARLIER = 4u;   // an earlier pass: must never be met
const uint PAGE_CUT = 1u << 27;
const uint PAGE_SLOT = PAGE_CUT - 1u;
// A slot is atlas << PAGE_ATLAS_SHIFT | its slot in that atlas.
const uint PAGE_ATLAS_SHIFT = 24u;
const uint PAGE_LOCAL_SLOT = (1u << PAGE_ATLAS_SHIFT) - 1u;
const uint APRON = 2u;
// Tiles per side of a macro cell: a macro cell whose tiles are all skipped
// is jumped over whole.
const uint MACRO = 4u;
const uint BLOCK = 8u;

// Resume image values besides a sample index.
const uint RAY_DONE = 0xFFFFFFFFu;
const uint RAY_START = 0xFFFFFFFEu;

#endif
