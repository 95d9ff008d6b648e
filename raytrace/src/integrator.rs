//! The reference volume integrator (docs/algorithms.md §9) on the CPU: the oracle
//! for the GPU ray-cast pass, written independently of the shader.
//!
//! For each pixel: clip the ray to the closed volume box, take samples at
//! the global parameters `t_k = k·Δs` that fall in `[max(t_enter, 0),
//! t_exit)`, reconstruct exactly (trilinear from 8 voxels, positions clamped
//! to the voxel-centre grid), classify with the transfer function, correct
//! opacity for the step, optionally Phong-shade, and composite front to back
//! with premultiplied colour until the early-termination threshold.

use crate::{Camera, Phong, Ray, RaycastSettings, Result, TransferFunction, VolumeGeometry};
use crate::{Error, Image};
use flexblock_partition::Volume;
use glam::Vec3;
use rayon::prelude::*;

/// A volume ready for CPU sampling: its values in data units and placement
/// — held whole, or read through a bounded brick cache (a volume larger
/// than host memory; the same samples, bit for bit).
#[derive(Debug)]
pub struct Reference {
    geometry: VolumeGeometry,
    values: Vec<f32>,
    bricks: Option<std::sync::Arc<crate::bricked::BrickCache>>,
}

/// A classified sample: value, colour (not premultiplied) and step-corrected opacity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Classified {
    /// The reconstructed value, data units.
    pub value: f32,
    pub rgb: [f32; 3],
    pub alpha: f32,
}

/// An image and the number of samples taken to make it.
#[derive(Debug)]
pub struct Render {
    pub image: Image,
    pub samples: u64,
}

impl Reference {
    /// Prepares `volume` (scalar types only) placed by `geometry`.
    pub fn new(volume: &Volume, geometry: VolumeGeometry) -> Result<Self> {
        if geometry.dims != volume.dims {
            return Err(Error::invalid(
                "geometry",
                "dimensions differ from the volume's",
            ));
        }
        Ok(Self {
            geometry,
            values: volume.scalar_values()?,
            bricks: None,
        })
    }

    /// A volume read through `cache` (its bricks' dims must be
    /// `geometry`'s): nothing is held but the cache's records.
    pub fn from_bricks(
        cache: std::sync::Arc<crate::bricked::BrickCache>,
        geometry: VolumeGeometry,
    ) -> Result<Self> {
        if cache.layout().dims != geometry.dims {
            return Err(Error::invalid(
                "geometry",
                "dimensions differ from the bricks'",
            ));
        }
        Ok(Self {
            geometry,
            values: Vec::new(),
            bricks: Some(cache),
        })
    }

    /// The brick cache a volume larger than memory is read through.
    pub fn bricks(&self) -> Option<&std::sync::Arc<crate::bricked::BrickCache>> {
        self.bricks.as_ref()
    }

    /// Renders a `width × height` image.
    pub fn render(
        &self,
        camera: &Camera,
        tf: &TransferFunction,
        settings: &RaycastSettings,
        width: u32,
        height: u32,
    ) -> Result<Render> {
        settings.validate()?;
        settings.check_range(&self.geometry, camera.eye)?;
        tf.validate()?;
        let gen = camera.rays(width, height)?;
        let rows: Vec<(Vec<[f32; 4]>, u64)> = (0..height)
            .into_par_iter()
            .map(|y| {
                let mut samples = 0;
                let row = (0..width)
                    .map(|x| {
                        let (c, n) = self.cast(&gen.ray(x, y), tf, settings);
                        samples += n;
                        c
                    })
                    .collect();
                (row, samples)
            })
            .collect();
        let mut image = Image::new(width, height);
        image.pixels.clear();
        let mut samples = 0;
        for (row, n) in rows {
            image.pixels.extend(row);
            samples += n;
        }
        Ok(Render { image, samples })
    }

    /// Premultiplied RGBA of one ray and the number of samples it took.
    pub fn cast(&self, ray: &Ray, tf: &TransferFunction, s: &RaycastSettings) -> ([f32; 4], u64) {
        let mut acc = [0.0f32; 4];
        let Some((t_enter, t_exit)) = self.geometry.bounds().clip(ray) else {
            return (acc, 0);
        };
        let Some((t_enter, t_exit)) = s.clip.cut(ray, t_enter, t_exit) else {
            return (acc, 0);
        };
        let t_enter = t_enter.max(0.0);
        let exponent = s.step / s.step_ref;
        let mut k = (t_enter / s.step).ceil();
        let mut samples = 0;
        // A bound the loop never reaches when `check_range` holds.
        let cap = ((t_exit - t_enter) / s.step).ceil() as u64 + 2;
        for _ in 0..cap {
            let t = k * s.step;
            if t >= t_exit {
                break;
            }
            k += 1.0;
            samples += 1;
            let Some(c) = self.classify(ray.origin + t * ray.dir, ray.dir, tf, s, exponent) else {
                continue;
            };
            let (c, alpha) = (c.rgb, c.alpha);
            if alpha <= 0.0 {
                continue;
            }
            let w = (1.0 - acc[3]) * alpha;
            for i in 0..3 {
                acc[i] += w * c[i];
            }
            acc[3] += w;
            if acc[3] >= s.ert_threshold {
                break;
            }
        }
        (acc, samples)
    }

