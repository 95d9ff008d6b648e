//! Host mirrors of the GPU ray tracer's structs (`glsl/trace_common.glsl`,
//! docs/algorithms.md §14): its parameters and the ray record, kept in
//! structure-of-arrays streams so a stage touches only the fields it needs.

/// SPIR-V of the tracer's march stage (`glsl/trace_walk.comp`).
pub static TRACE_WALK_SPV: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/trace_walk.comp.spv"));

/// SPIR-V of the tracer's queue stages (`glsl/trace_queue.comp`).
pub static TRACE_QUEUE_SPV: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/trace_queue.comp.spv"));

/// SPIR-V of the GPU tracer's scheduler (`glsl/trace_schedule.comp`).
pub static TRACE_SCHEDULE_SPV: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/trace_schedule.comp.spv"));

/// Constants shared with `glsl/trace_common.glsl`.
pub mod consts {
    /// The cell-tree root and "no node".
    pub const ROOT: u32 = u32::MAX;
    /// The outside region, as a place.
    pub const OUTSIDE: u32 = u32::MAX;
    /// Most cells a grid may have.
    pub const MAX_CELLS: u32 = 512;
    /// Invocations per workgroup.
    pub const GROUP: u32 = 64;
    /// Modes of `trace_queue.comp` (specialization constant 0).
    pub const ARGS_WALK: u32 = 0;
    pub const ADMIN: u32 = 1;
    pub const SCATTER: u32 = 2;
    pub const ARGS_SCATTER: u32 = 3;
    pub const ARGS_NEWRAY: u32 = 4;
    /// Bits of `Control::overflow`.
    pub const OVERFLOW_PAGES: u32 = 1;
    pub const OVERFLOW_EXITS: u32 = 2;
    pub const OVERFLOW_TREE: u32 = 4;
    pub const OVERFLOW_RAYS: u32 = 8;
    pub const OVERFLOW_DEPOSITS: u32 = 16;
    /// Most volumes in one traced scene (`glsl/trace_scene.glsl`).
    pub const MAX_VOLUMES: usize = 4;
    /// The traced image's fixed-point unit: a channel's sum is an `i64`
    /// count of 2⁻³² (`FIXED_ONE` in `glsl/trace_scene.glsl`).
    pub const FIXED_ONE: f64 = 4294967296.0;
}

/// Host mirror of `TraceParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TraceParams {
    pub lo: [f32; 4],
    pub hi: [f32; 4],
    pub n: [u32; 4],
    pub cell: u32,
    pub rays: u32,
    pub page_size: u32,
    pub max_pages: u32,
    pub tree_capacity: u32,
    pub exit_capacity: u32,
    /// Traced frames: where the free ray slots start in their ring, and
    /// how many there were when the batch began.
    pub free_head: u32,
    pub free_avail: u32,
}

/// Host mirror of `RayWalk`: where the walk is (`at`, `w`: `t_at`) and
/// the direction (`w`: `box_out`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RayWalk {
    pub at: [f32; 4],
    pub dir: [f32; 4],
}

/// Host mirror of `RayIds`: `a` = tag, pixel, kind | depth << 8 |
/// entered << 16, hit; `b` = id (lo, hi), next_k (lo, hi).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RayIds {
    pub a: [u32; 4],
    pub b: [u32; 4],
}

/// Host mirror of `RayOrigin`: origin (`w`: `box_in`) and `t_end`,
/// `alpha`, `alpha_stop`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RayOrigin {
    pub origin: [f32; 4],
    pub ends: [f32; 4],
}

/// Host mirror of `RayShade`: colour, weight, surface normal and the last
/// sample value per volume.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RayShade {
    pub color: [f32; 4],
    pub weight: [f32; 4],
    pub normal: [f32; 4],
    pub prev: [f32; 4],
}

/// Host mirror of `SceneHeader` (`glsl/trace_scene.glsl`): background
/// (`w`: ambient); throughput cut-off, scene extent, step; object, light
/// and volume counts and the depth limit; the outside queue's index, ray
/// slots, pixels and shadow requests per wave.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SceneHeader {
    pub background: [f32; 4],
    pub misc: [f32; 4],
    pub counts: [u32; 4],
    pub slots: [u32; 4],
}

/// Host mirror of `VolumeSpan`: where a volume's TF points, values and
/// blocks start in the shared buffers, and whether it is shaded; its
/// iso-surface (value, material, 1 when declared).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct VolumeSpan {
    pub off: [u32; 4],
    pub iso: [f32; 4],
}

