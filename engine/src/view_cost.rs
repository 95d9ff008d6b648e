//! What a node image will cost for one view, known before rendering it
//! (docs/algorithms.md §18): its screen rectangle (the pixels its rays
//! start from) and an estimate of the samples they take — a coarse ray
//! march over the 8³ block grid (one ray per `k × k` pixels, one step for
//! [`COARSE`] samples) that counts steps in blocks the transfer function
//! can see (the ray caster skips the others) and stops where the image's
//! own accumulated opacity passes early termination (a node image starts
//! transparent: opacity in front of it, on other nodes, does not stop its
//! rays). The block's opacity is the table's mean over its value range:
//! where a block is partly empty its samples there are transparent, so
//! with early termination the estimate runs high (+5 % to +31 % on the
//! test's opaque halves; within ±1.1 % without termination); the
//! range's largest opacity instead runs 45–69 % low.
//! A profile turns these into time (`per_image + per_pixel·pixels +
//! per_sample·samples`, fitted by `partition --calibrate`).

use crate::bricks::schedule::TfTable;
use crate::bricks::Region;
use crate::error::Result;
use flexblock_partition::{Box3, BrickSource};
use flexblock_raytrace::{Camera, RaycastSettings, TransferFunction, VolumeGeometry};

/// Samples one coarse step stands for.
pub const COARSE: u32 = 4;
/// Coarse rays across the image's longer side.
pub const RAYS_ACROSS: u32 = 64;

/// A node image's per-view features.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ImageFeatures {
    /// Pixels of its screen rectangle.
    pub pixels: f64,
    /// Estimated samples its rays take.
    pub samples: f64,
    /// Tiles with data visible under the TF that its cells meet (each is
    /// uploaded, paged and stepped through by the image's rays).
    pub tiles: f64,
}

/// The block grid's opacities under one transfer function and step.
#[derive(Clone, Debug)]
pub struct ViewCost {
    geometry: VolumeGeometry,
    grid: [u32; 3],
    /// Mean opacity per step of each block's value range (0: invisible).
    alpha: Vec<f32>,
    step: f32,
    ert: f32,
    /// Data tiles whose grown range the TF can see, and the tile side.
    tiles: Vec<[u32; 3]>,
    tile: u32,
}

impl ViewCost {
    /// The block opacities of `source` under `tf` and `settings`.
    pub fn new(
        source: &dyn BrickSource,
        tf: &TransferFunction,
        settings: &RaycastSettings,
        geometry: VolumeGeometry,
    ) -> Self {
        let ranges = source.ranges();
        let table = TfTable::new(tf, 1024, settings.step / settings.step_ref);
        let g = ranges.block_grid();
        let last = table.entries.len() - 1;
        let mut alpha = Vec::with_capacity((g[0] * g[1] * g[2]) as usize);
        for z in 0..g[2] {
            for y in 0..g[1] {
                for x in 0..g[0] {
                    let r = ranges.grown_block([x, y, z]);
                    if table.transparent(r) {
                        alpha.push(0.0);
                        continue;
                    }
                    let i = |v: f32| {
                        (((v - table.v0) * table.per_unit).clamp(0.0, last as f32)) as usize
                    };
                    let (a, b) = (i(r.lo), i(r.hi).max(i(r.lo)));
                    let e = &table.entries[a..=b];
                    let mean = e.iter().map(|e| e[3]).sum::<f32>() / e.len() as f32;
                    // Visible: at least a little opacity, so it is counted.
                    alpha.push(mean.max(1e-6));
                }
            }
        }
        let tiles = ranges
            .data_tiles()
            .iter()
            .copied()
            .filter(|&t| !table.transparent(ranges.grown_tile(t)))
            .collect();
        Self {
            geometry,
            grid: g,
            alpha,
            step: settings.step,
            ert: settings.ert_threshold,
            tiles,
            tile: source.layout().tile,
        }
    }

