//! The cropped-slice store (ALGORITHMS.md §4): a directory holding
//! `pieces.bin` (each piece: a slice rectangle's masked voxel values,
//! little-endian, then its mask bits), `sps.bin` (slab-projection counts),
//! from version 2 `bricks.bin` (one record per tile that can hold data:
//! payload plus an apron of 2, see `bricksrc`) and `ranges.bin` (min/max of
//! every 8³ block of those tiles), and `manifest.json` (versioned:
//! dimensions, voxel type, spacing, every piece's slice, rectangle, offset,
//! length and CRC-32, the slabs, the base bricks, the brick records with
//! their CRC-32 and the ranges' CRC-32).
//!
//! Crash safety: the writer deletes `manifest.json` before anything else and
//! writes it last, by atomic rename after the data is synced; a store
//! without a manifest opens as incomplete, whatever else is there. Opening
//! verifies every piece and names the first bad one.

mod bricks;
mod crop;
mod lock;
mod manifest;
mod pyramid;
mod reader;
mod relevel;
mod writer;

pub use bricks::StoreBricks;
pub(crate) use crop::crop_rects_of;
pub use crop::{crop_rects, Rect, MAX_REGIONS};
pub use lock::StoreLock;
pub use manifest::{
    BrickRecord, Histogram, LevelEntry, Manifest, Piece, RangesEntry, SlabEntry, StoreStats,
    FORMAT, HISTOGRAM_BINS, MIN_VERSION, VERSION,
};
pub use pyramid::{auto_levels, downsampler_memory, level_dims, level_spacing};
pub use reader::Store;
pub use relevel::add_levels;
pub(crate) use writer::sync_dir;
pub use writer::{StoreWriter, MAX_LEVELS};

#[cfg(test)]
mod tests;
