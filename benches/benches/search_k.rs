//! What the residency-aware schedule search (`raytrace::search_lru`)
//! captures over the planner before it (the peeled schedule or the beam
//! searched at one resident cell, whichever replays in fewer fetches at K):
//! for the three asset scenes at 2³ and 3³ cells, 6 frames of a 3° orbit,
//! each frame's cell-tree planned both ways at K = 2 and 4 and replayed on
//! that tree (the fetches the tracer makes following it), with the
//! compulsory fetches (distinct cells) as the floor:
//! `captured = (before − after) / (before − compulsory)`.
//! Writes `out/bench/search_k.json`. `FLEXBLOCK_BENCH_QUICK=1`: lake only.

use flexblock_benches::out_dir;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::search::{beam_schedule, beam_width, plan, replay};
use flexblock_raytrace::tracer::{QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use std::path::PathBuf;

fn main() {
    let quick = std::env::var("FLEXBLOCK_BENCH_QUICK").is_ok_and(|v| v == "1");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let scenes: &[&str] = if quick {
        &["lake"]
    } else {
        &["lake", "tunnel", "head-mirrors"]
    };
    let mut rows = Vec::new();
    println!(
        "{:<13} {:>5} {:>2} {:>8} {:>8} {:>10} {:>9} {:>8}",
        "scene", "cells", "K", "before", "after", "compulsory", "captured", "plan s"
    );
    for name in scenes {
        let world = World::load(&root.join(format!("assets/scenes/{name}.toml"))).expect("scene");
        for n in [2u32, 3] {
            let grid = CellGrid::new(world.bounds, [n; 3]);
            let tracer = QueueTracer::new(&world, grid, TraceOptions::default());
            for k in [2usize, 4] {
                let (mut before, mut after, mut floor, mut secs) = (0u64, 0u64, 0u64, 0f64);
                for f in 0..6 {
                    let frame = tracer
                        .trace(&world.camera(f, 3.0), &mut MaxWork)
                        .expect("trace");
                    let t = &frame.tree;
                    let peeled = replay(t, &t.peel().schedule).fetches(k);
                    let beam1 = replay(t, &beam_schedule(t, beam_width(t))).fetches(k);
                    let start = std::time::Instant::now();
                    let p = plan(t, beam_width(t), k);
                    secs += start.elapsed().as_secs_f64();
                    let picks = replay(t, &p.schedule).picks;
                    let distinct = picks.iter().collect::<std::collections::HashSet<_>>().len();
                    before += peeled.min(beam1);
                    after += p.fetches;
                    floor += distinct as u64;
                }
                let captured = if before > floor {
                    (before - after) as f64 / (before - floor) as f64
                } else {
                    0.0
                };
                println!(
                    "{name:<13} {:>5} {k:>2} {before:>8} {after:>8} {floor:>10} {:>8.1}% {:>8.3}",
                    format!("{n}³"),
                    100.0 * captured,
                    secs / 6.0
                );
                rows.push(serde_json::json!({
                    "scene": name, "cells": n, "capacity": k, "frames": 6,
                    "fetches_before": before, "fetches_after": after,
                    "compulsory": floor, "captured": captured, "plan_seconds_per_frame": secs / 6.0,
                }));
            }
        }
    }
    let path = out_dir().join("search_k.json");
    std::fs::write(&path, serde_json::to_string_pretty(&rows).expect("json")).expect("write");
    println!("wrote {}", path.display());
}
