//! The data side of flexblock, with no GPU and no notion of rays.
//!
//! Volume data enters flexblock here and nowhere else: a [`SliceSource`]
//! yields one z-slice at a time as a typed buffer (the raw reader,
//! [`RawSource`], is the first), so that preprocessing can stream volumes far
//! larger than memory. Small volumes can be gathered into an in-memory
//! [`Volume`] (tests, the reference ray caster, single-GPU rendering), and
//! [`procedural`] builds closed-form volumes for tests and the demo.
//! Extents everywhere are half-open voxel boxes, [`Box3`].
//!
//! Later stages (region growing, the cropped-slice store, slab projections,
//! bricks, partitioners and the flex-block tree) extend this crate. The
//! renderer reads bricks through one [`BrickSource`] (a store or an
//! in-memory volume), see [`bricksrc`].

mod blocks;
mod box3;
mod bricks;
pub mod bricksrc;
mod error;
pub mod formats;
pub mod grow;
pub mod partitioners;
pub mod prep;
pub mod procedural;
mod source;
mod sps;
pub mod store;
#[cfg(test)]
pub(crate) mod test_data;
mod volume;
mod voxel;

pub use blocks::{Block, BlockGroup, Blocks};
pub use box3::Box3;
pub use bricks::{octant_order, BaseBrick, BrickBuilder};
pub use bricksrc::{BlockRanges, BrickLayout, BrickSource, Range, VolumeBricks};
pub use error::{Error, Result};
pub use source::{parse_dims, parse_spacing, RawLayout, RawSource, SliceSource};
pub use sps::{SlabBuilder, SlabProjection};
pub use volume::{sanitize_f32, OwnedSlices, Volume, VolumeSlices, VoxelData};
pub use voxel::{Endian, VoxelType};
