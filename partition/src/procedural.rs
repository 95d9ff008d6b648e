//! Closed-form volumes: the built-in demo volume and test volumes whose
//! every voxel is known without a data file.

use crate::{Volume, VoxelData};
use std::f32::consts::TAU;

/// A `u8` volume of `dims` whose voxel `(x, y, z)` is `f(x, y, z)`, rounded
/// and clamped to 0..=255.
pub fn from_fn_u8(dims: [u32; 3], spacing: [f32; 3], f: impl Fn(f32, f32, f32) -> f32) -> Volume {
    let mut v = Vec::with_capacity(dims.iter().map(|&d| d as usize).product());
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                v.push(f(x as f32, y as f32, z as f32).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    Volume {
        dims,
        spacing,
        data: VoxelData::U8(v),
    }
}

/// An `f32` volume of `dims` whose voxel `(x, y, z)` is `f(x, y, z)`.
pub fn from_fn_f32(dims: [u32; 3], spacing: [f32; 3], f: impl Fn(f32, f32, f32) -> f32) -> Volume {
    let mut v = Vec::with_capacity(dims.iter().map(|&d| d as usize).product());
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                v.push(f(x as f32, y as f32, z as f32));
            }
        }
    }
    Volume {
        dims,
        spacing,
        data: VoxelData::F32(v),
    }
}

/// The embedded default volume: `n³` u8 voxels, mostly empty (value 0), with
/// separated features so that cropping and partitioning have work to do:
/// two dense soft blobs of different sizes, a torus, a thin helix running
/// along z, and a hollow shell. Values span 0..=255 with smooth falloff, so
/// gradients (shading) are meaningful.
pub fn demo(n: u32) -> Volume {
    let mut v = Vec::with_capacity((n as usize).pow(3));
    for z in 0..n {
        v.extend(demo_slice(n, z));
    }
    Volume {
        dims: [n; 3],
        spacing: [1.0; 3],
        data: VoxelData::U8(v),
    }
}

