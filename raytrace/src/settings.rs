//! The knobs of one ray-cast frame, shared by the CPU reference and the GPU.

use crate::{Error, Result, VolumeGeometry};
use glam::Vec3;

/// How samples between voxel centres are reconstructed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Filter {
    /// Trilinear from 8 fetched voxels with float weights (the default; the
    /// CPU reference implements this path).
    #[default]
    Exact,
    /// The texture unit's trilinear filter: faster on GPUs, but weights may
    /// be fixed point (lavapipe: 8 sub-texel bits) — an accuracy knob.
    Hardware,
}

/// Phong shading with gradient normals (docs/algorithms.md §9): for sample colour
/// `c`, normal `N`, light `L` and half vector `H`, the shaded colour is
/// `c·(ka + kd·|N·L|) + ks·|N·H|^shininess`, clamped to [0, 1]. Lighting is
/// two-sided and the light is a headlight (from the eye). Where the
/// gradient's length is below `min_gradient` (constant regions) or not
/// finite, the sample is shaded `c·ka` — never `normalize(0)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phong {
    pub ka: f32,
    pub kd: f32,
    pub ks: f32,
    pub shininess: f32,
    /// Gradient length (data units per world unit) below which the normal is
    /// undefined.
    pub min_gradient: f32,
}

impl Default for Phong {
    fn default() -> Self {
        Self {
            ka: 0.3,
            kd: 0.7,
            ks: 0.25,
            shininess: 24.0,
            min_gradient: 1e-3,
        }
    }
}

/// Settings of one ray-cast frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaycastSettings {
    /// Distance `Δs` between samples, world units. Samples lie at `k·Δs`.
    pub step: f32,
    /// Reference length `Δs_ref` the transfer function's opacity refers to.
    pub step_ref: f32,
    /// Early ray termination once accumulated opacity reaches this (1.0:
    /// only when fully opaque).
    pub ert_threshold: f32,
    pub shading: Option<Phong>,
    pub filter: Filter,
    /// What of the volume is kept (`render --clip-box`, `--clip-plane`).
    pub clip: crate::Clip,
}

impl RaycastSettings {
    /// Defaults for a volume whose smallest spacing is `min_spacing`:
    /// half-voxel steps, one-voxel reference, termination at 0.99, no
    /// shading, exact filtering.
    pub fn for_spacing(min_spacing: f32) -> Self {
        Self {
            step: 0.5 * min_spacing,
            step_ref: min_spacing,
            ert_threshold: 0.99,
            shading: None,
            filter: Filter::Exact,
            clip: crate::Clip::default(),
        }
    }

    /// Checks ranges: positive finite steps, threshold in (0, 1].
    pub fn validate(&self) -> Result<()> {
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(Error::invalid(
                "step",
                format!("must be > 0, got {}", self.step),
            ));
        }
        if !(self.step_ref.is_finite() && self.step_ref > 0.0) {
            return Err(Error::invalid(
                "reference step",
                format!("must be > 0, got {}", self.step_ref),
            ));
        }
        if !(self.ert_threshold > 0.0 && self.ert_threshold <= 1.0) {
            return Err(Error::invalid(
                "early termination threshold",
                format!("must be in (0, 1], got {}", self.ert_threshold),
            ));
        }
        if let Some(p) = self.shading {
            let ok = [p.ka, p.kd, p.ks, p.shininess, p.min_gradient]
                .iter()
                .all(|v| v.is_finite() && *v >= 0.0);
            if !ok {
                return Err(Error::invalid(
                    "shading",
                    "coefficients must be finite and ≥ 0",
                ));
            }
        }
        Ok(())
    }

    /// Checks that sample parameters `k·Δs` stay exact in f32 for every ray
    /// from `eye` through the volume: the farthest point of the box must lie
    /// fewer than 2²² steps away, so `k` counts exactly and loops end.
    pub fn check_range(&self, geometry: &VolumeGeometry, eye: Vec3) -> Result<()> {
        let b = geometry.bounds();
        let far = (0..8)
            .map(|i| {
                let c = Vec3::new(
                    if i & 1 == 0 { b.lo.x } else { b.hi.x },
                    if i & 2 == 0 { b.lo.y } else { b.hi.y },
                    if i & 4 == 0 { b.lo.z } else { b.hi.z },
                );
                (c - eye).length()
            })
            .fold(0.0f32, f32::max);
        let steps = far / self.step;
        if steps.is_nan() || steps >= (1u32 << 22) as f32 {
            return Err(Error::invalid(
                "step",
                format!(
                    "{} is too small for a camera {far} away: {steps:.0} steps exceed 2^22; \
                     use a larger step or move the camera closer",
                    self.step
                ),
            ));
        }
        Ok(())
    }

    /// The effects this frame simulates, for metadata.
    pub fn effects(&self) -> Vec<&'static str> {
        let mut e = vec!["emission-absorption"];
        if self.shading.is_some() {
            e.push("phong-shading");
        }
        if self.ert_threshold < 1.0 {
            e.push("early-ray-termination");
        }
        e
    }
}
