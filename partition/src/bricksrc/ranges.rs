//! Value ranges per 8³ block, the metadata that decides emptiness (§12):
//! a block's or tile's *grown* range — the union over it and its
//! neighbouring blocks — covers every value a trilinear sample owned by it
//! can take, so a grown range that a transfer function maps to zero opacity
//! can be skipped exactly.

use super::{BrickLayout, BLOCK};
use crate::{Error, Result};

/// A closed value interval `[lo, hi]`; empty when `lo > hi`. A block with
/// missing data (NaN) has `hi = +∞`, so it is never taken as constant and
/// only skipped when everything above `lo` is transparent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub lo: f32,
    pub hi: f32,
}

impl Range {
    /// The empty range.
    pub const EMPTY: Range = Range {
        lo: f32::INFINITY,
        hi: f32::NEG_INFINITY,
    };
    /// The range {0} of tiles without data.
    pub const ZERO: Range = Range { lo: 0.0, hi: 0.0 };

    /// True when the range holds no value.
    pub fn is_empty(&self) -> bool {
        self.lo > self.hi
    }

    /// Smallest range holding both.
    pub fn union(self, o: Range) -> Range {
        Range {
            lo: self.lo.min(o.lo),
            hi: self.hi.max(o.hi),
        }
    }

    /// Adds one voxel value (NaN: missing data, see the type's note).
    pub fn include(&mut self, v: f32) {
        if v.is_nan() {
            self.hi = f32::INFINITY;
        } else {
            self.lo = self.lo.min(v);
            self.hi = self.hi.max(v);
        }
    }

    /// The single value of a constant range.
    pub fn constant(&self) -> Option<f32> {
        (self.lo == self.hi && self.lo.is_finite()).then_some(self.lo)
    }
}

/// Ranges of every block of the tiles that hold data; every other tile
/// holds only 0 (payload and apron).
#[derive(Clone, Debug, PartialEq)]
pub struct BlockRanges {
    layout: BrickLayout,
    /// Per tile: index of its first block in `blocks`, or `u32::MAX`.
    first: Vec<u32>,
    blocks: Vec<Range>,
    data: Vec<[u32; 3]>,
    /// Grown ranges, computed on first use (they do not depend on the
    /// frame, and a renderer asks for every bricked block's each frame).
    grown: Grown,
}

/// The grown-range cache: per block of a data tile (indexed as `blocks`)
/// and per tile. Not part of the ranges' identity.
#[derive(Clone, Debug, Default)]
struct Grown {
    blocks: std::sync::OnceLock<Vec<Range>>,
    tiles: std::sync::OnceLock<Vec<Range>>,
}

impl PartialEq for Grown {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

const NONE: u32 = u32::MAX;

impl BlockRanges {
    /// Ranges for `layout` with no data tile yet.
    pub fn new(layout: BrickLayout) -> Self {
        Self {
            first: vec![NONE; layout.tile_count()],
            layout,
            blocks: Vec::new(),
            data: Vec::new(),
            grown: Grown::default(),
        }
    }

    /// The layout the ranges describe.
    pub fn layout(&self) -> &BrickLayout {
        &self.layout
    }

    /// Records tile `t`'s block ranges (local blocks, x fastest).
    pub fn insert(&mut self, t: [u32; 3], ranges: &[Range]) -> Result<()> {
        let per = (self.layout.blocks_per_tile() as usize).pow(3);
        let i = self.layout.tile_index(t);
        if ranges.len() != per || self.first[i] != NONE {
            return Err(Error::Invalid(format!(
                "tile {t:?}: {} block ranges (expected {per}, once)",
                ranges.len()
            )));
        }
        self.first[i] = u32::try_from(self.blocks.len())
            .map_err(|_| Error::Invalid("too many blocks for the range table".into()))?;
        self.blocks.extend_from_slice(ranges);
        self.data.push(t);
        self.grown = Grown::default();
        Ok(())
    }

    /// True when tile `t` holds anything but 0.
    pub fn has_data(&self, t: [u32; 3]) -> bool {
        self.first[self.layout.tile_index(t)] != NONE
    }

    /// The tiles with data, in the order they were inserted.
    pub fn data_tiles(&self) -> &[[u32; 3]] {
        &self.data
    }

    /// Blocks per axis over the whole volume.
    pub fn block_grid(&self) -> [u32; 3] {
        self.layout.dims.map(|d| d.div_ceil(BLOCK))
    }

    /// Range of global block `b` (empty outside the volume).
    pub fn block(&self, b: [i64; 3]) -> Range {
        let g = self.block_grid();
        if (0..3).any(|a| b[a] < 0 || b[a] >= i64::from(g[a])) {
            return Range::EMPTY;
        }
        let bpt = self.layout.blocks_per_tile();
        let b = b.map(|v| v as u32);
        let t = b.map(|v| v / bpt);
        let f = self.first[self.layout.tile_index(t)];
        if f == NONE {
            return Range::ZERO;
        }
        let l = b.map(|v| v % bpt);
        let local = ((l[2] * bpt + l[1]) * bpt + l[0]) as usize;
        self.blocks[f as usize + local]
    }

