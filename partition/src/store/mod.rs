//! The cropped-slice store (docs/algorithms.md §4; its files byte by byte
//! in docs/store-format.md): a directory holding `pieces.bin` (each piece:
//! a slice rectangle's masked voxel values, little-endian, then its mask
//! bits), `sps.bin` (slab-projection counts), `bricks.bin` (one record per
//! tile that can hold data: payload plus an apron of 2, see `bricksrc`)
//! and `ranges.bin` (min/max of every 8³ block of those tiles), per pyramid
//! level `bricks.L<l>.bin` and `ranges.L<l>.bin`, and `manifest.json`
//! (version 3: dimensions, voxel type, spacing, every piece's slice,
//! rectangle, offset, length and CRC-32, the slabs, the base bricks, the
//! records and ranges of every level with their CRC-32, the histogram).
//!
//! Crash safety: a run writes a second generation of the data files beside
//! the store it replaces and publishes it by an atomic rename of the
//! manifest after the data is synced (docs/store-format.md §15); the old
//! store stays complete until then, and a directory without a manifest
//! opens as incomplete. Opening verifies every piece and names the first
//! bad one.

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
