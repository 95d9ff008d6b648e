//! The store's manifest, `manifest.json`.

use super::Rect;
use crate::{BaseBrick, Blocks, VoxelType};
use serde::{Deserialize, Serialize};

/// The `format` field of every manifest.
pub const FORMAT: &str = "flexblock-store";
/// The manifest version this code writes. Version 1 (no brick records, no
/// block ranges) still opens; its bricks are cut from the cropped slices.
pub const VERSION: u32 = 2;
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
    match (g, base.rsplit_once('.')) {
        (0, _) | (_, None) => base.to_string(),
        (g, Some((stem, ext))) => format!("{stem}.{g}.{ext}"),
    }
}
