//! Which level a level-of-detail ray samples where: the pixel footprint at
//! distance `t` (perspective: `t · 2|up| / height`; orthographic: the
//! pixel's constant size) against the finest voxel gives the wanted level
//! `ℓ(t) = clamp(⌊log2(footprint(t) / voxel) + bias⌋, 0, L)`. Under
//! perspective `ℓ(t) ≥ l` exactly when `t ≥ C · Δs · 2^l` with
//! `C = voxel / (pixel · Δs · 2^bias)`, so with `M = ⌈C⌉` level `l` is
//! sampled at `t = j · Δs · 2^l` for `j` in `[M, 2M)` (the finest from the
//! ray's first sample): every band edge is a multiple of both levels'
//! steps, and the level is a function of `(ray, t)` alone. This module is
//! the shader's host mirror (`glsl/lod_params.glsl`).

use flexblock_raytrace::RayGenerator;

/// Largest `M`: keeps `2M` and sample indices far from `u32::MAX`.
pub const MAX_BAND: u32 = 1 << 29;

/// The bands of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bands {
    /// Samples per band (`M`).
    pub m: u32,
    /// The finest level sampled (0 under perspective).
    pub finest: u32,
    /// The coarsest level sampled (`L` under perspective; the finest
    /// under orthographic projection, where the footprint is constant).
    pub coarsest: u32,
}

/// The bands of `rays` over a volume whose finest voxel is `voxel` world
/// units, sampled every `step` at level 0, with `bias` (levels; positive
/// is coarser) and levels `0..=top`.
pub fn bands(rays: &RayGenerator, voxel: f32, step: f32, bias: f32, top: u32) -> Bands {
    let pixel = 2.0 * rays.up.length() / rays.height.max(1) as f32;
    if !rays.perspective {
        let l = ((pixel / voxel).log2() + bias).floor();
        let l = if l.is_nan() {
            0.0
        } else {
            l.clamp(0.0, top as f32)
        } as u32;
        return Bands {
            m: MAX_BAND,
            finest: l,
            coarsest: l,
        };
    }
    let c = f64::from(voxel) / (f64::from(pixel) * f64::from(step) * 2f64.powf(f64::from(bias)));
    let m = if c.is_finite() {
        c.ceil().clamp(1.0, f64::from(MAX_BAND)) as u32
    } else {
        MAX_BAND
    };
    Bands {
        m,
        finest: 0,
        coarsest: top,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexblock_raytrace::{Camera, Projection};
    use glam::Vec3;

    fn rays(projection: Projection) -> RayGenerator {
        Camera {
            eye: Vec3::new(0.0, 0.0, 10.0),
            target: Vec3::ZERO,
            up: Vec3::Y,
            projection,
        }
        .rays(100, 100)
        .expect("rays")
    }

    #[test]
    fn a_band_starts_where_the_footprint_reaches_the_level() {
        let r = rays(Projection::Perspective { fovy_deg: 90.0 });
        // 2 tan(45°) / 100 = 0.02 world units per pixel at t = 1: a voxel
        // of 0.02 is covered at t = 1, i.e. sample 1 / 0.01 = 100 with
        // steps of 0.01.
        let b = bands(&r, 0.02, 0.01, 0.0, 5);
        assert_eq!((b.finest, b.coarsest), (0, 5));
        assert!((99..=101).contains(&b.m), "{b:?}");
        // One level of bias halves the band.
        let c = bands(&r, 0.02, 0.01, 1.0, 5);
        assert!(c.m * 2 >= b.m - 1 && c.m * 2 <= b.m + 1);
    }

    #[test]
    fn orthographic_views_take_one_level() {
        let r = rays(Projection::Orthographic { height: 4.0 });
        // 0.04 per pixel over voxels of 0.01: level 2.
        let b = bands(&r, 0.01, 0.005, 0.0, 5);
        assert_eq!((b.finest, b.coarsest), (2, 2));
        assert_eq!(bands(&r, 0.01, 0.005, -9.0, 5).finest, 0);
        assert_eq!(bands(&r, 0.01, 0.005, 9.0, 5).finest, 5);
    }
}