/// Slice `z` of [`demo`]`(n)`, for generating volumes too large to hold.
/// Each row evaluates the closed form only where some feature can be
/// non-zero (conservative intervals from the features' supports): the
/// same voxels as evaluating every one, at a small fraction of the cost.
pub fn demo_slice(n: u32, z: u32) -> Vec<u8> {
    let s = n as f32;
    let w = (z as f32 + 0.5) / s;
    let mut out = vec![0u8; n as usize * n as usize];
    let margin = 2.0 / s + 1e-3;
    for y in 0..n {
        let v = (y as f32 + 0.5) / s;
        let row = &mut out[(y * n) as usize..((y + 1) * n) as usize];
        for (lo, hi) in demo_row_support(v, w) {
            let x0 = (((lo - margin) * s - 0.5).floor().max(0.0) as u32).min(n);
            let x1 = (((hi + margin) * s - 0.5).ceil().max(0.0) as u32 + 1).min(n);
            for x in x0..x1 {
                let u = (x as f32 + 0.5) / s;
                row[x as usize] = demo_value(u, v, w).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Intervals of `u` outside which every feature of [`demo_value`] is 0 on
/// the row at `(v, w)` (each feature's support, widened by the caller).
fn demo_row_support(v: f32, w: f32) -> Vec<(f32, f32)> {
    let mut out = Vec::new();
    let mut disc = |cu: f32, cv: f32, cw: f32, r: f32| {
        let rest = r * r - (v - cv).powi(2) - (w - cw).powi(2);
        if rest > -1e-4 {
            let h = rest.max(0.0).sqrt();
            out.push((cu - h, cu + h));
        }
    };
    disc(0.28, 0.30, 0.30, 0.16);
    disc(0.74, 0.72, 0.26, 0.09);
    disc(0.70, 0.28, 0.74, 0.13);
    if (w - 0.72).abs() < 0.05 {
        disc(0.30, 0.70, w, 0.14 + 0.05);
    }
    if (0.39..0.96).contains(&w) {
        let phase = TAU * 2.5 * w;
        disc(
            0.72 + 0.08 * phase.cos(),
            0.72 + 0.08 * phase.sin(),
            w,
            0.03,
        );
    }
    out
}

/// The demo volume's closed form at normalised coordinates.
fn demo_value(u: f32, v: f32, w: f32) -> f32 {
    let d = |a: [f32; 3]| ((u - a[0]).powi(2) + (v - a[1]).powi(2) + (w - a[2]).powi(2)).sqrt();
    let mut val: f32 = 0.0;
    // Dense blobs: a big one and a small one in opposite corners.
    val = val.max(240.0 * smooth_bump(d([0.28, 0.30, 0.30]), 0.16));
    val = val.max(200.0 * smooth_bump(d([0.74, 0.72, 0.26]), 0.09));
    // Torus in the plane z = 0.72 around (0.3, 0.7).
    let ring = (((u - 0.30).powi(2) + (v - 0.70).powi(2)).sqrt() - 0.14).hypot(w - 0.72);
    val = val.max(170.0 * smooth_bump(ring, 0.045));
    // Thin helix along z around (0.72, 0.72), radius 0.08, 2.5 turns.
    let phase = TAU * 2.5 * w;
    let (hx, hy) = (0.72 + 0.08 * phase.cos(), 0.72 + 0.08 * phase.sin());
    if (0.40..0.95).contains(&w) {
        val = val.max(130.0 * smooth_bump((u - hx).hypot(v - hy), 0.025));
    }
    // Hollow shell: a thin spherical surface.
    let shell = (d([0.70, 0.28, 0.74]) - 0.11).abs();
    val.max(110.0 * smooth_bump(shell, 0.02))
}

/// The demo volume as slices generated on demand (any size; none held).
#[derive(Clone, Debug)]
pub struct DemoSlices {
    n: u32,
    spacing: [f32; 3],
}

impl DemoSlices {
    /// [`demo`]`(n)` placed with `spacing`.
    pub fn new(n: u32, spacing: [f32; 3]) -> Self {
        Self { n, spacing }
    }
}

impl crate::SliceSource for DemoSlices {
    fn dims(&self) -> [u32; 3] {
        [self.n; 3]
    }
    fn voxel_type(&self) -> crate::VoxelType {
        crate::VoxelType::U8
    }
    fn spacing(&self) -> [f32; 3] {
        self.spacing
    }
    fn read_slice(&mut self, z: u32) -> crate::Result<VoxelData> {
        crate::source::check_slice(z, self.n)?;
        Ok(VoxelData::U8(demo_slice(self.n, z)))
    }
    fn describe(&self) -> String {
        format!("the built-in demo volume ({0}x{0}x{0} u8)", self.n)
    }
}

/// A cloud-like `n³` u8 volume: a soft ellipsoidal puff whose density is
/// modulated by two octaves of seeded value noise, so it has wisps and
/// holes but no hard edges; the same `seed` always gives the same cloud.
/// Mostly empty near the faces of the box (value 0).
pub fn cloud(n: u32, seed: u64) -> Volume {
    let s = n as f32;
    from_fn_u8([n; 3], [1.0; 3], |x, y, z| {
        let (u, v, w) = ((x + 0.5) / s, (y + 0.5) / s, (z + 0.5) / s);
        let r =
            ((u - 0.5).powi(2) / 0.16 + (v - 0.5).powi(2) / 0.09 + (w - 0.5).powi(2) / 0.16).sqrt();
        let n1 = value_noise(seed, 4.0 * u, 4.0 * v, 4.0 * w);
        let n2 = value_noise(seed ^ 0x9e37_79b9, 9.0 * u, 9.0 * v, 9.0 * w);
        let density = smooth_bump(r, 1.0) * (0.35 + 0.45 * n1 + 0.2 * n2);
        (300.0 * density - 20.0).max(0.0)
    })
}

/// Smooth value noise in [0, 1]: random values on the integer lattice
/// (hashed from `seed`), blended with a smoothstep.
fn value_noise(seed: u64, x: f32, y: f32, z: f32) -> f32 {
    let lattice = |i: i64, j: i64, k: i64| {
        let mut h = seed
            ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (j as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ (k as u64).wrapping_mul(0x1656_67b1_9e37_79f9);
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        (h >> 40) as f32 / (1u64 << 24) as f32
    };
    let (fx, fy, fz) = (x.floor(), y.floor(), z.floor());
    let (i, j, k) = (fx as i64, fy as i64, fz as i64);
    let sm = |t: f32| t * t * (3.0 - 2.0 * t);
    let (tx, ty, tz) = (sm(x - fx), sm(y - fy), sm(z - fz));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let plane = |k: i64| {
        let a = lerp(lattice(i, j, k), lattice(i + 1, j, k), tx);
        let b = lerp(lattice(i, j + 1, k), lattice(i + 1, j + 1, k), tx);
        lerp(a, b, ty)
    };
    lerp(plane(k), plane(k + 1), tz)
}

/// 1 at distance 0, falling smoothly to exactly 0 at distance `r` and beyond.
fn smooth_bump(dist: f32, r: f32) -> f32 {
    let t = (1.0 - dist / r).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SliceSource;

    #[test]
    fn demo_slices_equal_the_closed_form_at_every_voxel() {
        for n in [7u32, 41, 64, 97] {
            let s = n as f32;
            for z in 0..n {
                let w = (z as f32 + 0.5) / s;
                let every: Vec<u8> = (0..n * n)
                    .map(|i| {
                        let (x, y) = (i % n, i / n);
                        let (u, v) = ((x as f32 + 0.5) / s, (y as f32 + 0.5) / s);
                        demo_value(u, v, w).round().clamp(0.0, 255.0) as u8
                    })
                    .collect();
                assert_eq!(demo_slice(n, z), every, "n {n}, slice {z}");
            }
        }
    }

    /// Slices of a volume too large to hold, generated as they are read.
    #[test]
    fn demo_slices_stream_as_a_source() {
        let mut src = DemoSlices::new(9, [1.0; 3]);
        assert_eq!(src.dims(), [9; 3]);
        let v = demo(9);
        let VoxelData::U8(all) = &v.data else {
            panic!("u8")
        };
        for z in 0..9 {
            let VoxelData::U8(s) = src.read_slice(z).expect("slice") else {
                panic!("u8")
            };
            assert_eq!(&s[..], &all[(z * 81) as usize..((z + 1) * 81) as usize]);
        }
        assert!(src.read_slice(9).is_err());
    }

    #[test]
    fn demo_is_mostly_empty_with_separated_features() {
        let v = demo(64);
        let VoxelData::U8(d) = &v.data else {
            panic!("demo is u8")
        };
        let nonzero = d.iter().filter(|&&x| x > 0).count() as f64 / d.len() as f64;
        assert!(
            nonzero > 0.01 && nonzero < 0.25,
            "non-empty fraction {nonzero}"
        );
        assert!(d.iter().any(|&x| x > 200));
        // Centre of the big blob is dense; a corner is empty.
        assert!(d[v.index(18, 19, 19)] > 200);
        assert_eq!(d[v.index(0, 0, 63)], 0);
    }

    #[test]
    fn clouds_are_soft_seeded_and_empty_at_the_faces() {
        let a = cloud(32, 1);
        let VoxelData::U8(d) = &a.data else {
            panic!("cloud is u8")
        };
        assert_eq!(d[a.index(0, 16, 16)], 0);
        assert!(d[a.index(16, 16, 16)] > 0);
        assert_eq!(cloud(32, 1).data, a.data);
        assert_ne!(cloud(32, 2).data, a.data);
    }
}
