//! Cutting brick records out of slices read in z order, one tile layer at
//! a time (`P + 2·APRON` slices in memory), with their block ranges: how
//! `prep` writes store version 2, how a version-1 store's metadata is
//! computed once, and how in-memory volumes are checked.

use super::{fill_record, BrickLayout, Range, APRON, BLOCK};
use crate::{BaseBrick, Result, VoxelType};
use std::borrow::Cow;
use std::collections::BTreeMap;

/// One cut brick: its tile, record bytes and block ranges (local blocks,
/// x fastest).
#[derive(Debug)]
pub struct CutBrick<'a> {
    pub tile: [u32; 3],
    pub record: &'a [u8],
    pub ranges: &'a [Range],
}

/// Per tile index: whether the tile's record can hold a voxel of the region
/// (its box grown by [`APRON`] meets a base brick's tight box). Every other
/// record is all 0.
pub fn data_tiles(layout: &BrickLayout, bricks: &[BaseBrick]) -> Vec<bool> {
    let mut wanted = vec![false; layout.tile_count()];
    let n = layout.tiles();
    let p = layout.tile;
    for b in bricks.iter().filter(|b| !b.bbox.is_empty()) {
        let lo: [u32; 3] = std::array::from_fn(|a| b.bbox.lo[a].saturating_sub(APRON) / p);
        let hi: [u32; 3] = std::array::from_fn(|a| ((b.bbox.hi[a] - 1 + APRON) / p).min(n[a] - 1));
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    wanted[layout.tile_index([x, y, z])] = true;
                }
            }
        }
    }
    wanted
}

