//! The moving-walls DP's knobs: stages `G` and candidate spacing `w`, for 8
//! render nodes on a store prepped from the demo volume — the frame time
//! the cost model predicts for the partition (the DP's objective, default
//! model) against the time the DP takes. Not an image error: the y axis is
//! the predicted frame time itself.

use super::{Point, Section, Sizes};
use anyhow::Result;
use flexblock_partition::partitioners::{CostModel, MovingWalls, PartitionInput, Partitioner};
use flexblock_partition::prep::{prep, PrepParams, Segmentation};
use flexblock_partition::store::Store;
use flexblock_partition::{procedural, OwnedSlices};
use std::path::Path;
use std::time::Instant;

const NODES: usize = 8;

/// Measures the section; the store is written under `out`.
pub fn run(sizes: &Sizes, out: &Path) -> Result<Section> {
    let (side, brick) = if sizes.quick { (64, 8u32) } else { (256, 16) };
    let dir = out.join(format!("demo-{side}.store"));
    if Store::open(&dir).is_err() {
        let v = procedural::demo(side);
        let params = PrepParams {
            brick_size: brick,
            ..PrepParams::new(
                dir.clone(),
                Segmentation::nonzero(v.clone()),
                out.to_path_buf(),
            )
        };
        prep(&mut OwnedSlices(v), params, None, &mut |_| {})?;
    }
    let store = Store::open(&dir)?;
    let input = PartitionInput::from_store(&store)?;
    let cost = CostModel::default();
    let default_stages = 8;
    let mut runs = Vec::new();
    for stages in [1usize, 2, 4, 8, 16] {
        for mult in [1u32, 2, 4] {
            let walls = MovingWalls {
                stages,
                spacing: brick * mult,
                cost,
                one_cell_per_node: false,
                grain: flexblock_partition::partitioners::WallGrain::Tile,
                axes: None,
            };
            let mut secs = Vec::new();
            let mut tree = None;
            for _ in 0..sizes.frames.max(1) {
                let t0 = Instant::now();
                tree = Some(walls.partition(&input, NODES)?);
                secs.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            secs.sort_by(f64::total_cmp);
            let tree = tree.expect("a tree");
            let work = input.node_work(&tree, NODES);
            let total: u64 = input.work.iter().sum();
            let largest = work.iter().copied().max().unwrap_or(0);
            let predicted = cost.cost(total as usize, tree.cells.len(), largest as usize) * 1e3;
            runs.push((
                stages,
                mult,
                secs[secs.len() / 2],
                predicted,
                tree.cells.len(),
            ));
        }
    }
    let points = runs
        .iter()
        .map(|&(stages, mult, ms, predicted, cells)| Point {
            knob: format!("stages {stages}"),
            value: format!("w = {}", brick * mult),
            time: ms,
            error: predicted,
            default: stages == default_stages && mult == 1,
            pareto: false,
            extra: serde_json::json!({ "cells": cells }),
        })
        .collect();
    Ok(Section {
        name: "dp".into(),
        title: format!("Moving walls DP: predicted frame time vs DP time ({NODES} nodes, demo {side}³)"),
        time_desc: "DP ms (median)".into(),
        error_desc: "predicted frame ms (cost model)".into(),
        reference: "none: the y axis is the frame time the default cost model predicts (R = 1 ms per brick, L = 0.2 ms per local composite, X = 0.5 ms per network image)".into(),
        meaning: "More stages and finer spacing widen the DP's cut family: a better predicted \
                  frame for more DP time; the x-spacing is rounded to whole bricks. Predicted, \
                  not measured: `flexblock partition --calibrate` fits the model to this device."
            .into(),
        points,
    })
}
