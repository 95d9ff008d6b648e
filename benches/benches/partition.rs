//! Partitioner comparison (not a test). Writes `out/bench/partition.json`.
//!
//! - Uneven generated volume (256³ u8: a thin skeleton of rods plus three
//!   dense blobs — where grids leave nodes idle) and the real `ch2` MRI head,
//!   stores with 16³ bricks: for N = 8, 16, 32, 64 every method's max/mean
//!   data per node (bytes of flex-blocks; a node with no data counts as 0),
//!   max/mean non-empty voxels, and run time.
//! - kd-tree baseline (re-reads the store) vs slab-projected kd-tree at N =
//!   64 on a 512³ store: cold (the store's pages evicted with
//!   posix_fadvise DONTNEED before each run) and warm.
//! - Moving walls as G and w vary; brick grouping as its brick bound varies.

use flexblock_benches::out_dir;
use flexblock_partition::partitioners::{
    stats, CostModel, Grid, GroupedPartition, GroupingParams, KdTree, MovingWalls, PartitionInput,
    PartitionStats, Partitioner, SlabKd,
};
use flexblock_partition::prep::{prep, PrepParams, Segmentation};
use flexblock_partition::store::Store;
use flexblock_partition::{procedural, OwnedSlices, Volume};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn uneven(n: u32) -> Volume {
    let s = n as f32;
    procedural::from_fn_u8([n; 3], [1.0; 3], move |x, y, z| {
        let (u, v, w) = (x / s, y / s, z / s);
        let rod = |a: f32, b: f32| (a.abs() < 0.006) && (b.abs() < 0.006);
        let skeleton = rod(u - 0.1, v - 0.1)
            || rod(v - 0.9, w - 0.2)
            || rod(u - 0.5, w - 0.85)
            || rod(u - w, v - 0.5);
        let blob = |c: [f32; 3], r: f32| {
            (u - c[0]).powi(2) + (v - c[1]).powi(2) + (w - c[2]).powi(2) < r * r
        };
        if skeleton
            || blob([0.75, 0.25, 0.7], 0.12)
            || blob([0.3, 0.7, 0.3], 0.08)
            || blob([0.8, 0.8, 0.15], 0.05)
        {
            200.0
        } else {
            0.0
        }
    })
}

fn store_from(v: Volume, dir: &Path, name: &str) -> Store {
    let out = dir.join(name);
    if let Ok(s) = Store::open(&out) {
        return s;
    }
    let params = PrepParams {
        brick_size: 16,
        slab_min: 8,
        slab_max: 32,
        ..PrepParams::new(
            out.clone(),
            Segmentation::nonzero(v.clone()),
            dir.to_path_buf(),
        )
    };
    prep(&mut OwnedSlices(v), params, None, &mut |_| {}).expect("prep");
    Store::open(&out).expect("store")
}

fn evict(dir: &Path) {
    let _ = std::process::Command::new("python3")
        .arg("-c")
        .arg("import os,sys\nfor p in sys.argv[1:]:\n fd=os.open(p,os.O_RDONLY); os.fsync(fd); os.posix_fadvise(fd,0,0,os.POSIX_FADV_DONTNEED); os.close(fd)")
        .arg(dir.join("pieces.bin"))
        .arg(dir.join("sps.bin"))
        .status();
}

fn row(method: &str, nodes: usize, s: &PartitionStats, secs: f64) -> Value {
    let vmax = *s.voxels.iter().max().unwrap_or(&0) as f64;
    let vmean = s.voxels.iter().sum::<u64>() as f64 / nodes as f64;
    println!(
        "  {method:<13} N={nodes:<3} max/mean bytes {:6.3}  voxels {:6.3}  idle {:>3}  cells {:>3}  {:8.4} s",
        s.max_over_mean,
        vmax / vmean,
        s.voxels.iter().filter(|&&v| v == 0).count(),
        s.cells,
        secs
    );
    json!({"method": method, "nodes": nodes, "max_over_mean_bytes": s.max_over_mean, "max_over_mean_voxels": vmax / vmean,
           "idle": s.voxels.iter().filter(|&&v| v == 0).count(), "cells": s.cells, "seconds": secs})
}

