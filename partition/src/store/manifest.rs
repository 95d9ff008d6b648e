//! The store's manifest, `manifest.json`.

use super::Rect;
use crate::{BaseBrick, Blocks, VoxelType};
use serde::{Deserialize, Serialize};

/// The `format` field of every manifest.
pub const FORMAT: &str = "flexblock-store";
/// The manifest version this code writes. Version 3 adds the pyramid's
/// levels and the value histogram; version 2 (level 0 only) and version 1
/// (no brick records, no block ranges: bricks cut from the cropped slices)
/// still open and render at level 0.
pub const VERSION: u32 = 3;
/// Bins of the manifest's value histogram.
pub const HISTOGRAM_BINS: usize = 4096;
/// The oldest manifest version this code reads.
pub const MIN_VERSION: u32 = 1;

/// One brick record in `bricks.bin` (store version 2): tile `tile`'s
/// payload plus apron, `BrickLayout::record_bytes` long.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BrickRecord {
    pub tile: [u32; 3],
    pub offset: u64,
    pub crc32: u32,
}

/// Where the block ranges of the records' tiles are: `ranges.bin`, in
/// record order (see `BlockRanges::to_bytes`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RangesEntry {
    pub len: u64,
    pub crc32: u32,
}

/// One level of the pyramid above level 0 (store version 3): its
/// dimensions, brick records in `bricks.L<level>.bin` and block ranges in
/// `ranges.L<level>.bin`, bricked as level 0 is.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LevelEntry {
    pub level: u32,
    pub dims: [u32; 3],
    pub records: Vec<BrickRecord>,
    pub ranges: RangesEntry,
}

/// `bricks.bin` of level `l`: `bricks.L<l>.bin` (level 0: `bricks.bin`).
pub(crate) fn level_file(base: &str, l: u32) -> String {
    match l {
        0 => base.to_string(),
        l => with_infix(base, &format!("L{l}")),
    }
}

/// `base` with `.infix` before its extension: `pieces.bin` → `pieces.1.bin`.
fn with_infix(base: &str, infix: &str) -> String {
    match base.rsplit_once('.') {
        None => base.to_string(),
        Some((stem, ext)) => format!("{stem}.{infix}.{ext}"),
    }
}

/// Counts of the values rendering sees (luminance for colour) over the
/// region's voxels, in [`HISTOGRAM_BINS`] equal bins from `min` to `max`
/// (the region's finite extremes; a value `v` falls in bin
/// `⌊(v − min) / (max − min) · bins⌋`, the maximum in the last). Non-finite
/// values are counted apart.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    pub min: f32,
    pub max: f32,
    pub bins: Vec<u64>,
    #[serde(default)]
    pub non_finite: u64,
}

impl Histogram {
    /// The bin of finite value `v` in `[min, max]`.
    pub fn bin_of(&self, v: f32) -> usize {
        let n = self.bins.len();
        if self.max <= self.min {
            return 0;
        }
        let t = (f64::from(v) - f64::from(self.min)) / (f64::from(self.max) - f64::from(self.min));
        ((t * n as f64) as usize).min(n - 1)
    }
}

/// One stored piece: a rectangle of slice `z`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Piece {
    pub z: u32,
    pub rect: Rect,
    /// Byte offset in `pieces.bin`.
    pub offset: u64,
    /// Bytes: `rect.area() × voxel bytes` values, then `⌈area/8⌉` mask bytes.
    pub len: u64,
    pub crc32: u32,
}

/// One slab and where its projection counts are in `sps.bin`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlabEntry {
    pub z0: u32,
    pub z1: u32,
    pub bbox: Option<Rect>,
    pub offset: u64,
    pub len: u64,
    pub crc32: u32,
}

/// Totals recorded at the end of `prep`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StoreStats {
    pub nonempty_voxels: u64,
    /// Bytes of voxel data in the input (dims × voxel bytes).
    pub input_bytes: u64,
    /// Bytes in `pieces.bin`.
    pub stored_bytes: u64,
}

/// Everything about a store but its voxel data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    /// Which of two sets of data files the manifest describes (0:
    /// `pieces.bin`, …; 1: `pieces.1.bin`, …): a re-run of `prep` writes
    /// the other set beside the old store and publishes it by replacing
    /// the manifest atomically, so one complete store always opens.
    #[serde(default)]
    pub generation: u32,
    pub dims: [u32; 3],
    pub voxel: VoxelType,
    pub spacing: [f32; 3],
    /// Where the data came from.
    pub source: String,
    /// How the region of interest was chosen.
    pub segmentation: String,
    pub brick_size: u32,
    pub stats: StoreStats,
    pub pieces: Vec<Piece>,
    pub slabs: Vec<SlabEntry>,
    pub bricks: Vec<BaseBrick>,
    /// Blocks (regions per slab) and block groups (§3).
    #[serde(default)]
    pub blocks: Blocks,
    /// Brick records (version 2; empty in version 1, or when the brick size
    /// is not a multiple of 8 and the store cannot be rendered).
    #[serde(default)]
    pub records: Vec<BrickRecord>,
    /// The block ranges of the records' tiles (version 2).
    #[serde(default)]
    pub ranges: Option<RangesEntry>,
    /// The pyramid's levels 1..L, in order (version 3; empty: level 0
    /// only).
    #[serde(default)]
    pub levels: Vec<LevelEntry>,
    /// The region's value histogram (version 3).
    #[serde(default)]
    pub histogram: Option<Histogram>,
}

impl Manifest {
    /// The file name of data file `base` (e.g. `pieces.bin`) in this
    /// manifest's generation.
    pub fn file(&self, base: &str) -> String {
        file_of(base, self.generation)
    }
}

/// `base` in generation `g`: `pieces.bin`, or `pieces.1.bin`.
pub(crate) fn file_of(base: &str, g: u32) -> String {
    match g {
        0 => base.to_string(),
        g => with_infix(base, &g.to_string()),
    }
}
