//! Brick-grouping DP scaling (not a test): run time against the number of
//! bricks `B`, for bricks filling a 4×4×4 tile grid in scan order (a dense,
//! well-connected case), N = 8 nodes, at most ⌈B/4⌉ + 2 bricks per cell,
//! the original's cost parameters. Stops once a run exceeds 10 s. Writes
//! `out/bench/grouping.json`.

use flexblock_benches::out_dir;
use flexblock_partition::partitioners::{group_bricks, BrickGraph, CostModel, GroupingParams};
use serde_json::json;
use std::time::Instant;

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let mut rows = Vec::new();
    for b in (4..=64usize).step_by(2) {
        let tiles: Vec<[u32; 3]> = (0..b as u32).map(|i| [i % 4, i / 4 % 4, i / 16]).collect();
        let g = BrickGraph::new(&tiles, [true, true, true]).expect("graph");
        let p = GroupingParams {
            nodes: 8,
            max_per_cell: b.div_ceil(4) + 2,
            cost: CostModel::default(),
        };
        let t = Instant::now();
        let r = group_bricks(&g, &p).expect("group");
        let s = t.elapsed().as_secs_f64();
        println!(
            "B = {b:2}: {s:9.4} s  cells {}  largest {}  cost {:.4}",
            r.cells.len(),
            r.largest,
            r.cost
        );
        rows.push(json!({"bricks": b, "seconds": s, "cells": r.cells.len(), "largest": r.largest, "cost": r.cost}));
        if s > 10.0 {
            break;
        }
    }
    let path = out_dir().join("grouping.json");
    std::fs::write(&path, serde_json::to_string_pretty(&rows).expect("json")).expect("write");
    println!("wrote {}", path.display());
}