fn compare(input: &PartitionInput<'_>, label: &str) -> Vec<Value> {
    println!("{label}");
    let mut rows = Vec::new();
    let cost = CostModel::default();
    let trees: Vec<Box<dyn Partitioner>> = vec![
        Box::new(Grid { three_d: false }),
        Box::new(KdTree),
        Box::new(SlabKd),
        Box::new(MovingWalls {
            stages: 16,
            spacing: 16,
            cost,
            one_cell_per_node: false,
            grain: flexblock_partition::partitioners::WallGrain::Tile,
            axes: None,
        }),
    ];
    for nodes in [8usize, 16, 32, 64] {
        for p in &trees {
            let t = Instant::now();
            let tree = p.partition(input, nodes).expect("partition");
            let secs = t.elapsed().as_secs_f64();
            let s = stats(&tree, input, nodes).expect("stats");
            rows.push(row(&p.name(), nodes, &s, secs));
        }
        let t = Instant::now();
        let g = GroupedPartition::build(
            input,
            &GroupingParams {
                nodes,
                max_per_cell: usize::MAX,
                cost,
            },
            24,
        )
        .expect("grouping");
        let secs = t.elapsed().as_secs_f64();
        rows.push(row(
            &format!("grouping/{}", g.factor),
            nodes,
            &g.stats(input, nodes),
            secs,
        ));
    }
    rows
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-partition");
    std::fs::create_dir_all(&dir).expect("dir");
    let mut report = json!({});
    let u = store_from(uneven(256), &dir, "uneven-256");
    report["uneven_256"] = json!(compare(
        &PartitionInput::from_store(&u).expect("input"),
        "uneven 256³ (rods + blobs), 16³ bricks"
    ));
    let ch2 = flexblock_partition::formats::open_source(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data-cache/ch2.nii.gz"),
        None,
    );
    if let Ok(mut src) = ch2 {
        let v = Volume::load(src.as_mut()).expect("ch2");
        let masked = procedural::from_fn_u8(v.dims, v.spacing, |x, y, z| {
            let i = ((z as u32 * v.dims[1] + y as u32) * v.dims[0] + x as u32) as usize;
            if v.data.scalar(i).unwrap_or(0.0) >= 60.0 {
                1.0
            } else {
                0.0
            }
        });
        let s = store_from(masked, &dir, "ch2-60");
        report["ch2"] = json!(compare(
            &PartitionInput::from_store(&s).expect("input"),
            "ch2 MRI head, values ≥ 60, 16³ bricks"
        ));
    } else {
        println!("ch2 not fetched: run scripts/fetch-data.sh for the real-volume table");
    }
    // kd baseline vs slab-kd, cold and warm, N = 64 on 512³.
    let big = store_from(uneven(512), &dir, "uneven-512");
    let input = PartitionInput::from_store(&big).expect("input");
    let mut ratio = Vec::new();
    for cold in [true, false] {
        if cold {
            evict(&dir.join("uneven-512"));
        }
        let t = Instant::now();
        let a = KdTree.partition(&input, 64).expect("kd");
        let kd = t.elapsed().as_secs_f64();
        if cold {
            evict(&dir.join("uneven-512"));
        }
        let t = Instant::now();
        let b = SlabKd.partition(&input, 64).expect("slab-kd");
        let sk = t.elapsed().as_secs_f64();
        let same = a.nodes.iter().zip(&b.nodes).filter(|(x, y)| x == y).count();
        println!("512³, N = 64, {}: kd {kd:.3} s, slab-kd {sk:.4} s, ratio {:.0}× ({same} of {} tree nodes equal)", if cold { "cold" } else { "warm" }, kd / sk, a.nodes.len());
        ratio.push(json!({"cold": cold, "kd_seconds": kd, "slab_kd_seconds": sk, "ratio": kd / sk, "equal_nodes": same, "nodes": a.nodes.len()}));
    }
    report["kd_vs_slab_kd_512_n64"] = json!(ratio);
    // Accuracy/time knobs.
    let ui = PartitionInput::from_store(&u).expect("input");
    let cost = CostModel::default();
    let mut knobs = Vec::new();
    println!("moving walls on uneven 256³, N = 8, as G and w vary");
    for g in [2usize, 4, 8, 16, 32] {
        for w in [16u32, 32, 64] {
            let t = Instant::now();
            let tree = MovingWalls {
                stages: g,
                spacing: w,
                cost,
                one_cell_per_node: false,
                grain: flexblock_partition::partitioners::WallGrain::Tile,
                axes: None,
            }
            .partition(&ui, 8)
            .expect("walls");
            let secs = t.elapsed().as_secs_f64();
            let s = stats(&tree, &ui, 8).expect("stats");
            println!(
                "  G={g:<3} w={w:<3} max/mean {:.3}  {secs:.4} s",
                s.max_over_mean
            );
            knobs.push(json!({"method": "moving-walls", "G": g, "w": w, "max_over_mean": s.max_over_mean, "seconds": secs}));
        }
    }
    println!("brick grouping on uneven 256³, N = 8, as the brick bound varies");
    for bound in [8usize, 12, 16, 20, 24, 26] {
        let t = Instant::now();
        let g = GroupedPartition::build(
            &ui,
            &GroupingParams {
                nodes: 8,
                max_per_cell: usize::MAX,
                cost,
            },
            bound,
        )
        .expect("grouping");
        let secs = t.elapsed().as_secs_f64();
        let s = g.stats(&ui, 8);
        println!(
            "  bound {bound:<3} factor {} ({} bricks)  max/mean {:.3}  {secs:.4} s",
            g.factor,
            g.tiles.len(),
            s.max_over_mean
        );
        knobs.push(json!({"method": "grouping", "bound": bound, "factor": g.factor, "bricks": g.tiles.len(), "max_over_mean": s.max_over_mean, "seconds": secs}));
    }
    report["knobs"] = json!(knobs);
    let path = out_dir().join("partition.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report).expect("json")).expect("write");
    println!("wrote {}", path.display());
}
