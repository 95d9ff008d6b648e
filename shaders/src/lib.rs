//! flexblock's GLSL (in `shaders/glsl/`), compiled to SPIR-V at build time
//! by shaderc (warnings as errors, `#include` from `shaders/glsl/` only) and
//! embedded here, with the `#[repr(C)]` host mirror of every struct shared
//! with shaders. Each mirror's layout is tested against the member offsets
//! recorded in the compiled SPIR-V.

mod layout;
pub mod trace;

pub use layout::member_offsets;

/// SPIR-V of the ray-cast compute pass (`glsl/raycast.comp`), as bytes.
pub static RAYCAST_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/raycast.comp.spv"));

/// SPIR-V of the bricked ray-cast pass (`glsl/raycast_bricked.comp`).
pub static RAYCAST_BRICKED_SPV: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/raycast_bricked.comp.spv"));

/// SPIR-V of the level-of-detail ray cast (`glsl/raycast_lod.comp`).
pub static RAYCAST_LOD_SPV: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/raycast_lod.comp.spv"));

/// SPIR-V of the level-of-detail request gathering (`glsl/lod_requests.comp`).
pub static LOD_REQUESTS_SPV: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/lod_requests.comp.spv"));

/// SPIR-V of the gradient precomputation pass (`glsl/gradients.comp`).
pub static GRADIENTS_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/gradients.comp.spv"));

/// SPIR-V of the liveness pass (`glsl/liveness.comp`): one bit per
/// 16×16-pixel cell holding a live ray.
pub static LIVENESS_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/liveness.comp.spv"));

/// SPIR-V of the compositing step (`glsl/composite.comp`): one
/// front-to-back `over` of two rectangle images.
pub static COMPOSITE_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/composite.comp.spv"));

/// SPIR-V of the present encoding (`glsl/present.comp`): a frame's
/// RGBA32F image as sRGB-encoded 8-bit texels of a swapchain image.
pub static PRESENT_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/present.comp.spv"));

/// Pixels per side of a liveness cell.
pub const LIVE_CELL: u32 = 16;

/// Gradient modes of `glsl/brick_params.glsl` (specialization constant 3
/// of the bricked pass).
pub mod gradient {
    pub const EXACT: u32 = 0;
    pub const FILTERED: u32 = 1;
    pub const PRECOMPUTED: u32 = 2;
}

/// Colour modes of `glsl/brick_params.glsl` (specialization constant 5 of
/// the bricked pass).
pub mod colour {
    pub const SCALAR: u32 = 0;
    pub const LUMINANCE: u32 = 1;
    pub const ALPHA: u32 = 2;
}

/// Page-table entry states of `glsl/brick_params.glsl` (entry `x` is
/// `state << 28 | cut << 27 | slot`, `y` the constant's texel value as
/// float bits; `cut`: the tile is cut by a face of the render's region).
pub mod page {
    pub const SKIP: u32 = 0;
    pub const RESIDENT: u32 = 1;
    pub const CONSTANT: u32 = 2;
    pub const LATER: u32 = 3;
    pub const EARLIER: u32 = 4;
    /// Set in an entry whose tile is cut by a face of the render's region:
    /// its samples are tested against the region's boxes.
    pub const CUT: u32 = 1 << 27;
    /// Largest slot index an entry can hold.
    pub const MAX_SLOT: u32 = CUT - 1;
    /// A slot in an entry is `atlas << ATLAS_SHIFT | slot in that atlas`.
    pub const ATLAS_SHIFT: u32 = 24;
    /// Resume-image value of a finished ray.
    pub const RAY_DONE: u32 = u32::MAX;
    /// Resume-image value of a ray not started yet.
    pub const RAY_START: u32 = u32::MAX - 1;
}

/// Host mirror of `BrickParams` in `glsl/brick_params.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BrickParams {
    pub tiles: [u32; 4],
    pub atlas: [u32; 4],
    pub blocks: [u32; 4],
    pub extent: [f32; 4],
    pub table: [f32; 4],
}

/// Levels a level-of-detail frame can sample (`MAX_LEVELS` in
/// `glsl/lod_params.glsl`).
pub const MAX_LOD_LEVELS: usize = 16;

/// A page entry not resident and not yet classified (`PAGE_MISSING`).
pub const PAGE_MISSING: u32 = 5;

/// Transmittance's scale in a request's priority (`PRIORITY_SCALE`).
pub const PRIORITY_SCALE: f32 = 65535.0;

