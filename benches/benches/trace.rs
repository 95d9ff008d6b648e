//! The queue tracer's fetch figures (docs/algorithms.md §10 targets) and speed.
//!
//! For the three asset scenes, 2×2×2 and 3×3×3 cells (capacity one cell:
//! 1/8 and 1/27 of the volume), with rays passing through cells where they
//! see nothing (the default) and queued in every cell they cross (the
//! original model), orbits of 30 frames at 3° and 12°: mean
//! fetches under max-work, under cell-tree scheduling (the previous frame's
//! tree planned: peeled, or beam-searched where shorter) and the bound, the
//! cell-tree size against the ray count, and rays per second. Then the cost
//! of building the cell-tree: frame 0 traced with and without it (median
//! of 7), and the direct recursive tracer's speed for comparison.
//! With rays passing through empty cells, each frame also gets the bounds
//! of docs/algorithms.md §14 (capacity one cell): the pairwise bound, the A*
//! optimum where found (within 2·10⁴ states, 10⁶ for trees of at most 150
//! nodes), the same-frame schedule, and the *headroom captured*
//! `(max-work − cell-tree) / (max-work − best bound)`; for 2×2×2 cells at
//! 3°, the optimum against the schedulers on the frames where it was found.
//! Then residency above one cell at 3°: capacities 1, 2 and 4 under
//! max-work, max-work preferring resident cells and the cell-tree
//! schedule, and each run's picks replayed under LRU and Belady:
//! `(LRU − Belady) / (LRU − compulsory)`.
//! `FLEXBLOCK_BENCH_QUICK=1`: 4 frames, 2×2×2 at 3° only.

