//! `flexblock partition`: partition a store for N render nodes with one or
//! more methods, write the partitions, and print a comparison table.

use anyhow::{bail, Context, Result};
use clap::Args;
use flexblock_partition::partitioners::MovingWalls;
use flexblock_partition::partitioners::{
    stats, Composite, CostModel, FlexBlockTree, Grid, GroupedPartition, GroupingParams, KdTree,
    PartitionInput, PartitionStats, Partitioner, SlabKd,
};
use flexblock_partition::store::Store;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `flexblock partition`.
#[derive(Args, Debug)]
pub struct PartitionArgs {
    /// Store directory written by `flexblock prep`.
    #[arg(long, value_name = "DIR")]
    pub store: PathBuf,

    /// Render nodes.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub nodes: usize,

    /// Methods, comma-separated: grid, grid-3d, kd (baseline, re-reads the
    /// store; N a power of two), slab-kd, grouping (brick-grouping DP,
    /// orthographic views), moving-walls (DP over z-stages and x-walls), or all.
    #[arg(
        long,
        value_name = "METHODS",
        default_value = "all",
        value_delimiter = ','
    )]
    pub method: Vec<String>,

    /// Where partition files go (default: STORE/partitions): METHOD-N.json.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,

    /// Brick grouping: base bricks are coarsened by the smallest integer
    /// factor that leaves at most this many (the DP is exact and exponential).
    #[arg(long, value_name = "B", default_value_t = 20)]
    pub max_bricks: usize,

    /// Brick grouping: most bricks per cell (default: no limit).
    #[arg(long, value_name = "M")]
    pub max_per_cell: Option<usize>,

    /// Moving walls: stages G (groups of consecutive slabs; z-cuts between them).
    #[arg(long, value_name = "G", default_value_t = 8)]
    pub stages: usize,

    /// Moving walls: x-cut candidate spacing w in voxels (default: the brick size).
    #[arg(long, value_name = "VOXELS")]
    pub spacing: Option<u32>,

    /// Cost model: render time per brick R, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.001)]
    pub render: f64,
    /// Cost model: local composite time L, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.0002)]
    pub composite: f64,
    /// Cost model: network time per inter-node image X, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.0005)]
    pub network: f64,
    /// Cost model: take the max, not the sum, of local composite times.
    #[arg(long)]
    pub composite_max: bool,
    /// Cost model: bricks a node can hold.
    #[arg(long, value_name = "BRICKS")]
    pub capacity: Option<usize>,

    /// Print the table as a JSON array on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `flexblock partition`.
pub fn run(args: &PartitionArgs) -> Result<()> {
    let store = Store::open(&args.store)?;
    let input = PartitionInput::from_store(&store)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.store.join("partitions"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut methods: Vec<String> = args
        .method
        .iter()
        .map(|m| m.trim().to_ascii_lowercase())
        .collect();
    if methods.iter().any(|m| m == "all") {
        methods = [
            "grid",
            "grid-3d",
            "kd",
            "slab-kd",
            "grouping",
            "moving-walls",
        ]
        .map(String::from)
        .to_vec();
    }
    let cost = CostModel {
        render: args.render,
        composite: args.composite,
        network: args.network,
        combine: if args.composite_max {
            Composite::Max
        } else {
            Composite::Sum
        },
        capacity: args.capacity.unwrap_or(usize::MAX),
    };
    let mut rows = Vec::new();
    for m in &methods {
        let t0 = Instant::now();
        let (s, file, extra): (PartitionStats, PathBuf, serde_json::Value) = match m.as_str() {
            "grouping" => {
                let params = GroupingParams {
                    nodes: args.nodes,
                    max_per_cell: args.max_per_cell.unwrap_or(usize::MAX),
                    cost,
                };
                let g = GroupedPartition::build(&input, &params, args.max_bricks)?;
                let secs = t0.elapsed().as_secs_f64();
                let file = out.join(format!("grouping-{}.json", args.nodes));
                write_atomic(&file, &serde_json::to_string_pretty(&g)?)?;
                let back = GroupedPartition::from_json(
                    &std::fs::read_to_string(&file)?,
                    &file.display().to_string(),
                )?;
                if back != g {
                    bail!("{}: does not load back identically", file.display());
                }
                (
                    g.stats(&input, args.nodes),
                    file,
                    serde_json::json!({"seconds": secs, "coarsening": g.factor, "bricks": g.tiles.len()}),
                )
            }
            name => {
                let walls = MovingWalls {
                    stages: args.stages,
                    spacing: args.spacing.unwrap_or(store.manifest.brick_size),
                    cost,
                };
                let p: Box<dyn Partitioner> = match name {
                    "moving-walls" => Box::new(walls),
                    "grid" => Box::new(Grid { three_d: false }),
                    "grid-3d" => Box::new(Grid { three_d: true }),
                    "kd" => Box::new(KdTree),
                    "slab-kd" => Box::new(SlabKd),
                    other => bail!(
                        "unknown --method `{other}` (grid, grid-3d, kd, slab-kd, grouping, all)"
                    ),
                };
                if name == "kd" && !args.nodes.is_power_of_two() {
                    eprintln!(
                        "kd: skipped, {} is not a power of two (use slab-kd)",
                        args.nodes
                    );
                    continue;
                }
                let tree = p.partition(&input, args.nodes)?;
                let secs = t0.elapsed().as_secs_f64();
                let file = out.join(format!("{name}-{}.json", args.nodes));
                write_atomic(&file, &tree.to_json()?)?;
                let back = FlexBlockTree::from_json(
                    &std::fs::read_to_string(&file)?,
                    &file.display().to_string(),
                )?;
                if back != tree {
                    bail!("{}: does not load back identically", file.display());
                }
                (
                    stats(&tree, &input, args.nodes)?,
                    file,
                    serde_json::json!({"seconds": secs}),
                )
            }
        };
        let mut row = serde_json::json!({
            "method": m, "nodes": args.nodes, "max_bytes": s.max_bytes, "mean_bytes": s.mean_bytes,
            "max_over_mean": s.max_over_mean, "cells": s.cells, "images_per_frame": s.images_per_frame,
            "max_voxels": s.voxels.iter().max(), "idle_nodes": s.voxels.iter().filter(|&&v| v == 0).count(),
            "file": file,
        });
        if let (Some(r), Some(e)) = (row.as_object_mut(), extra.as_object()) {
            r.extend(e.clone());
        }
        rows.push(row);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    eprintln!(
        "{:<9} {:>5} {:>6} {:>14} {:>14} {:>9} {:>7} {:>6} {:>9}",
        "method",
        "nodes",
        "cells",
        "max bytes",
        "mean bytes",
        "max/mean",
        "images",
        "idle",
        "seconds"
    );
    for r in &rows {
        eprintln!(
            "{:<9} {:>5} {:>6} {:>14} {:>14.0} {:>9.3} {:>7} {:>6} {:>9.4}",
            r["method"].as_str().unwrap_or(""),
            r["nodes"].as_u64().unwrap_or(0),
            r["cells"].as_u64().unwrap_or(0),
            r["max_bytes"].as_u64().unwrap_or(0),
            r["mean_bytes"].as_f64().unwrap_or(0.0),
            r["max_over_mean"].as_f64().unwrap_or(0.0),
            r["images_per_frame"].as_u64().unwrap_or(0),
            r["idle_nodes"].as_u64().unwrap_or(0),
            r["seconds"].as_f64().unwrap_or(0.0)
        );
    }
    eprintln!("partitions in {}", out.display());
    Ok(())
}

fn write_atomic(path: &std::path::Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}
