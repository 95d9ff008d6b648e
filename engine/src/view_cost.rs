//! What a node image will cost for one view, known before rendering it
//! (docs/algorithms.md §18): its screen rectangle (the pixels its rays
//! start from) and what those rays do, found by a coarse march that
//! follows the bricked ray caster's loop (one ray per `k × k` pixels, one
//! step for [`COARSE`] samples). A node image's rays cross the whole
//! volume, not only its cells: per tile they meet, the march tells a tile
//! the region skips (outside its cells, or invisible under the transfer
//! function; a macro cell of such tiles is passed in one jump), a tile
//! its faces cut (a sample of another region jumps to the next box of
//! this one), and a tile inside, where an invisible 8³ block is jumped
//! over and a visible one sampled. It counts the *samples* composited and
//! the *lookups* (the loop's tile, block and region decisions: one per
//! jump and per run of samples), and stops a ray where the image's own
//! accumulated opacity passes early termination (a node image starts
//! transparent: opacity on other nodes does not stop its rays). A block's
//! opacity is the table's mean over its value range: where a block is
//! partly empty its samples there are transparent, so with early
//! termination the estimate runs high (+5 % to +31 % on the test's opaque
//! halves; within ±1.1 % without termination).
//! A profile turns these into time (`per_image + per_pixel·pixels +
//! per_sample·samples + per_lookup·lookups + per_tile·tiles`, fitted by
//! `partition --calibrate`).

use crate::bricks::schedule::TfTable;
use crate::bricks::{Overlap, Region};
use crate::error::Result;
use flexblock_partition::bricksrc::voxel_values;
use flexblock_partition::bricksrc::{APRON, BLOCK};
use flexblock_partition::{Box3, BrickLayout, BrickSource};
use flexblock_raytrace::{Camera, RayGenerator, RaycastSettings, TransferFunction, VolumeGeometry};

/// Samples one coarse step stands for.
pub const COARSE: u32 = 4;
/// Coarse rays across the image's longer side.
pub const RAYS_ACROSS: u32 = 64;

/// A node image's per-view features.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ImageFeatures {
    /// Pixels of its screen rectangle.
    pub pixels: f64,
    /// Estimated samples its rays composite.
    pub samples: f64,
    /// Estimated lookups of its rays: jumps over skipped macro cells,
    /// tiles, blocks and other regions' samples, and runs of samples.
    pub lookups: f64,
    /// Tiles with data visible under the TF that its cells meet (each is
    /// uploaded, paged and stepped through by the image's rays).
    pub tiles: f64,
}

impl ImageFeatures {
    /// The features in the order a view fit's coefficients take them.
    pub fn to_array(&self) -> [f64; 4] {
        [self.pixels, self.samples, self.lookups, self.tiles]
    }
}

/// The block grid's opacities under one transfer function and step.
#[derive(Clone, Debug)]
pub struct ViewCost {
    geometry: VolumeGeometry,
    layout: BrickLayout,
    grid: [u32; 3],
    /// Mean opacity per sample of each block's voxels (0: invisible).
    alpha: Vec<f32>,
    /// Per tile (linear index): the TF can see its grown range.
    visible: Vec<bool>,
    step: f32,
    ert: f32,
}

/// How a node image's rays meet a tile (the planner's classes).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Class {
    /// Jumped over: outside the image's cells, or invisible.
    Skip,
    /// Cut by the cells' faces: samples are tested against the boxes.
    Cut,
    /// Inside one cell.
    Inside,
}

/// Lookups of a jump: the shader lands one sample short of the exit (so
/// rounding passes no sample over) and steps once more.
const JUMP: f64 = 2.0;

/// Tiles per macro cell along an axis (the shader's `MACRO`).
const MACRO: u32 = 4;

/// One node image as the march sees it.
struct Image {
    boxes: Vec<Box3>,
    rect: [u32; 4],
    class: Vec<Class>,
    /// Per macro cell: every tile in it is skipped.
    macro_skip: Vec<bool>,
}

