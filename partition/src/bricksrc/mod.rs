//! Bricks for the renderer (docs/algorithms.md §12): the volume cut into tiles
//! of side `P` on the base-brick grid, each served as one *brick record* —
//! its payload plus an apron of [`APRON`] voxels on every side, clamped at
//! the volume border — with the min/max of every [`BLOCK`]³ block of its
//! payload, from which grown ranges decide what is empty under a transfer
//! function.
//!
//! Every input reaches the engine through one [`BrickSource`]: a store
//! (version 2 reads one record per brick; version 1 cuts bricks from the
//! cropped slices by rows) or an in-memory [`crate::Volume`] bricked on the fly
//! ([`VolumeBricks`]). Tiles outside [`BlockRanges::has_data`] hold only 0
//! in their payload *and* apron, so the renderer never asks for them.

mod cutter;
mod ranges;
mod volume;

pub use cutter::{cut_layers, data_tiles, voxel_value, voxel_values, CutBrick};
pub use ranges::{BlockRanges, Range};
pub use volume::VolumeBricks;

use crate::{Box3, Error, Result, VoxelType};

/// Voxels of apron on every side of a brick's payload: trilinear
/// interpolation reaches one voxel past a tile, central-difference
/// gradients two.
pub const APRON: u32 = 2;
/// Side of the blocks whose value ranges drive in-brick skipping.
pub const BLOCK: u32 = 8;

/// How a volume is cut into bricks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrickLayout {
    pub dims: [u32; 3],
    pub voxel: VoxelType,
    pub spacing: [f32; 3],
    /// Tile side `P` (a multiple of [`BLOCK`]).
    pub tile: u32,
}

impl BrickLayout {
    /// A layout; fails unless the tile side is a positive multiple of
    /// [`BLOCK`] and every dimension is at least 1.
    pub fn new(dims: [u32; 3], voxel: VoxelType, spacing: [f32; 3], tile: u32) -> Result<Self> {
        if tile == 0 || !tile.is_multiple_of(BLOCK) || tile > 1024 {
            return Err(Error::Parse {
                field: "brick size",
                value: tile.to_string(),
                reason: format!("must be a multiple of {BLOCK} from {BLOCK} to 1024"),
            });
        }
        if dims.contains(&0) {
            return Err(Error::Dims {
                dims: dims.map(u64::from),
                reason: "every dimension must be at least 1".into(),
            });
        }
        Ok(Self {
            dims,
            voxel,
            spacing,
            tile,
        })
    }

    /// Tiles per axis.
    pub fn tiles(&self) -> [u32; 3] {
        self.dims.map(|d| d.div_ceil(self.tile))
    }

    /// Number of tiles in the grid.
    pub fn tile_count(&self) -> usize {
        self.tiles().iter().map(|&t| t as usize).product()
    }

    /// Linear index of tile `t` (x fastest).
    pub fn tile_index(&self, t: [u32; 3]) -> usize {
        let n = self.tiles();
        (t[2] as usize * n[1] as usize + t[1] as usize) * n[0] as usize + t[0] as usize
    }

    /// The tile of linear index `i`.
    pub fn tile_at(&self, i: usize) -> [u32; 3] {
        let n = self.tiles().map(|v| v as usize);
        [
            (i % n[0]) as u32,
            (i / n[0] % n[1]) as u32,
            (i / (n[0] * n[1])) as u32,
        ]
    }

    /// The payload voxels of tile `t`, clipped to the volume.
    pub fn tile_box(&self, t: [u32; 3]) -> Box3 {
        Box3::new(
            std::array::from_fn(|a| t[a] * self.tile),
            std::array::from_fn(|a| ((t[a] + 1) * self.tile).min(self.dims[a])),
        )
    }

    /// Side of a brick record: payload plus apron on both sides.
    pub fn record_side(&self) -> u32 {
        self.tile + 2 * APRON
    }

    /// Voxels in one brick record.
    pub fn record_voxels(&self) -> usize {
        (self.record_side() as usize).pow(3)
    }

    /// Bytes of one brick record.
    pub fn record_bytes(&self) -> usize {
        self.record_voxels() * self.voxel.bytes()
    }

    /// Blocks per tile side.
    pub fn blocks_per_tile(&self) -> u32 {
        self.tile / BLOCK
    }
}

/// A volume served as bricks. Implementations are shared by reader threads.
pub trait BrickSource: Send + Sync + std::fmt::Debug {
    /// The brick layout.
    fn layout(&self) -> &BrickLayout;
    /// Value ranges of every block, and which tiles hold anything but 0.
    fn ranges(&self) -> &BlockRanges;
    /// Writes tile `t`'s record into `out` (exactly
    /// [`BrickLayout::record_bytes`]): voxel `(i, j, k)` of the record is
    /// volume voxel `tile_lo − APRON + (i, j, k)` clamped into the volume,
    /// x fastest, little-endian. Verifies the record's checksum on its
    /// first read and names the record when it fails.
    fn read_brick(&self, t: [u32; 3], out: &mut [u8]) -> Result<()>;
    /// Where the bricks come from, for messages and metadata.
    fn describe(&self) -> String;
}

/// Copies the record of tile `t` out of a full-resolution accessor: `row`
/// writes the voxels `x0..x1` of row `(y, z)` (in-volume coordinates) into
/// the slice it is given. Shared by every source so that the apron and
/// border clamping rule is written once.
pub(crate) fn fill_record(
    layout: &BrickLayout,
    t: [u32; 3],
    out: &mut [u8],
    mut row: impl FnMut(u32, u32, u32, u32, &mut [u8]) -> Result<()>,
) -> Result<()> {
    let side = layout.record_side() as i64;
    let bpv = layout.voxel.bytes();
    if out.len() != layout.record_bytes() {
        return Err(Error::Invalid(format!(
            "brick buffer of {} bytes, a record needs {}",
            out.len(),
            layout.record_bytes()
        )));
    }
    let clamp = |a: usize, v: i64| v.clamp(0, i64::from(layout.dims[a]) - 1) as u32;
    let lo: [i64; 3] = std::array::from_fn(|a| i64::from(t[a] * layout.tile) - i64::from(APRON));
    // The in-volume x span of a row, and how many voxels of apron to copy
    // from the first and last voxel of that span.
    let x0 = clamp(0, lo[0]);
    let x1 = clamp(0, lo[0] + side - 1) + 1;
    let left = (i64::from(x0) - lo[0]) as usize;
    let span = (x1 - x0) as usize;
    let right = side as usize - left - span;
    let mut line = vec![0u8; span * bpv];
    for k in 0..side {
        let z = clamp(2, lo[2] + k);
        for j in 0..side {
            let y = clamp(1, lo[1] + j);
            row(x0, x1, y, z, &mut line)?;
            let at = ((k * side + j) * side) as usize * bpv;
            let dst = &mut out[at..at + side as usize * bpv];
            for i in 0..left {
                dst[i * bpv..(i + 1) * bpv].copy_from_slice(&line[..bpv]);
            }
            dst[left * bpv..(left + span) * bpv].copy_from_slice(&line);
            for i in 0..right {
                let o = (left + span + i) * bpv;
                dst[o..o + bpv].copy_from_slice(&line[(span - 1) * bpv..]);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
