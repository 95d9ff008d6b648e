//! Work at the grain of the 8³ blocks (docs/algorithms.md §7): what a cell
//! costs when its faces cut through base-brick tiles. A node samples only
//! inside its cells (its regions test every sample against their faces),
//! so a wall through a tile splits the tile's samples between two nodes;
//! tile-grain work counts the whole tile on both sides, and a wall cannot
//! balance finer than a tile. Each base brick's work is spread over its
//! blocks by weights (1 for a block a ray can see under the transfer
//! function, 0 for one it cannot; evenly over the brick's blocks when none
//! is visible), so a whole tile still sums to its brick's work.

use super::PartitionInput;
use crate::bricksrc::BLOCK;
use crate::{Box3, Error, Result};

/// How finely moving walls may cut and work is counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WallGrain {
    /// Whole base-brick tiles (a tile is never split).
    Tile,
    /// 8³ blocks: walls may cut inside a tile.
    #[default]
    Block,
}

impl WallGrain {
    /// The name `--wall-grain` takes.
    pub fn name(self) -> &'static str {
        match self {
            WallGrain::Tile => "tile",
            WallGrain::Block => "block",
        }
    }
}

/// Work per 8³ block of the volume, x fastest, in units of `1 / scale`
/// of the bricks' work (so a brick of work 1 still spreads over its
/// blocks).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FineWork {
    /// Blocks per axis (`dims / 8`, rounded up).
    pub grid: [u32; 3],
    pub work: Vec<u64>,
    /// Blocks per tile: block work sums to `scale ×` the brick work.
    pub scale: u64,
}

impl FineWork {
    /// Work of block `b`.
    pub fn at(&self, b: [u32; 3]) -> u64 {
        let g = self.grid;
        self.work[((b[2] * g[1] + b[1]) * g[0] + b[0]) as usize]
    }

    /// Work (in block units, `scale ×` brick work) of the blocks `cell`
    /// (voxels) meets: a block cut by a face counts whole.
    pub fn of(&self, cell: &Box3) -> u64 {
        let lo = cell.lo.map(|v| v / BLOCK);
        let hi: [u32; 3] = std::array::from_fn(|a| cell.hi[a].div_ceil(BLOCK).min(self.grid[a]));
        let mut sum = 0;
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                for x in lo[0]..hi[0] {
                    sum += self.at([x, y, z]);
                }
            }
        }
        sum
    }
}

impl PartitionInput<'_> {
    /// The same input with its brick work spread over the 8³ blocks by
    /// `weights` (one per block of a `grid`-sized block grid, x fastest):
    /// each brick's work, times the blocks per tile, goes to the blocks
    /// of its tile in proportion to their weights (evenly when they are
    /// all 0), the remainder of the integer division to the first, so
    /// every tile keeps its sum (times the scale).
    pub fn with_block_weights(mut self, grid: [u32; 3], weights: &[u64]) -> Result<Self> {
        let expect: [u32; 3] = std::array::from_fn(|a| self.dims[a].div_ceil(BLOCK));
        if grid != expect
            || weights.len() as u64 != grid.iter().map(|&g| u64::from(g)).product::<u64>()
        {
            return Err(Error::Invalid(format!(
                "block weights for a {grid:?} grid ({} values); the volume's is {expect:?}",
                weights.len()
            )));
        }
        let tile = self.store.manifest.brick_size;
        if !tile.is_multiple_of(BLOCK) {
            return Err(Error::Invalid(format!(
                "the store's brick size {tile} is not a multiple of {BLOCK}: its tiles cannot be cut into 8³ blocks"
            )));
        }
        let per = tile / BLOCK;
        let scale = u64::from(per).pow(3);
        let index = |b: [u32; 3]| ((b[2] * grid[1] + b[1]) * grid[0] + b[0]) as usize;
        let mut work = vec![0u64; weights.len()];
        for (b, &w) in self.bricks.iter().zip(&self.work) {
            let w = w * scale;
            let mut blocks = Vec::new();
            for z in b.tile[2] * per..((b.tile[2] + 1) * per).min(grid[2]) {
                for y in b.tile[1] * per..((b.tile[1] + 1) * per).min(grid[1]) {
                    for x in b.tile[0] * per..((b.tile[0] + 1) * per).min(grid[0]) {
                        blocks.push(index([x, y, z]));
                    }
                }
            }
            if blocks.is_empty() {
                continue;
            }
            let total: u64 = blocks.iter().map(|&i| weights[i]).sum();
            let share = |i: usize| if total == 0 { 1 } else { weights[i] };
            let denom = if total == 0 {
                blocks.len() as u64
            } else {
                total
            };
            let mut given = 0;
            for &i in &blocks {
                let v = (u128::from(w) * u128::from(share(i)) / u128::from(denom)) as u64;
                work[i] += v;
                given += v;
            }
            let first = blocks
                .iter()
                .copied()
                .find(|&i| share(i) > 0)
                .unwrap_or(blocks[0]);
            work[first] += w - given;
        }
        self.fine = Some(FineWork { grid, work, scale });
        Ok(self)
    }
}