    /// The sample at world point `p` on a ray along `dir`: its value in
    /// data units, then colour and step-corrected opacity
    /// `α_s = 1 − (1 − α_tf)^exponent` (`exponent = Δs / Δs_ref`), Phong
    /// shaded if the settings ask (not when the opacity is zero). `None` for
    /// missing data (NaN). The ray caster and the queue tracer both sample here,
    /// so there is one volume integrator, not two.
    pub fn classify(
        &self,
        p: Vec3,
        dir: Vec3,
        tf: &TransferFunction,
        s: &RaycastSettings,
        exponent: f32,
    ) -> Option<Classified> {
        let u = self.geometry.to_voxel(p);
        let value = self.sample(u);
        if value.is_nan() {
            return None;
        }
        let [r, g, b, a] = tf.eval(value);
        let alpha = if a >= 1.0 {
            1.0
        } else {
            1.0 - (1.0 - a).powf(exponent)
        };
        let mut rgb = [r, g, b];
        if alpha <= 0.0 {
            return Some(Classified {
                value,
                rgb,
                alpha: 0.0,
            });
        }
        if let Some(ph) = &s.shading {
            rgb = self.shade(rgb, u, dir, ph);
        }
        Some(Classified { value, rgb, alpha })
    }

    /// The volume's placement.
    pub fn geometry(&self) -> &VolumeGeometry {
        &self.geometry
    }

    /// The voxel values in data units, x fastest (empty for a volume read
    /// through bricks: see [`Self::bricks`]).
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// Exact trilinear value at continuous voxel coordinates `u`, clamped to
    /// the grid of voxel centres.
    pub fn sample(&self, u: Vec3) -> f32 {
        let d = self.geometry.dims;
        let mut i0 = [0usize; 3];
        let mut i1 = [0usize; 3];
        let mut f = [0.0f32; 3];
        for a in 0..3 {
            let hi = (d[a] - 1) as f32;
            let c = u[a].clamp(0.0, hi);
            let fl = c.floor();
            i0[a] = fl as usize;
            i1[a] = (i0[a] + 1).min(d[a] as usize - 1);
            f[a] = c - fl;
        }
        // The eight corners, x fastest then y then z.
        let v = match &self.bricks {
            Some(cache) => cache.corners(i0, i1),
            None => corners(i0, i1, |x, y, z| {
                self.values[(z * d[1] as usize + y) * d[0] as usize + x]
            }),
        };
        // a·(1−t) + b·t cannot overflow for finite a, b (a + t·(b−a) can).
        let lerp = |a: f32, b: f32, t: f32| a * (1.0 - t) + b * t;
        let c00 = lerp(v[0], v[1], f[0]);
        let c10 = lerp(v[2], v[3], f[0]);
        let c01 = lerp(v[4], v[5], f[0]);
        let c11 = lerp(v[6], v[7], f[0]);
        let c0 = lerp(c00, c10, f[1]);
        let c1 = lerp(c01, c11, f[1]);
        lerp(c0, c1, f[2])
    }

    /// World-space gradient by central differences of the reconstructed
    /// field, one voxel either side along each axis.
    pub fn gradient(&self, u: Vec3) -> Vec3 {
        let mut g = Vec3::ZERO;
        for a in 0..3 {
            let mut e = Vec3::ZERO;
            e[a] = 1.0;
            g[a] = (self.sample(u + e) - self.sample(u - e)) / (2.0 * self.geometry.spacing[a]);
        }
        g
    }

    fn shade(&self, c: [f32; 3], u: Vec3, dir: Vec3, p: &Phong) -> [f32; 3] {
        let g = self.gradient(u);
        let len = g.length();
        if !(len.is_finite() && len >= p.min_gradient) {
            return c.map(|x| (x * p.ka).clamp(0.0, 1.0));
        }
        // Headlight: L = V = H = −dir; two-sided, so only |N·dir| matters.
        let ndl = (g.dot(dir) / len).abs().min(1.0);
        let spec = p.ks * ndl.powf(p.shininess);
        c.map(|x| (x * (p.ka + p.kd * ndl) + spec).clamp(0.0, 1.0))
    }
}