use flexblock_benches::{median, out_dir};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::residency::Replay;
use flexblock_raytrace::schedule::{MaxWork, MaxWorkResident, Peeled, Scheduler};
use flexblock_raytrace::search::{beam_width, plan};
use flexblock_raytrace::tracer::orbit::{trace_orbit, FrameRow, OrbitOptions, Summary};
use flexblock_raytrace::tracer::{trace_recursive, QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use std::path::PathBuf;

/// (cells per axis, pass through empty cells, degrees per frame).
fn configs(quick: bool) -> Vec<(u32, bool, f32)> {
    let mut v = Vec::new();
    for n in [2u32, 3] {
        for pass in [true, false] {
            for deg in [3.0f32, 12.0] {
                if !(quick && (n == 3 || deg == 12.0)) {
                    v.push((n, pass, deg));
                }
            }
        }
    }
    v
}

fn main() {
    let quick = std::env::var_os("FLEXBLOCK_BENCH_QUICK").is_some();
    let frames = if quick { 4 } else { 30 };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut results = Vec::new();
    println!(
        "{:<13} {:>5} {:>4} {:>5} {:>9} {:>9} {:>7} {:>8} {:>9} {:>9} {:>7} {:>6} {:>6} {:>11} {:>5}",
        "scene",
        "cells",
        "deg",
        "pass",
        "max-work",
        "cell-tree",
        "bound",
        "ct vs mw",
        "ct/bound",
        "rays",
        "nodes",
        "Mray/s",
        "tree%",
        "split/compl",
        "left"
    );
    for scene in ["head-mirrors", "lake", "tunnel"] {
        let path = root.join(format!("assets/scenes/{scene}.toml"));
        let mut world = match World::load(&path) {
            Ok(w) => w,
            Err(e) => {
                println!("{scene}: skipped: {e} (scripts/fetch-data.sh fetches the MRI head)");
                continue;
            }
        };
        for (n, pass, deg) in configs(quick) {
            world.pass_empty_cells = pass;
            let grid = CellGrid::new(world.bounds, [n; 3]);
            let tracer = QueueTracer::new(&world, grid, TraceOptions::default());
            // The true optimum (A*), where the tree is small enough:
            // 2³ cells at 3°.
            let mut optimum: Vec<Option<u64>> = Vec::new();
            let exact = n == 2 && pass && deg == 3.0;
            let orbit = OrbitOptions {
                bounds: pass,
                ..Default::default()
            };
            // Small trees' optima come with the bounds (orbit::SMALL_TREE).
            let rows = trace_orbit(&tracer, frames, deg, orbit, |row, _| {
                if exact && row.frame > 0 {
                    optimum.push(row.bounds.as_ref().and_then(|b| b.optimum));
                }
                Ok(())
            })
            .expect("trace");
            let s = Summary::of(&rows);
            println!(
                "{:<13} {:>5} {:>4} {:>5} {:>9.1} {:>9.1} {:>7.1} {:>+7.1}% {:>9.3} {:>9.0} {:>7.0} {:>6.2} {:>5.1}% {:>11} {:>5.1}",
                scene,
                format!("{n}³"),
                deg,
                if pass { "yes" } else { "no" },
                s.mean_fetches_max_work,
                s.mean_fetches_cell_tree,
                s.mean_fetch_bound,
                -100.0 * s.mean_reduction,
                1.0 + s.mean_over_bound,
                s.mean_rays,
                s.mean_tree_nodes,
                s.rays_per_second / 1e6,
                100.0 * s.tree_time_share,
                format!("{:.1}/{:.1}", s.mean_split_peels, s.mean_completion_peels),
                s.mean_leftover_picks,
            );
            if let (Some(best), Some(pair)) = (s.mean_best_bound, s.mean_pairwise_bound) {
                let h = |x: Option<f64>| x.map_or("n/a".into(), |v| format!("{v:.2}"));
                println!(
                    "  §14: pairwise bound {pair:.1}, best bound {best:.1}, same-frame {:.1}; \
                     headroom captured {} (same-frame {}); on the own tree: plan {:.1}, \
                     peeling {:.1}, searched {:.0}% of frames, {:.3} s to plan",
                    s.mean_fetches_same_frame.unwrap_or(0.0),
                    h(s.headroom_captured),
                    h(s.headroom_same_frame),
                    s.mean_planned_fetches,
                    s.mean_peeled_fetches,
                    100.0 * s.searched_share,
                    s.mean_plan_seconds,
                );
            }
            if exact && optimum.iter().all(Option::is_none) {
                println!("  optimum (A*): no frame's tree small enough (≤ 150 nodes) to solve");
            } else if exact {
                let solved: Vec<(u64, &FrameRow)> = optimum
                    .iter()
                    .zip(rows.iter().filter(|r| r.frame > 0))
                    .filter_map(|(o, r)| o.map(|o| (o, r)))
                    .collect();
                let k = solved.len().max(1) as f64;
                let mean = |f: &dyn Fn(&(u64, &FrameRow)) -> u64| {
                    solved.iter().map(|x| f(x) as f64).sum::<f64>() / k
                };
                println!(
                    "  optimum (A*) solved for {} of {} frames: bound {:.1}, optimum {:.1}, \
                     cell-tree {:.1}, max-work {:.1} on those frames",
                    solved.len(),
                    optimum.len(),
                    mean(&|x| x.1.fetch_bound),
                    mean(&|x| x.0),
                    mean(&|x| x.1.fetches_cell_tree),
                    mean(&|x| x.1.fetches_max_work),
                );
            }
            results.push(serde_json::json!({
                "scene": scene, "cells": n, "deg_per_frame": deg, "pass_empty_cells": pass,
                "summary": s, "frames": rows, "optimum": optimum,
            }));
        }
    }
    let residency = residency_runs(&root, if quick { 2 } else { 10 }, quick);
    // Cell-tree building cost and the recursive tracer, frame 0, 2³ cells.
    let mut cost = Vec::new();
    for scene in ["head-mirrors", "lake", "tunnel"] {
        let Ok(world) = World::load(&root.join(format!("assets/scenes/{scene}.toml"))) else {
            continue;
        };
        let grid = CellGrid::new(world.bounds, [2; 3]);
        let cam = world.camera(0, 0.0);
        let time = |build_tree: bool| {
            let t = QueueTracer::new(
                &world,
                grid,
                TraceOptions {
                    build_tree,
                    ..Default::default()
                },
            );
            let mut v: Vec<f64> = (0..7)
                .map(|_| t.trace(&cam, &mut MaxWork).expect("trace").seconds)
                .collect();
            median(&mut v)
        };
        let (with, without) = (time(true), time(false));
        let rays = QueueTracer::new(&world, grid, TraceOptions::default())
            .trace(&cam, &mut MaxWork)
            .expect("trace")
            .created
            .total();
        let mut rec: Vec<f64> = (0..7)
            .map(|_| {
                trace_recursive(&world, &grid, &cam, false)
                    .expect("recursive")
                    .seconds
            })
            .collect();
        let rec = median(&mut rec);
        println!(
            "{scene}: frame 0 {rays} rays: queue tracer {:.3} s with cell-tree, {:.3} s without ({:+.1}%); \
             recursive tracer {:.3} s; {:.2} / {:.2} M rays/s",
            with,
            without,
            100.0 * (with / without - 1.0),
            rec,
            rays as f64 / with / 1e6,
            rays as f64 / rec / 1e6,
        );
        cost.push(serde_json::json!({
            "scene": scene, "rays": rays, "seconds_with_tree": with, "seconds_without_tree": without,
            "seconds_recursive": rec,
        }));
    }
    let out = out_dir().join("trace.json");
    let json = serde_json::json!({ "frames": frames, "runs": results, "tree_cost": cost,
        "residency": residency,
        "threads": rayon::current_num_threads() });
    std::fs::write(&out, serde_json::to_string_pretty(&json).expect("json")).expect("write");
    println!("wrote {}", out.display());
}

/// Residency above one cell (3° orbits, rays passing empty cells): mean
/// fetches per frame under three schedulers at capacities 1, 2 and 4, and
/// each run's picks replayed under LRU and Belady.
fn residency_runs(root: &std::path::Path, frames: u32, quick: bool) -> Vec<serde_json::Value> {
    println!(
        "\nresidency ({frames} frames at 3°): mean fetches; replay of the picks: LRU, Belady, compulsory, (LRU−Belady)/(LRU−compulsory)"
    );
    println!(
        "{:<13} {:>5} {:>3} {:<16} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "scene", "cells", "K", "scheduler", "fetches", "LRU", "Belady", "compuls", "gap"
    );
    let mut out = Vec::new();
    for scene in ["head-mirrors", "lake", "tunnel"] {
        let Ok(world) = World::load(&root.join(format!("assets/scenes/{scene}.toml"))) else {
            continue;
        };
        for n in [2u32, 3] {
            if quick && n == 3 {
                continue;
            }
            let grid = CellGrid::new(world.bounds, [n; 3]);
            for k in [1usize, 2, 4] {
                let tracer = QueueTracer::new(
                    &world,
                    grid,
                    TraceOptions {
                        capacity: k,
                        ..Default::default()
                    },
                );
                for name in ["max-work", "max-work-resident", "cell-tree"] {
                    let (mut f, mut lru, mut bel, mut comp) = (0u64, 0u64, 0u64, 0u64);
                    let mut schedule: Option<Vec<u32>> = None;
                    for frame in 1..=frames {
                        let cam = world.camera(frame, 3.0);
                        let prev = world.camera(frame - 1, 3.0);
                        let mut sched: Box<dyn Scheduler> = match name {
                            "max-work" => Box::new(MaxWork),
                            "max-work-resident" => Box::new(MaxWorkResident),
                            _ => {
                                let s = schedule.take().unwrap_or_else(|| {
                                    let t = tracer.trace(&prev, &mut MaxWork).expect("trace");
                                    plan(&t.tree, beam_width(&t.tree), k).schedule
                                });
                                Box::new(Peeled::new(s))
                            }
                        };
                        let fr = tracer.trace(&cam, sched.as_mut()).expect("trace");
                        if name == "cell-tree" {
                            schedule = Some(plan(&fr.tree, beam_width(&fr.tree), k).schedule);
                        }
                        let r = Replay::of(&fr.picks, k);
                        f += fr.fetches;
                        lru += r.lru;
                        bel += r.belady;
                        comp += r.compulsory;
                    }
                    let m = |x: u64| x as f64 / f64::from(frames);
                    let gap = (lru > comp).then(|| (lru - bel) as f64 / (lru - comp) as f64);
                    println!(
                        "{:<13} {:>5} {:>3} {:<16} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8}",
                        scene,
                        format!("{n}³"),
                        k,
                        name,
                        m(f),
                        m(lru),
                        m(bel),
                        m(comp),
                        gap.map_or("n/a".into(), |g| format!("{g:.2}")),
                    );
                    out.push(serde_json::json!({
                        "scene": scene, "cells": n, "capacity": k, "scheduler": name,
                        "mean_fetches": m(f), "mean_lru": m(lru), "mean_belady": m(bel),
                        "mean_compulsory": m(comp), "lru_gap": gap,
                    }));
                }
            }
        }
    }
    out
}