/// Host mirror of `LodLevel` in `glsl/lod_params.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LodLevel {
    pub dims: [u32; 4],
    pub tiles: [u32; 4],
    pub origin: [f32; 4],
    pub spacing: [f32; 4],
}

/// Host mirror of `LodParams` in `glsl/lod_params.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LodParams {
    pub bands: [u32; 4],
    pub atlas: [u32; 4],
    pub bits: [u32; 4],
    pub table: [f32; 4],
    pub rect: [u32; 4],
    pub region: [u32; 4],
    pub levels: [LodLevel; MAX_LOD_LEVELS],
}

/// Host mirror of `RaycastParams` in `glsl/raycast_params.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RaycastParams {
    pub eye: [f32; 4],
    pub forward: [f32; 4],
    pub right: [f32; 4],
    pub up: [f32; 4],
    pub box_lo: [f32; 4],
    pub box_hi: [f32; 4],
    pub origin: [f32; 4],
    pub spacing: [f32; 4],
    pub phong: [f32; 4],
    pub dims: [u32; 4],
    pub image: [u32; 4],
    pub clip_lo: [f32; 4],
    pub clip_hi: [f32; 4],
    pub clip_plane: [f32; 4],
}

/// Host mirror of `TfPoint` in `glsl/raycast_params.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TfPoint {
    pub rgba: [f32; 4],
    pub value: [f32; 4],
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::offset_of;

    #[test]
    fn raycast_params_layout_matches_spirv() {
        let spirv = member_offsets(RAYCAST_SPV, "RaycastParams").expect("struct in SPIR-V");
        let host = [
            offset_of!(RaycastParams, eye),
            offset_of!(RaycastParams, forward),
            offset_of!(RaycastParams, right),
            offset_of!(RaycastParams, up),
            offset_of!(RaycastParams, box_lo),
            offset_of!(RaycastParams, box_hi),
            offset_of!(RaycastParams, origin),
            offset_of!(RaycastParams, spacing),
            offset_of!(RaycastParams, phong),
            offset_of!(RaycastParams, dims),
            offset_of!(RaycastParams, image),
            offset_of!(RaycastParams, clip_lo),
            offset_of!(RaycastParams, clip_hi),
            offset_of!(RaycastParams, clip_plane),
        ];
        assert_eq!(spirv, host.iter().map(|&o| o as u32).collect::<Vec<_>>());
        assert_eq!(std::mem::size_of::<RaycastParams>(), 14 * 16);
    }

    #[test]
    fn lod_params_layout_matches_spirv() {
        let spirv = member_offsets(RAYCAST_LOD_SPV, "LodParams").expect("struct in SPIR-V");
        let host = [
            offset_of!(LodParams, bands),
            offset_of!(LodParams, atlas),
            offset_of!(LodParams, bits),
            offset_of!(LodParams, table),
            offset_of!(LodParams, rect),
            offset_of!(LodParams, region),
            offset_of!(LodParams, levels),
        ];
        assert_eq!(spirv, host.iter().map(|&o| o as u32).collect::<Vec<_>>());
        let level = member_offsets(RAYCAST_LOD_SPV, "LodLevel").expect("level in SPIR-V");
        let host = [
            offset_of!(LodLevel, dims),
            offset_of!(LodLevel, tiles),
            offset_of!(LodLevel, origin),
            offset_of!(LodLevel, spacing),
        ];
        assert_eq!(level, host.iter().map(|&o| o as u32).collect::<Vec<_>>());
        assert_eq!(std::mem::size_of::<LodParams>(), 6 * 16 + 16 * 64);
    }

    #[test]
    fn brick_params_layout_matches_spirv() {
        let spirv = member_offsets(RAYCAST_BRICKED_SPV, "BrickParams").expect("struct in SPIR-V");
        let host = [
            offset_of!(BrickParams, tiles),
            offset_of!(BrickParams, atlas),
            offset_of!(BrickParams, blocks),
            offset_of!(BrickParams, extent),
            offset_of!(BrickParams, table),
        ];
        assert_eq!(spirv, host.iter().map(|&o| o as u32).collect::<Vec<_>>());
        let params = member_offsets(RAYCAST_BRICKED_SPV, "RaycastParams").expect("params");
        assert_eq!(params.len(), 14, "both passes share RaycastParams");
    }

    #[test]
    fn tf_point_layout_matches_spirv() {
        let spirv = member_offsets(RAYCAST_SPV, "TfPoint").expect("struct in SPIR-V");
        assert_eq!(
            spirv,
            vec![
                offset_of!(TfPoint, rgba) as u32,
                offset_of!(TfPoint, value) as u32
            ]
        );
    }
}
