//! flexblock's GLSL (in `shaders/glsl/`), compiled to SPIR-V at build time
//! by shaderc (warnings as errors, `#include` from `shaders/glsl/` only) and
//! embedded here, with the `#[repr(C)]` host mirror of every struct shared
//! with shaders. Each mirror's layout is tested against the member offsets
//! recorded in the compiled SPIR-V.

mod layout;

pub use layout::member_offsets;

/// SPIR-V of the ray-cast compute pass (`glsl/raycast.comp`), as bytes.
pub static RAYCAST_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/raycast.comp.spv"));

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
        ];
        assert_eq!(spirv, host.iter().map(|&o| o as u32).collect::<Vec<_>>());
        assert_eq!(std::mem::size_of::<RaycastParams>(), 11 * 16);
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
