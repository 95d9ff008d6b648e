//! Work per base brick for the measured cost model (docs/algorithms.md §13):
//! the three predictors of render time a profile is fitted with. Samples
//! under the transfer function come from the brick metadata (the block
//! ranges), classified as the renderer classifies them, so a transparent
//! brick costs little — the transfer-function-driven load the original
//! named as future work.

use crate::bricks::schedule::{Classifier, TfTable};
use flexblock_partition::partitioners::Predictor;
use flexblock_partition::{BaseBrick, BrickSource};
use flexblock_raytrace::TransferFunction;

/// Work of each base brick (`bricks`, tiles of the source's layout) under
/// `predictor`; at least 1 each (every brick with data costs a visit).
/// `exponent` is the opacity correction `step / step_ref`.
pub fn brick_work(
    source: &dyn BrickSource,
    bricks: &[BaseBrick],
    predictor: Predictor,
    tf: &TransferFunction,
    exponent: f32,
) -> Vec<u64> {
    let ranges = source.ranges();
    let layout = *source.layout();
    let table = TfTable::new(tf, 4096, exponent);
    let classifier = Classifier::Table(&table);
    let g = ranges.block_grid();
    let bpt = layout.blocks_per_tile();
    bricks
        .iter()
        .map(|b| {
            let w = match predictor {
                Predictor::Tiles => 1,
                Predictor::Voxels => b.count,
                Predictor::Samples => {
                    let t = b.tile;
                    let mut visible = 0u64;
                    for z in t[2] * bpt..((t[2] + 1) * bpt).min(g[2]) {
                        for y in t[1] * bpt..((t[1] + 1) * bpt).min(g[1]) {
                            for x in t[0] * bpt..((t[0] + 1) * bpt).min(g[0]) {
                                if !classifier.transparent(ranges.grown_block([x, y, z])) {
                                    visible += 512;
                                }
                            }
                        }
                    }
                    visible
                }
            };
            w.max(1)
        })
        .collect()
}

/// One weight per 8³ block of the source's block grid (x fastest): 1 where
/// a ray can see something under `tf` (the block's grown value range is
/// not transparent), 0 elsewhere — how [`brick_work`] is spread over a
/// tile's blocks for walls that cut inside tiles
/// (`PartitionInput::with_block_weights`). Returns the grid and weights.
pub fn block_weights(
    source: &dyn BrickSource,
    tf: &TransferFunction,
    exponent: f32,
) -> ([u32; 3], Vec<u64>) {
    let ranges = source.ranges();
    let table = TfTable::new(tf, 4096, exponent);
    let classifier = Classifier::Table(&table);
    let g = ranges.block_grid();
    let mut out = Vec::with_capacity((g[0] * g[1] * g[2]) as usize);
    for z in 0..g[2] {
        for y in 0..g[1] {
            for x in 0..g[0] {
                out.push(u64::from(
                    !classifier.transparent(ranges.grown_block([x, y, z])),
                ));
            }
        }
    }
    (g, out)
}
