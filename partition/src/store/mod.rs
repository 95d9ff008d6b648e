//! The cropped-slice store (ALGORITHMS.md §4): a directory holding
//! `pieces.bin` (each piece: a slice rectangle's masked voxel values,
//! little-endian, then its mask bits), `sps.bin` (slab-projection counts)
//! and `manifest.json` (versioned: dimensions, voxel type, spacing, every
//! piece's slice, rectangle, offset, length and CRC-32, the slabs and the
//! base bricks).
//!
//! Crash safety: the writer deletes `manifest.json` before anything else and
//! writes it last, by atomic rename after the data is synced; a store
//! without a manifest opens as incomplete, whatever else is there. Opening
//! verifies every piece and names the first bad one.

mod crop;
mod manifest;
mod reader;
mod writer;

pub use crop::{crop_rects, Rect, MAX_REGIONS};
pub use manifest::{Manifest, Piece, SlabEntry, StoreStats, FORMAT, VERSION};
pub use reader::Store;
pub use writer::StoreWriter;

#[cfg(test)]
mod tests;