/// The scalar value rendering sees for voxel bytes `b` of type `t` (NaN for
/// non-finite `f32`; luminance for colour).
pub fn voxel_value(t: VoxelType, b: &[u8]) -> f32 {
    match t {
        VoxelType::U8 => f32::from(b[0]),
        VoxelType::U16 => f32::from(u16::from_le_bytes([b[0], b[1]])),
        VoxelType::I16 => f32::from(i16::from_le_bytes([b[0], b[1]])),
        VoxelType::F32 => crate::sanitize_f32(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        VoxelType::Rgb8 | VoxelType::Rgba8 => {
            0.299 * f32::from(b[0]) + 0.587 * f32::from(b[1]) + 0.114 * f32::from(b[2])
        }
    }
}

/// [`voxel_value`] of every voxel of a row of voxel bytes, into `out`
/// (as many values as fit both), with the type matched once per row so
/// that the loops vectorize (about 10× faster than per voxel).
pub fn voxel_values(t: VoxelType, row: &[u8], out: &mut [f32]) {
    match t {
        VoxelType::U8 => {
            for (d, &b) in out.iter_mut().zip(row) {
                *d = f32::from(b);
            }
        }
        VoxelType::U16 => {
            for (d, b) in out.iter_mut().zip(row.chunks_exact(2)) {
                *d = f32::from(u16::from_le_bytes([b[0], b[1]]));
            }
        }
        VoxelType::I16 => {
            for (d, b) in out.iter_mut().zip(row.chunks_exact(2)) {
                *d = f32::from(i16::from_le_bytes([b[0], b[1]]));
            }
        }
        VoxelType::F32 => {
            for (d, b) in out.iter_mut().zip(row.chunks_exact(4)) {
                *d = crate::sanitize_f32(f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
            }
        }
        VoxelType::Rgb8 | VoxelType::Rgba8 => {
            for (d, b) in out.iter_mut().zip(row.chunks_exact(t.bytes())) {
                *d = voxel_value(t, b);
            }
        }
    }
}

/// Adds the values of a row of voxel bytes to `r`. For u8 the row's
/// minimum and maximum bytes are the same range as every value added (the
/// map to f32 is monotone), found by a loop the compiler vectorizes.
fn include_row(r: &mut Range, t: VoxelType, row: &[u8]) {
    if t == VoxelType::U8 {
        if let (Some(&lo), Some(&hi)) = (row.iter().min(), row.iter().max()) {
            r.include(f32::from(lo));
            r.include(f32::from(hi));
        }
        return;
    }
    for v in row.chunks_exact(t.bytes()) {
        r.include(voxel_value(t, v));
    }
}

/// Block ranges of the payload of tile `t` from its record.
pub(crate) fn record_ranges(layout: &BrickLayout, t: [u32; 3], record: &[u8]) -> Vec<Range> {
    let bpt = layout.blocks_per_tile();
    let side = layout.record_side() as usize;
    let bpv = layout.voxel.bytes();
    let tb = layout.tile_box(t);
    let mut out = Vec::with_capacity((bpt as usize).pow(3));
    for bz in 0..bpt {
        for by in 0..bpt {
            for bx in 0..bpt {
                let lo = [bx, by, bz].map(|v| v * BLOCK);
                let mut r = Range::EMPTY;
                for z in lo[2]..(lo[2] + BLOCK).min(tb.size()[2]) {
                    for y in lo[1]..(lo[1] + BLOCK).min(tb.size()[1]) {
                        let row = ((z + APRON) as usize * side + (y + APRON) as usize) * side;
                        let x1 = (lo[0] + BLOCK).min(tb.size()[0]).max(lo[0]);
                        let a = (row + (lo[0] + APRON) as usize) * bpv;
                        let b = (row + (x1 + APRON) as usize) * bpv;
                        include_row(&mut r, layout.voxel, &record[a..b]);
                    }
                }
                out.push(r);
            }
        }
    }
    out
}

/// Cuts the records of the tiles marked in `wanted` (per tile index), in
/// tile order (z layer, then y, then x), from slices that `read_slice`
/// yields as little-endian bytes. Each slice is read at most once: it stays
/// in a window until no later tile layer's apron needs it. `read_slice(z,
/// spare)` may fill `spare`, a buffer of a slice the window let go (so
/// reading allocates, and faults in, no fresh memory per slice).
pub fn cut_layers<'a>(
    layout: &BrickLayout,
    wanted: &[bool],
    mut read_slice: impl FnMut(u32, Vec<u8>) -> Result<Cow<'a, [u8]>>,
    mut emit: impl FnMut(CutBrick<'_>) -> Result<()>,
) -> Result<()> {
    let n = layout.tiles();
    let p = layout.tile;
    let [nx, _, nz] = layout.dims;
    let bpv = layout.voxel.bytes();
    let mut window: BTreeMap<u32, Cow<'a, [u8]>> = BTreeMap::new();
    let mut spare: Vec<Vec<u8>> = Vec::new();
    let mut record = vec![0u8; layout.record_bytes()];
    for tz in 0..n[2] {
        let tiles: Vec<[u32; 3]> = (0..n[1])
            .flat_map(|ty| (0..n[0]).map(move |tx| [tx, ty, tz]))
            .filter(|&t| wanted[layout.tile_index(t)])
            .collect();
        let z0 = (tz * p).saturating_sub(APRON);
        let z1 = ((tz + 1) * p + APRON).min(nz);
        while let Some(e) = window.first_entry().filter(|e| *e.key() < z0) {
            if let Cow::Owned(buf) = e.remove() {
                spare.push(buf);
            }
        }
        if tiles.is_empty() {
            continue;
        }
        for z in z0..z1 {
            if let std::collections::btree_map::Entry::Vacant(e) = window.entry(z) {
                e.insert(read_slice(z, spare.pop().unwrap_or_default())?);
            }
        }
        for t in tiles {
            fill_record(layout, t, &mut record, |x0, x1, y, z, line| {
                let s = &window[&z];
                let at = (y as usize * nx as usize + x0 as usize) * bpv;
                line.copy_from_slice(&s[at..at + (x1 - x0) as usize * bpv]);
                Ok(())
            })?;
            let ranges = record_ranges(layout, t, &record);
            emit(CutBrick {
                tile: t,
                record: &record,
                ranges: &ranges,
            })?;
        }
    }
    Ok(())
}
