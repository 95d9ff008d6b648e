//! Linked slice views: the axial (z), coronal (y) and sagittal (x) slices
//! through a crosshair point, sampled from the bricks of the pyramid level
//! the 3D view has resident (the brick records the renderer streams, read
//! through the same `BrickSource`), coloured by the transfer function.
//! Clicking in a slice moves the crosshair; the crosshair is drawn in the
//! 3D view by the panel.
//!
//! A slice pixel is the level's voxel there (nearest, no interpolation:
//! a slice shows the data as stored) in the function's colour, opacity
//! left out (a slice is a colour map of the values, as in ParaView and
//! Slicer). Images: axial x across and y down; coronal x across and z up;
//! sagittal y across and z up.

use anyhow::{Context, Result};
use flexblock_partition::bricksrc::{voxel_values, APRON};
use flexblock_partition::BrickSource;
use flexblock_raytrace::{Image, TransferFunction};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// A value histogram: counts per bin over a value range.
pub type Counts = (Vec<u64>, (f32, f32));

/// The three orientations, in the order the images are kept.
pub const AXES: [&str; 3] = ["axial", "coronal", "sagittal"];

/// Tile values kept between slices, at most (bytes of `f32`).
const CACHE_BYTES: usize = 96 << 20;

/// Where slices are read from: a level's bricks and its scale.
#[derive(Clone, Debug)]
pub struct SliceSource {
    pub bricks: Arc<dyn BrickSource>,
    /// Its pyramid level: a voxel covers 2^level voxels of full resolution.
    pub level: usize,
}

/// The slice views' state.
#[derive(Debug)]
pub struct SliceViews {
    /// The crosshair, in voxel coordinates of full resolution.
    pub crosshair: [f32; 3],
    /// The full-resolution grid's voxel counts.
    dims: [u32; 3],
    /// What the images were made from: level, voxel of that level, and
    /// the function.
    made: Option<(usize, [u32; 3], TransferFunction)>,
    /// Linear RGB images (alpha 1), in [`AXES`] order.
    pub images: Option<[Image; 3]>,
    /// The level the images show.
    pub level: usize,
    tiles: HashMap<(usize, [u32; 3]), Arc<Vec<f32>>>,
    /// A new image was made (textures must be updated).
    pub fresh: bool,
}

impl SliceViews {
    /// Views of a volume of `dims` voxels (full resolution), the crosshair
    /// at its centre.
    pub fn new(dims: [u32; 3]) -> Self {
        Self {
            crosshair: dims.map(|d| (d.saturating_sub(1) / 2) as f32),
            dims,
            made: None,
            images: None,
            level: 0,
            tiles: HashMap::new(),
            fresh: false,
        }
    }

    /// Moves the crosshair (clamped into the volume).
    pub fn set_crosshair(&mut self, c: [f32; 3]) {
        self.crosshair =
            std::array::from_fn(|a| c[a].clamp(0.0, self.dims[a].saturating_sub(1) as f32));
    }

    /// The crosshair's voxel at `level`.
    fn voxel_at(&self, level: usize, layout_dims: [u32; 3]) -> [u32; 3] {
        let k = (1u64 << level) as f32;
        std::array::from_fn(|a| {
            let i = ((self.crosshair[a] + 0.5) / k).floor().max(0.0) as u32;
            i.min(layout_dims[a].saturating_sub(1))
        })
    }

    /// Makes the images again when the crosshair's voxel, the level or
    /// the function changed; true when it did.
    pub fn update(&mut self, src: &SliceSource, tf: &TransferFunction) -> Result<bool> {
        let dims = src.bricks.layout().dims;
        let at = self.voxel_at(src.level, dims);
        if self
            .made
            .as_ref()
            .is_some_and(|(l, v, t)| *l == src.level && *v == at && t == tf)
        {
            return Ok(false);
        }
        let mut get = |t: [u32; 3]| self.tile(src, t);
        let mut images = Vec::with_capacity(3);
        for axis in 0..3 {
            images.push(slice(&mut get, src.bricks.layout(), axis, at, tf)?);
        }
        let images: [Image; 3] = images.try_into().expect("three slices");
        self.images = Some(images);
        self.level = src.level;
        self.made = Some((src.level, at, tf.clone()));
        self.fresh = true;
        Ok(true)
    }