/// The eight corners of a trilinear sample with lower corner `i0` and upper
/// corner `i1`, read by `at(x, y, z)`, x fastest then y then z — the one
/// order both the whole volume and the brick cache read them in, so their
/// samples are the same bits.
pub(crate) fn corners(
    i0: [usize; 3],
    i1: [usize; 3],
    at: impl Fn(usize, usize, usize) -> f32,
) -> [f32; 8] {
    [
        at(i0[0], i0[1], i0[2]),
        at(i1[0], i0[1], i0[2]),
        at(i0[0], i1[1], i0[2]),
        at(i1[0], i1[1], i0[2]),
        at(i0[0], i0[1], i1[2]),
        at(i1[0], i0[1], i1[2]),
        at(i0[0], i1[1], i1[2]),
        at(i1[0], i1[1], i1[2]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ControlPoint, Projection};
    use flexblock_partition::{Volume, VoxelData};

    fn constant(dims: [u32; 3], value: f32) -> Volume {
        let n = dims.iter().product::<u32>() as usize;
        Volume::new(dims, [1.0; 3], VoxelData::F32(vec![value; n])).expect("volume")
    }

    fn flat_tf(alpha: f32) -> TransferFunction {
        TransferFunction::new(
            "flat",
            vec![ControlPoint {
                value: 0.0,
                rgba: [1.0, 0.5, 0.25, alpha],
            }],
        )
        .expect("tf")
    }

    #[test]
    fn homogeneous_slab_matches_closed_form() {
        // 16 voxels deep along z; the ray runs along −z through the middle.
        let vol = constant([4, 4, 16], 1.0);
        let geo = VolumeGeometry::centered(vol.dims, vol.spacing);
        let r = Reference::new(&vol, geo).expect("ref");
        let ray = Ray {
            origin: Vec3::new(0.1, 0.2, 20.0),
            dir: Vec3::new(0.0, 0.0, -1.0),
        };
        for (step, a_tf) in [(0.5f32, 0.1f32), (0.25, 0.03), (1.0 / 64.0, 0.2)] {
            let s = RaycastSettings {
                step,
                step_ref: 1.0,
                ert_threshold: 1.0,
                shading: None,
                filter: crate::Filter::Exact,
                clip: crate::Clip::default(),
            };
            let (c, n) = r.cast(&ray, &flat_tf(a_tf), &s);
            // Box spans z in [-8, 8]: t in [12, 28); samples at k·step.
            let expected_n = ((28.0 / step).ceil() - (12.0 / step).ceil()) as u64;
            assert_eq!(n, expected_n);
            let alpha = 1.0 - (1.0 - a_tf).powf(n as f32 * step / 1.0);
            assert!(
                (c[3] - alpha).abs() < 1e-4,
                "step {step}: {} vs {alpha}",
                c[3]
            );
            assert!((c[0] - alpha).abs() < 1e-4);
        }
    }

    #[test]
    fn nan_and_inf_voxels_never_make_nan() {
        let mut vol = constant([8, 8, 8], 3.0);
        if let VoxelData::F32(v) = &mut vol.data {
            v[100] = f32::NAN;
            v[200] = f32::INFINITY;
            v[300] = f32::NEG_INFINITY;
        }
        let geo = VolumeGeometry::centered(vol.dims, vol.spacing);
        let r = Reference::new(&vol, geo).expect("ref");
        let cam = Camera::orbit(
            Vec3::ZERO,
            20.0,
            30.0,
            20.0,
            Projection::Perspective { fovy_deg: 30.0 },
        );
        let mut s = RaycastSettings::for_spacing(1.0);
        s.shading = Some(Phong::default());
        let tf = TransferFunction::preset("ramp", 0.0, 5.0).expect("tf");
        let out = r.render(&cam, &tf, &s, 24, 24).expect("render");
        assert!(!out.image.has_nan());
        assert!(out.samples > 0);
    }

    #[test]
    fn zero_gradient_is_ambient_only() {
        let vol = constant([4, 4, 4], 1.0);
        let r = Reference::new(&vol, VolumeGeometry::centered(vol.dims, vol.spacing)).expect("ref");
        let p = Phong::default();
        let c = r.shade([1.0, 0.5, 0.0], Vec3::splat(1.5), Vec3::Z, &p);
        assert_eq!(c, [p.ka, 0.5 * p.ka, 0.0]);
    }
}