    /// Union of the ranges of the global blocks `lo..=hi` grown by one
    /// block on every side.
    fn grown(&self, lo: [u32; 3], hi: [u32; 3]) -> Range {
        let mut r = Range::EMPTY;
        for z in i64::from(lo[2]) - 1..=i64::from(hi[2]) + 1 {
            for y in i64::from(lo[1]) - 1..=i64::from(hi[1]) + 1 {
                for x in i64::from(lo[0]) - 1..=i64::from(hi[0]) + 1 {
                    r = r.union(self.block([x, y, z]));
                }
            }
        }
        r
    }

    /// Grown range of global block `b`: every value a sample whose lower
    /// interpolation corner lies in `b` can take.
    pub fn grown_block(&self, b: [u32; 3]) -> Range {
        let bpt = self.layout.blocks_per_tile();
        let f = self.first[self.layout.tile_index(b.map(|v| v / bpt))];
        if f == NONE {
            return self.grown(b, b);
        }
        let cache = self.grown.blocks.get_or_init(|| {
            let mut all = Vec::with_capacity(self.blocks.len());
            for t in &self.data {
                for z in 0..bpt {
                    for y in 0..bpt {
                        for x in 0..bpt {
                            let l = [x, y, z];
                            let b = std::array::from_fn(|a| t[a] * bpt + l[a]);
                            all.push(self.grown(b, b));
                        }
                    }
                }
            }
            all
        });
        let l = b.map(|v| v % bpt);
        cache[f as usize + ((l[2] * bpt + l[1]) * bpt + l[0]) as usize]
    }

    /// Grown range of tile `t`: every value a sample owned by `t` can take.
    pub fn grown_tile(&self, t: [u32; 3]) -> Range {
        let cache = self.grown.tiles.get_or_init(|| {
            (0..self.layout.tile_count())
                .map(|i| {
                    let t = self.layout.tile_at(i);
                    let bpt = self.layout.blocks_per_tile();
                    let g = self.block_grid();
                    let lo = t.map(|v| v * bpt);
                    let hi: [u32; 3] = std::array::from_fn(|a| ((t[a] + 1) * bpt).min(g[a]) - 1);
                    self.grown(lo, hi)
                })
                .collect()
        });
        cache[self.layout.tile_index(t)]
    }

    /// Grown range of tile `t` computed now (as [`Self::grown_tile`]),
    /// without building the whole volume's cache: for a renderer that
    /// classifies only the tiles its rays meet.
    pub fn grown_tile_now(&self, t: [u32; 3]) -> Range {
        let bpt = self.layout.blocks_per_tile();
        let g = self.block_grid();
        let lo = t.map(|v| v * bpt);
        let hi: [u32; 3] = std::array::from_fn(|a| ((t[a] + 1) * bpt).min(g[a]) - 1);
        self.grown(lo, hi)
    }

    /// Grown range of global block `b` computed now (as
    /// [`Self::grown_block`]), without the cache.
    pub fn grown_block_now(&self, b: [u32; 3]) -> Range {
        self.grown(b, b)
    }

    /// Smallest and largest finite value in the volume.
    pub fn value_range(&self) -> Option<(f32, f32)> {
        let mut r = Range::EMPTY;
        // Blocks wholly outside the volume (past its last voxel in a
        // border tile) hold no voxels: their empty range adds nothing.
        // A block of missing data only (NaN: lo = hi = +∞) holds no finite
        // value either.
        for b in self
            .blocks
            .iter()
            .filter(|b| !b.is_empty() && b.lo.is_finite())
        {
            r = r.union(Range {
                lo: b.lo,
                hi: if b.hi.is_finite() { b.hi } else { b.lo },
            });
        }
        if self.data.len() < self.layout.tile_count() {
            r = r.union(Range::ZERO);
        }
        (!r.is_empty() && r.lo.is_finite() && r.hi.is_finite()).then_some((r.lo, r.hi))
    }

    /// The ranges of the data tiles in insertion order as bytes (min, max
    /// as little-endian f32 per block), the body of `ranges.bin`.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.blocks
            .iter()
            .flat_map(|r| r.lo.to_le_bytes().into_iter().chain(r.hi.to_le_bytes()))
            .collect()
    }

    /// Rebuilds ranges from [`BlockRanges::to_bytes`] for data tiles
    /// `tiles` (in the same order).
    pub fn from_bytes(layout: BrickLayout, tiles: &[[u32; 3]], bytes: &[u8]) -> Result<Self> {
        let per = (layout.blocks_per_tile() as usize).pow(3);
        if bytes.len() != tiles.len() * per * 8 {
            return Err(Error::Invalid(format!(
                "block ranges: {} bytes for {} tiles of {per} blocks (expected {})",
                bytes.len(),
                tiles.len(),
                tiles.len() * per * 8
            )));
        }
        let mut r = Self::new(layout);
        let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        for (i, &t) in tiles.iter().enumerate() {
            if (0..3).any(|a| t[a] >= layout.tiles()[a]) {
                return Err(Error::Invalid(format!(
                    "block ranges: tile {t:?} outside the grid {:?}",
                    layout.tiles()
                )));
            }
            let chunk = &bytes[i * per * 8..(i + 1) * per * 8];
            let ranges: Vec<Range> = chunk
                .chunks_exact(8)
                .map(|c| Range {
                    lo: f(&c[..4]),
                    hi: f(&c[4..]),
                })
                .collect();
            r.insert(t, &ranges)?;
        }
        Ok(r)
    }
}