    /// Tile `t`'s record as values (apron included), read once and kept
    /// while the cache has room; `None` for a tile without data (zeros).
    fn tile(&mut self, src: &SliceSource, t: [u32; 3]) -> Result<Option<Arc<Vec<f32>>>> {
        let b = &src.bricks;
        if !b.ranges().has_data(t) {
            return Ok(None);
        }
        if let Some(v) = self.tiles.get(&(src.level, t)) {
            return Ok(Some(Arc::clone(v)));
        }
        let layout = b.layout();
        let mut bytes = vec![0u8; layout.record_bytes()];
        b.read_brick(t, &mut bytes)
            .with_context(|| format!("reading brick {t:?} of {} for a slice", b.describe()))?;
        let mut values = vec![0.0f32; layout.record_voxels()];
        voxel_values(layout.voxel, &bytes, &mut values);
        let kept: usize = self.tiles.values().map(|v| v.len() * 4).sum();
        if kept + values.len() * 4 > CACHE_BYTES {
            self.tiles.clear();
        }
        let v = Arc::new(values);
        self.tiles.insert((src.level, t), Arc::clone(&v));
        Ok(Some(v))
    }

    /// Writes the images as `PREFIX-axial.png` and so on.
    pub fn save(&self, prefix: &Path) -> Result<()> {
        let Some(images) = &self.images else {
            anyhow::bail!("shot-slices:{}: no slices made yet", prefix.display());
        };
        let stem = prefix
            .file_name()
            .map_or("slices".into(), |s| s.to_string_lossy().to_string());
        for (image, name) in images.iter().zip(AXES) {
            let path = prefix.with_file_name(format!("{stem}-{name}.png"));
            image
                .write_png(&path, [0.0; 3])
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        Ok(())
    }

    /// The crosshair from a click at `(u, v)` ∈ [0, 1)² of slice `axis`'s
    /// image (see the module's orientations).
    pub fn clicked(&mut self, axis: usize, (u, v): (f32, f32)) {
        let d = self.dims.map(|d| d as f32);
        let mut c = self.crosshair;
        match axis {
            0 => {
                c[0] = u * d[0] - 0.5;
                c[1] = v * d[1] - 0.5;
            }
            1 => {
                c[0] = u * d[0] - 0.5;
                c[2] = (1.0 - v) * d[2] - 0.5;
            }
            _ => {
                c[1] = u * d[1] - 0.5;
                c[2] = (1.0 - v) * d[2] - 0.5;
            }
        }
        self.set_crosshair(c);
    }

    /// Where the crosshair is on slice `axis`'s image, in [0, 1]².
    pub fn crosshair_on(&self, axis: usize) -> (f32, f32) {
        let d = self.dims.map(|d| d as f32);
        let f = |a: usize| (self.crosshair[a] + 0.5) / d[a];
        match axis {
            0 => (f(0), f(1)),
            1 => (f(0), 1.0 - f(2)),
            _ => (f(1), 1.0 - f(2)),
        }
    }
}

/// Slice `axis` (0 axial, 1 coronal, 2 sagittal) through voxel `at` of the
/// level `layout` describes, read tile by tile through `get`.
fn slice(
    get: &mut impl FnMut([u32; 3]) -> Result<Option<Arc<Vec<f32>>>>,
    layout: &flexblock_partition::BrickLayout,
    axis: usize,
    at: [u32; 3],
    tf: &TransferFunction,
) -> Result<Image> {
    let d = layout.dims;
    // Image axes (across, down) and the fixed axis; `down_up` flips rows.
    let (across, down, fixed, flip) = match axis {
        0 => (0, 1, 2, false),
        1 => (0, 2, 1, true),
        _ => (1, 2, 0, true),
    };
    let (w, h) = (d[across], d[down]);
    let mut image = Image::new(w, h);
    let side = layout.record_side() as usize;
    let tile = layout.tile;
    for row in 0..h {
        let j = if flip { h - 1 - row } else { row };
        for i in 0..w {
            let mut v = [0u32; 3];
            v[across] = i;
            v[down] = j;
            v[fixed] = at[fixed];
            let t = v.map(|c| c / tile);
            let value = match get(t)? {
                None => 0.0,
                Some(rec) => {
                    let l = v.map(|c| (c % tile + APRON) as usize);
                    rec[(l[2] * side + l[1]) * side + l[0]]
                }
            };
            let [r, g, b, _] = tf.eval(value);
            image.pixels[(row * w + i) as usize] = [r, g, b, 1.0];
        }
    }
    Ok(image)
}

/// The level whose bricks the 3D view holds for every tile with data the
/// three slices through `crosshair` cross: the finest such level from
/// `finest` on (levels finer than `finest` make slices larger than the
/// panel shows), else `fallback` (a level the renderer keeps whole).
pub fn resident_level(
    levels: &[Arc<dyn BrickSource>],
    resident: &std::collections::HashSet<(usize, usize)>,
    crosshair: [f32; 3],
    (finest, fallback): (usize, usize),
) -> usize {
    for (l, src) in levels.iter().enumerate().skip(finest) {
        if l >= fallback {
            break;
        }
        let layout = src.layout();
        let n = layout.tiles();
        let k = (1u64 << l) as f32;
        let at: [u32; 3] = std::array::from_fn(|a| {
            let i = ((crosshair[a] + 0.5) / k).floor().max(0.0) as u32;
            i.min(layout.dims[a].saturating_sub(1)) / layout.tile
        });
        let all = (0..3).all(|fixed| {
            let (a, b) = ((fixed + 1) % 3, (fixed + 2) % 3);
            (0..n[a]).all(|i| {
                (0..n[b]).all(|j| {
                    let mut t = [0u32; 3];
                    t[fixed] = at[fixed];
                    t[a] = i;
                    t[b] = j;
                    !src.ranges().has_data(t) || resident.contains(&(l, layout.tile_index(t)))
                })
            })
        });
        if all {
            return l;
        }
    }
    fallback.max(finest).min(levels.len().saturating_sub(1))
}

/// The finest level whose largest side is at most `most` voxels (slices
/// beyond that are more than the panel shows and cost reads).
pub fn smallest_useful(levels: &[Arc<dyn BrickSource>], most: u32) -> usize {
    levels
        .iter()
        .position(|s| s.layout().dims.iter().all(|&d| d <= most))
        .unwrap_or(levels.len().saturating_sub(1))
}

/// The value histogram of a volume that is not a store (a store's is in
/// its manifest): `bins` counts over the volume's value range, read brick
/// by brick through `src` (tiles without data count as zeros), with the
/// manifest's binning rule. `None` for a volume without finite values.
pub fn histogram(src: &dyn BrickSource, bins: usize) -> Result<Option<Counts>> {
    let Some((min, max)) = src.ranges().value_range() else {
        return Ok(None);
    };
    let layout = src.layout();
    let zeros = (0..layout.tile_count()).any(|i| !src.ranges().has_data(layout.tile_at(i)));
    let (min, max) = if zeros {
        (min.min(0.0), max.max(0.0))
    } else {
        (min, max)
    };
    let hist = flexblock_partition::store::Histogram {
        min,
        max,
        bins: vec![0; bins],
        non_finite: 0,
    };
    let mut counts = vec![0u64; bins];
    let side = layout.record_side() as usize;
    let mut bytes = vec![0u8; layout.record_bytes()];
    let mut values = vec![0.0f32; layout.record_voxels()];
    for i in 0..layout.tile_count() {
        let t = layout.tile_at(i);
        let b = layout.tile_box(t);
        let n: u64 = (0..3).map(|a| u64::from(b.hi[a] - b.lo[a])).product();
        if !src.ranges().has_data(t) {
            counts[hist.bin_of(0.0)] += n;
            continue;
        }
        src.read_brick(t, &mut bytes).with_context(|| {
            format!(
                "reading brick {t:?} of {} for its histogram",
                src.describe()
            )
        })?;
        voxel_values(layout.voxel, &bytes, &mut values);
        for z in b.lo[2]..b.hi[2] {
            for y in b.lo[1]..b.hi[1] {
                for x in b.lo[0]..b.hi[0] {
                    let l = [x - b.lo[0], y - b.lo[1], z - b.lo[2]].map(|c| (c + APRON) as usize);
                    let v = values[(l[2] * side + l[1]) * side + l[0]];
                    if v.is_finite() {
                        counts[hist.bin_of(v)] += 1;
                    }
                }
            }
        }
    }
    Ok(Some((counts, (min, max))))
}
