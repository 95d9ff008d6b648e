//! The store's manifest, `manifest.json`.

use super::Rect;
use crate::{BaseBrick, Blocks, VoxelType};
use serde::{Deserialize, Serialize};

/// The `format` field of every manifest.
pub const FORMAT: &str = "flexblock-store";
/// The manifest version this code writes and reads.
pub const VERSION: u32 = 1;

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
}