/// Host mirror of `SceneObject`: three shape vectors and (kind, material,
/// two-sided).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SceneObject {
    pub a: [f32; 4],
    pub b: [f32; 4],
    pub c: [f32; 4],
    pub info: [u32; 4],
}

/// Host mirror of `SceneMaterial`: diffuse (`w`: specular); shininess,
/// reflect, transmit, ior.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SceneMaterial {
    pub diffuse: [f32; 4],
    pub k: [f32; 4],
}

/// Host mirror of `SceneLight`: position (`w` = 1) or direction (`w` =
/// 0); colour (`w`: casts shadows).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SceneLight {
    pub at: [f32; 4],
    pub color: [f32; 4],
}

/// Host mirror of `ShadowRequest`: a shadow ray a volume sample asks for.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ShadowRequest {
    pub origin: [f32; 4],
    pub dir: [f32; 4],
    pub weight: [f32; 4],
    pub a: [u32; 4],
    pub b: [u32; 4],
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::member_offsets;
    use std::mem::{offset_of, size_of};

    fn offsets(name: &str) -> Vec<u32> {
        member_offsets(TRACE_WALK_SPV, name)
            .or_else(|| member_offsets(TRACE_QUEUE_SPV, name))
            .unwrap_or_else(|| panic!("{name} in SPIR-V"))
    }

    #[test]
    fn trace_params_layout_matches_spirv() {
        let host = [
            offset_of!(TraceParams, lo),
            offset_of!(TraceParams, hi),
            offset_of!(TraceParams, n),
            offset_of!(TraceParams, cell),
            offset_of!(TraceParams, rays),
            offset_of!(TraceParams, page_size),
            offset_of!(TraceParams, max_pages),
            offset_of!(TraceParams, tree_capacity),
            offset_of!(TraceParams, exit_capacity),
            offset_of!(TraceParams, free_head),
            offset_of!(TraceParams, free_avail),
        ];
        let host: Vec<u32> = host.iter().map(|&o| o as u32).collect();
        assert_eq!(offsets("TraceParams"), host);
        assert_eq!(size_of::<TraceParams>(), 80);
    }

    #[test]
    fn ray_streams_match_spirv() {
        let o = |v: &[usize]| v.iter().map(|&x| x as u32).collect::<Vec<_>>();
        assert_eq!(
            offsets("RayWalk"),
            o(&[offset_of!(RayWalk, at), offset_of!(RayWalk, dir)])
        );
        assert_eq!(
            offsets("RayIds"),
            o(&[offset_of!(RayIds, a), offset_of!(RayIds, b)])
        );
        // Streams the fixed-path kernel does not touch are compiled out
        // of its SPIR-V; their layout is checked by size and alignment.
        assert_eq!(size_of::<RayOrigin>(), 32);
        assert_eq!(size_of::<RayShade>(), 64);
        assert_eq!(offset_of!(RayShade, prev), 48);
    }

    #[test]
    fn scene_records_match_spirv() {
        let o = |v: &[usize]| v.iter().map(|&x| x as u32).collect::<Vec<_>>();
        assert_eq!(
            offsets("SceneHeader"),
            o(&[
                offset_of!(SceneHeader, background),
                offset_of!(SceneHeader, misc),
                offset_of!(SceneHeader, counts),
                offset_of!(SceneHeader, slots)
            ])
        );
        assert_eq!(
            offsets("VolumeSpan"),
            o(&[offset_of!(VolumeSpan, off), offset_of!(VolumeSpan, iso)])
        );
        assert_eq!(
            offsets("SceneObject"),
            o(&[
                offset_of!(SceneObject, a),
                offset_of!(SceneObject, b),
                offset_of!(SceneObject, c),
                offset_of!(SceneObject, info)
            ])
        );
        assert_eq!(
            offsets("SceneMaterial"),
            o(&[
                offset_of!(SceneMaterial, diffuse),
                offset_of!(SceneMaterial, k)
            ])
        );
        assert_eq!(
            offsets("SceneLight"),
            o(&[offset_of!(SceneLight, at), offset_of!(SceneLight, color)])
        );
        assert_eq!(offsets("ShadowRequest"), o(&[0, 16, 32, 48, 64]));
        assert_eq!(std::mem::size_of::<ShadowRequest>(), 80);
    }
}