    /// Features of each run (its cells' boxes, voxel-grid units) for
    /// `camera` at `width × height`.
    pub fn features(
        &self,
        camera: &Camera,
        width: u32,
        height: u32,
        runs: &[Vec<Box3>],
    ) -> Result<Vec<ImageFeatures>> {
        let rays = camera.rays(width, height)?;
        let mut out: Vec<ImageFeatures> = runs
            .iter()
            .map(|boxes| {
                let r = Region::new(boxes.clone())
                    .map(|r| r.screen_rect(&self.geometry, &rays))
                    .unwrap_or([0; 4]);
                let p = self.tile;
                let tiles = self
                    .tiles
                    .iter()
                    .filter(|t| {
                        let lo = t.map(|v| v * p);
                        let tb = Box3::new(lo, lo.map(|v| v + p));
                        boxes.iter().any(|b| !b.intersect(&tb).is_empty())
                    })
                    .count();
                ImageFeatures {
                    pixels: f64::from(r[2].saturating_sub(r[0]))
                        * f64::from(r[3].saturating_sub(r[1])),
                    samples: 0.0,
                    tiles: tiles as f64,
                }
            })
            .collect();
        let k = width.max(height).div_ceil(RAYS_ACROSS).max(1);
        let g = &self.geometry;
        let b = g.bounds();
        let (lo, hi) = (b.lo, b.hi);
        for py in (0..height).step_by(k as usize) {
            for px in (0..width).step_by(k as usize) {
                let weight = f64::from(k.min(width - px) * k.min(height - py));
                let (cx, cy) = ((px + k / 2).min(width - 1), (py + k / 2).min(height - 1));
                let ray = rays.ray(cx, cy);
                let Some((t0, t1)) = slab(ray.origin, ray.dir, lo, hi) else {
                    continue;
                };
                let ds = self.step * COARSE as f32;
                let (mut run, mut transmit) = (usize::MAX, 1.0f32);
                let mut t = t0.max(0.0) + 0.5 * ds;
                while t < t1 {
                    let p = ray.origin + ray.dir * t;
                    t += ds;
                    // Tree units: voxel i spans [i, i + 1).
                    let u: [f32; 3] =
                        std::array::from_fn(|a| (p[a] - g.origin[a]) / g.spacing[a] + 0.5);
                    let Some(r) = runs.iter().position(|bs| bs.iter().any(|b| inside(b, u))) else {
                        continue;
                    };
                    if r != run {
                        (run, transmit) = (r, 1.0);
                    }
                    if 1.0 - transmit >= self.ert {
                        continue;
                    }
                    let b: [u32; 3] = std::array::from_fn(|a| {
                        ((u[a].max(0.0) / 8.0) as u32).min(self.grid[a] - 1)
                    });
                    let i = ((b[2] * self.grid[1] + b[1]) * self.grid[0] + b[0]) as usize;
                    let alpha = self.alpha[i];
                    if alpha > 0.0 {
                        // Samples until the opacity passes the threshold,
                        // when that is within this step.
                        let until = if alpha >= 1.0 {
                            1.0
                        } else {
                            (((1.0 - self.ert) / transmit).ln() / (1.0 - alpha).ln()).ceil()
                        };
                        if until <= COARSE as f32 {
                            out[r].samples += f64::from(until.max(1.0)) * weight;
                            transmit = 0.0;
                        } else {
                            out[r].samples += f64::from(COARSE) * weight;
                            transmit *= (1.0 - alpha).powi(COARSE as i32);
                        }
                    }
                }
            }
        }
        Ok(out)
    }
}

fn inside(b: &Box3, u: [f32; 3]) -> bool {
    (0..3).all(|a| u[a] >= b.lo[a] as f32 && u[a] < b.hi[a] as f32)
}

/// Where a ray is inside a box: `(t_enter, t_exit)`.
fn slab(o: glam::Vec3, d: glam::Vec3, lo: glam::Vec3, hi: glam::Vec3) -> Option<(f32, f32)> {
    let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (x, y) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        t0 = t0.max(x.min(y));
        t1 = t1.min(x.max(y));
    }
    (t1 > t0.max(0.0)).then_some((t0, t1))
}