impl ViewCost {
    /// The block opacities of `source` under `tf` and `settings`: every
    /// data tile with a visible block is read once (the mean opacity of a
    /// block's voxels is what its samples accumulate on average; its value
    /// range alone does not tell thin structure from solid).
    pub fn new(
        source: &dyn BrickSource,
        tf: &TransferFunction,
        settings: &RaycastSettings,
        geometry: VolumeGeometry,
    ) -> Result<Self> {
        let ranges = source.ranges();
        let layout = *source.layout();
        let table = TfTable::new(tf, 1024, settings.step / settings.step_ref);
        let g = ranges.block_grid();
        let last = table.entries.len() - 1;
        let index = |v: f32| (((v - table.v0) * table.per_unit).clamp(0.0, last as f32)) as usize;
        let block_index = |b: [u32; 3]| ((b[2] * g[1] + b[1]) * g[0] + b[0]) as usize;
        let mut alpha = Vec::with_capacity((g[0] * g[1] * g[2]) as usize);
        for z in 0..g[2] {
            for y in 0..g[1] {
                for x in 0..g[0] {
                    let r = ranges.grown_block([x, y, z]);
                    if table.transparent(r) {
                        alpha.push(0.0);
                        continue;
                    }
                    // A constant tile (no data) holds its one value.
                    let e = &table.entries[index(r.lo)..=index(r.hi).max(index(r.lo))];
                    let mean = e.iter().map(|e| e[3]).sum::<f32>() / e.len() as f32;
                    alpha.push(mean.max(1e-6));
                }
            }
        }
        // Data tiles: the mean over each visible block's voxels.
        let bpt = layout.tile / BLOCK;
        let side = layout.record_side() as usize;
        let bytes = layout.voxel.bytes();
        let mut record = vec![0u8; layout.record_bytes()];
        let mut row = vec![0f32; layout.tile as usize];
        for &t in ranges.data_tiles() {
            let blocks: Vec<[u32; 3]> = (0..bpt * bpt * bpt)
                .map(|i| {
                    let l = [i % bpt, i / bpt % bpt, i / (bpt * bpt)];
                    std::array::from_fn(|a| t[a] * bpt + l[a])
                })
                .filter(|b| (0..3).all(|a| b[a] < g[a]) && alpha[block_index(*b)] > 0.0)
                .collect();
            if blocks.is_empty() {
                continue;
            }
            source.read_brick(t, &mut record)?;
            for b in blocks {
                let lo = b.map(|v| v * BLOCK);
                let hi: [u32; 3] = std::array::from_fn(|a| (lo[a] + BLOCK).min(layout.dims[a]));
                let (mut sum, mut n) = (0.0f64, 0usize);
                for vz in lo[2]..hi[2] {
                    for vy in lo[1]..hi[1] {
                        // Record voxel (i, j, k) is volume voxel tile_lo − APRON + (i, j, k).
                        let at = |v: u32, a: usize| (v - t[a] * layout.tile + APRON) as usize;
                        let start = ((at(vz, 2) * side + at(vy, 1)) * side + at(lo[0], 0)) * bytes;
                        let w = (hi[0] - lo[0]) as usize;
                        voxel_values(
                            layout.voxel,
                            &record[start..start + w * bytes],
                            &mut row[..w],
                        );
                        for &v in &row[..w] {
                            if v.is_finite() {
                                sum += f64::from(table.entries[index(v)][3]);
                            }
                            n += 1;
                        }
                    }
                }
                let i = block_index(b);
                alpha[i] = ((sum / n.max(1) as f64) as f32).max(1e-6);
            }
        }
        let visible = (0..layout.tile_count())
            .map(|i| !table.transparent(ranges.grown_tile(layout.tile_at(i))))
            .collect();
        Ok(Self {
            geometry,
            layout,
            grid: g,
            alpha,
            visible,
            step: settings.step,
            ert: settings.ert_threshold,
        })
    }

    /// Per tile, how the rays of an image of `boxes` meet it.
    fn image(&self, boxes: &[Box3], rays: &RayGenerator) -> Image {
        let region = Region::new(boxes.to_vec()).ok();
        let rect = region
            .as_ref()
            .map(|r| r.screen_rect(&self.geometry, rays))
            .unwrap_or([0; 4]);
        let class: Vec<Class> = (0..self.layout.tile_count())
            .map(|i| {
                let Some(r) = &region else {
                    return Class::Skip;
                };
                if !self.visible[i] {
                    return Class::Skip;
                }
                match r.overlap(&self.layout, self.layout.tile_at(i)) {
                    Overlap::Outside => Class::Skip,
                    Overlap::Cut => Class::Cut,
                    Overlap::Inside => Class::Inside,
                }
            })
            .collect();
        let n = self.layout.tiles();
        let m = n.map(|v| v.div_ceil(MACRO));
        let mut macro_skip = vec![true; (m[0] * m[1] * m[2]) as usize];
        for (i, c) in class.iter().enumerate() {
            if *c != Class::Skip {
                let t = self.layout.tile_at(i);
                let q = t.map(|v| v / MACRO);
                macro_skip[((q[2] * m[1] + q[1]) * m[0] + q[0]) as usize] = false;
            }
        }
        Image {
            boxes: boxes.to_vec(),
            rect,
            class,
            macro_skip,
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
        let images: Vec<Image> = runs.iter().map(|b| self.image(b, &rays)).collect();
        let mut out: Vec<ImageFeatures> = images
            .iter()
            .map(|im| {
                let p = self.layout.tile;
                let tiles = im
                    .class
                    .iter()
                    .enumerate()
                    .filter(|(i, c)| {
                        **c != Class::Skip && {
                            let lo = self.layout.tile_at(*i).map(|v| v * p);
                            let tb = Box3::new(lo, lo.map(|v| v + p));
                            im.boxes.iter().any(|b| !b.intersect(&tb).is_empty())
                        }
                    })
                    .count();
                let r = im.rect;
                ImageFeatures {
                    pixels: f64::from(r[2].saturating_sub(r[0]))
                        * f64::from(r[3].saturating_sub(r[1])),
                    tiles: tiles as f64,
                    ..ImageFeatures::default()
                }
            })
            .collect();
        let k = width.max(height).div_ceil(RAYS_ACROSS).max(1);
        let b = self.geometry.bounds();
        for py in (0..height).step_by(k as usize) {
            for px in (0..width).step_by(k as usize) {
                let weight = f64::from(k.min(width - px) * k.min(height - py));
                let (cx, cy) = ((px + k / 2).min(width - 1), (py + k / 2).min(height - 1));
                let ray = rays.ray(cx, cy);
                let Some((t0, t1)) = slab(ray.origin, ray.dir, b.lo, b.hi) else {
                    continue;
                };
                for (im, f) in images.iter().zip(out.iter_mut()) {
                    let r = im.rect;
                    if cx < r[0] || cx >= r[2] || cy < r[1] || cy >= r[3] {
                        continue;
                    }
                    let (samples, lookups) = self.march(im, ray.origin, ray.dir, t0, t1);
                    f.samples += samples * weight;
                    f.lookups += lookups * weight;
                }
            }
        }
        Ok(out)
    }

    /// One coarse ray of `im` through the volume from `t0` to `t1`: the
    /// samples it composites and the lookups it makes.
    fn march(&self, im: &Image, o: glam::Vec3, d: glam::Vec3, t0: f32, t1: f32) -> (f64, f64) {
        let g = &self.geometry;
        let n = self.layout.tiles();
        let m = n.map(|v| v.div_ceil(MACRO));
        let p = self.layout.tile as f32;
        let ds = self.step * COARSE as f32;
        let (mut samples, mut lookups) = (0.0f64, 0.0f64);
        let mut transmit = 1.0f32;
        // What the last step was in: (macro cell, tile, block), and
        // whether it was a gap between this image's boxes.
        let mut last = (usize::MAX, usize::MAX, usize::MAX, false);
        let mut t = t0.max(0.0) + 0.5 * ds;
        while t < t1 {
            let x = o + d * t;
            t += ds;
            // Tree units: voxel i spans [i, i + 1).
            let u: [f32; 3] = std::array::from_fn(|a| (x[a] - g.origin[a]) / g.spacing[a] + 0.5);
            let tc: [u32; 3] = std::array::from_fn(|a| ((u[a].max(0.0) / p) as u32).min(n[a] - 1));
            let q = tc.map(|v| v / MACRO);
            let mi = ((q[2] * m[1] + q[1]) * m[0] + q[0]) as usize;
            if im.macro_skip[mi] {
                if last.0 != mi {
                    lookups += JUMP;
                }
                last = (mi, usize::MAX, usize::MAX, false);
                continue;
            }
            let ti = self.layout.tile_index(tc);
            let class = im.class[ti];
            if class == Class::Skip {
                if last.1 != ti {
                    lookups += JUMP;
                }
                last = (mi, ti, usize::MAX, false);
                continue;
            }
            if class == Class::Cut && !im.boxes.iter().any(|b| inside(b, u)) {
                if last.1 != ti || !last.3 {
                    lookups += JUMP;
                }
                last = (mi, ti, usize::MAX, true);
                continue;
            }
            let bc: [u32; 3] =
                std::array::from_fn(|a| ((u[a].max(0.0) / 8.0) as u32).min(self.grid[a] - 1));
            let bi = ((bc[2] * self.grid[1] + bc[1]) * self.grid[0] + bc[0]) as usize;
            let alpha = self.alpha[bi];
            if last.1 != ti || last.2 != bi || last.3 {
                // A run of samples, or a jump over an invisible block.
                lookups += if alpha <= 0.0 { JUMP } else { 1.0 };
            }
            last = (mi, ti, bi, false);
            if alpha <= 0.0 {
                continue;
            }
            // Samples until the opacity passes the threshold, when that
            // is within this step.
            let until = if alpha >= 1.0 {
                1.0
            } else {
                (((1.0 - self.ert) / transmit).ln() / (1.0 - alpha).ln()).ceil()
            };
            if until <= COARSE as f32 {
                samples += f64::from(until.max(1.0));
                break;
            }
            samples += f64::from(COARSE);
            transmit *= (1.0 - alpha).powi(COARSE as i32);
        }
        (samples, lookups)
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
