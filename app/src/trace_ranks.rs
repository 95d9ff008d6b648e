//! `mpirun -n N flexblock trace SCENE`: the CPU queue tracer across ranks
//! (docs/algorithms.md §15). The cells are dealt to the ranks in contiguous
//! runs; rank 0 broadcasts each frame's camera; each rank creates the eye
//! rays of every N-th pixel and runs its own cells' queues; rays entering
//! another rank's cell are sent to it in one batch per round, bit for bit;
//! the rounds end when the global created and finished counts agree.
//! Rank 0 sums the ranks' images (the single-process image, to the
//! rounding of that sum, with the same ray counts) and writes the EXR.
//!
//! Each rank builds the cell-tree nodes of its own cells; rank 0 gathers
//! and merges them (the tree one process builds), replays the schedules
//! the ranks followed on it (`fetches_simulated_per_rank`, which the
//! measured fetches equal) and plans the next frame's schedules
//! ([`plan_ranks`]), broadcast with the next camera. Frame 0 is max-work.

use crate::emit;
use crate::trace::TraceArgs;
use anyhow::{bail, Context, Result};
use flexblock_cluster::{broadcast, forward_rounds, gather, RoundOut, Transport};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::celltree_ranks::{
    fetches_per_rank, merge, plan_ranks, replay_ranks, PartTree,
};
use flexblock_raytrace::schedule::PlanShare;
use flexblock_raytrace::tracer::{cell_owner, decode_rays, encode_rays, QueueTracer};
use flexblock_raytrace::tracer::{RayCounts, TraceOptions};
use flexblock_raytrace::{Camera, Image};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What one rank did in one frame (gathered on rank 0 with its pixels).
#[derive(Debug, Default, Serialize, Deserialize)]
struct RankFrame {
    created: [u64; 4],
    fetches: u64,
    leftover_picks: u32,
    cells_processed: u64,
    rounds: usize,
    bytes_sent: u64,
    exchange_ms: f64,
    seconds: f64,
}

fn counts(c: &RayCounts) -> [u64; 4] {
    [c.eye, c.shadow, c.reflection, c.refraction]
}

/// Runs `trace` as rank `t.rank()` of `t.size()`.
pub fn run(args: &TraceArgs, t: &dyn Transport) -> Result<()> {
    if args.verify || args.bounds || args.report.is_some() {
        bail!("--verify, --bounds and --report trace on one process: run them without mpirun");
    }
    let (rank, n) = (t.rank(), t.size());
    let (world, name, out_dir, deg) = crate::trace::load(args)?;
    let grid = CellGrid::new(world.bounds, args.cells);
    let options = TraceOptions {
        capacity: args.capacity,
        build_tree: true,
        audit: false,
    };
    let tracer = QueueTracer::new(&world, grid, options);
    let (w, h) = tracer.size;
    let pixels = w * h;
    if rank == 0 {
        let owned = |r: usize| {
            (0..grid.len() as u32)
                .filter(|&c| cell_owner(c, grid.len(), n) == r)
                .count()
        };
        eprintln!(
            "{}: {w}x{h} image, effects [{}], {}x{}x{} cells over {n} ranks ({} on rank 0), capacity {}, {deg}° per frame",
            args.scene.display(),
            world.effects.names().join(", "),
            args.cells[0],
            args.cells[1],
            args.cells[2],
            owned(0),
            options.capacity,
        );
        if !args.json {
            emit(&format!(
                "{:>5} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6} {:>12} {:>6} {:>8} {:>6} {:>7}  scheduler",
                "frame",
                "eye",
                "shadow",
                "reflect",
                "refract",
                "rays",
                "rounds",
                "forwarded",
                "nodes",
                "fetches",
                "",
                "s"
            ));
        }
    }
    // Rank 0's plan for the next frame (every rank gets it with the camera).
    let mut next = Planned::max_work(n);
    for f in 0..args.frames {
        let start = Instant::now();
        let camera = world.camera(f, deg);
        let (camera, planned): (Camera, Planned) =
            serde_json::from_slice(&broadcast(t, 0, &serde_json::to_vec(&(camera, &next))?)?)
                .context("the camera and schedules from rank 0")?;
        let mut scheduler = PlanShare::new(planned.schedules[rank].clone());
        let mut part = tracer.part(&camera, rank, n)?;
        let stats = forward_rounds(t, |incoming| {
            let mut rays = Vec::with_capacity(n);
            for (from, b) in incoming.iter().enumerate() {
                rays.push(decode_rays(b, pixels).map_err(|e| {
                    flexblock_cluster::Error::Invalid(format!("rays from rank {from}: {e}"))
                })?);
            }
            let out = part
                .run(&tracer, &mut scheduler, rays)
                .map_err(|e| flexblock_cluster::Error::Invalid(e.to_string()))?;
            let mut batches = vec![Vec::new(); n];
            for (c, r) in out {
                encode_rays(&[(c, r)], &mut batches[cell_owner(c, grid.len(), n)]);
            }
            let (created, finished) = part.counts();
            Ok(RoundOut {
                batches,
                created: created.total(),
                finished: finished.total(),
            })
        })?;
        let tree_bytes = part.tree().map(PartTree::encode).unwrap_or_default();
        let frame = part.finish(&tracer, &camera, &scheduler);
        let report = RankFrame {
            created: counts(&frame.created),
            fetches: frame.fetches,
            leftover_picks: frame.leftover_picks,
            cells_processed: frame.cells_processed,
            rounds: stats.rounds,
            bytes_sent: stats.bytes_sent,
            exchange_ms: stats.exchange_ms,
            seconds: start.elapsed().as_secs_f64(),
        };
        let mut bytes = serde_json::to_vec(&report)?;
        bytes.push(b'\n');
        for p in &frame.image.pixels {
            for c in p {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        let trees = gather(t, 0, &tree_bytes)?;
        let Some(all) = gather(t, 0, &bytes)? else {
            continue;
        };
        let mut image = frame.image;
        image.pixels.iter_mut().for_each(|p| *p = [0.0; 4]);
        let mut reports = Vec::new();
        for (r, b) in all.iter().enumerate() {
            let split = b
                .iter()
                .position(|&c| c == b'\n')
                .context("a rank's frame")?;
            let rep: RankFrame = serde_json::from_slice(&b[..split]).context("a rank's frame")?;
            let px = &b[split + 1..];
            if px.len() != pixels as usize * 16 {
                bail!(
                    "rank {r} sent {} bytes of pixels for {pixels} pixels",
                    px.len()
                );
            }
            for (p, q) in image.pixels.iter_mut().zip(px.chunks_exact(16)) {
                for c in 0..4 {
                    p[c] +=
                        f32::from_le_bytes([q[4 * c], q[4 * c + 1], q[4 * c + 2], q[4 * c + 3]]);
                }
            }
            reports.push(rep);
        }
        let parts = trees
            .context("the ranks' cell-tree parts")?
            .iter()
            .enumerate()
            .map(|(r, b)| PartTree::decode(r, b))
            .collect::<Result<Vec<_>, _>>()?;
        let plan_clock = Instant::now();
        let tree = merge(&parts)?;
        let owner = |c: u32| cell_owner(c, grid.len(), n);
        let replayed = replay_ranks(&tree, &planned.schedules, &owner);
        let schedule = ScheduleReport {
            scheduler: planned.kind.clone(),
            nodes: tree.len(),
            simulated: fetches_per_rank(&replayed, options.capacity),
            max_work: fetches_per_rank(
                &replay_ranks(&tree, &vec![Vec::new(); n], &owner),
                options.capacity,
            ),
            planned: planned.fetches.clone(),
        };
        let plan = plan_ranks(&tree, &owner, n, options.capacity);
        next = Planned {
            kind: format!("cell-tree ({})", plan.kind),
            schedules: plan.schedules,
            fetches: plan.fetches,
        };
        let plan_seconds = plan_clock.elapsed().as_secs_f64();
        let frame = RankImage {
            f,
            image,
            reports: &reports,
            schedule,
            plan_seconds,
        };
        write_frame(args, &out_dir, &name, frame, n, start)?;
    }
    Ok(())
}

/// Every rank's schedule for a frame, as rank 0 planned it.
#[derive(Debug, Serialize, Deserialize)]
struct Planned {
    /// `max-work` or `cell-tree (…)` with [`plan_ranks`]' choice.
    kind: String,
    schedules: Vec<Vec<u32>>,
    /// Each rank's fetches replaying them on the tree they came from.
    fetches: Vec<u64>,
}

impl Planned {
    fn max_work(ranks: usize) -> Self {
        Self {
            kind: "max-work".into(),
            schedules: vec![Vec::new(); ranks],
            fetches: Vec::new(),
        }
    }
}

/// What rank 0 reports of a frame's schedule.
struct ScheduleReport {
    scheduler: String,
    nodes: usize,
    /// The schedules followed, replayed on this frame's merged tree.
    simulated: Vec<u64>,
    /// Their replay on the tree they were planned from (empty on frame 0).
    planned: Vec<u64>,
    /// Max-work's replay on this frame's tree (what it would have fetched).
    max_work: Vec<u64>,
}

/// A frame gathered on rank 0.
struct RankImage<'a> {
    f: u32,
    image: Image,
    reports: &'a [RankFrame],
    schedule: ScheduleReport,
    plan_seconds: f64,
}

fn write_frame(
    args: &TraceArgs,
    out_dir: &std::path::Path,
    name: &str,
    frame: RankImage<'_>,
    n: usize,
    start: Instant,
) -> Result<()> {
    let RankImage {
        f,
        mut image,
        reports,
        schedule,
        plan_seconds,
    } = frame;
    let mut rays = [0u64; 4];
    for r in reports {
        for (sum, c) in rays.iter_mut().zip(r.created) {
            *sum += c;
        }
    }
    let total: u64 = rays.iter().sum();
    let rounds = reports.first().map_or(0, |r| r.rounds);
    let forwarded: u64 = reports.iter().map(|r| r.bytes_sent).sum();
    let fetches: u64 = reports.iter().map(|r| r.fetches).sum();
    let per_rank: Vec<u64> = reports.iter().map(|r| r.fetches).collect();
    let seconds = start.elapsed().as_secs_f64();
    let path = out_dir.join(format!("frame_{f:03}.exr"));
    let m = &mut image.metadata;
    m.set("scene", args.scene.display())
        .set("frame", f)
        .set("scheduler", format!("{} per rank", schedule.scheduler))
        .set("ranks", n)
        .set("rounds", rounds)
        .set("fetches", fetches)
        .set("cell_tree_nodes", schedule.nodes)
        .set("rays", total);
    image.save(&path, [0.0; 3])?;
    if args.json {
        let v = serde_json::json!({
            "frame": f, "scene": name, "ranks": n,
            "rays": {"eye": rays[0], "shadow": rays[1], "reflection": rays[2], "refraction": rays[3]},
            "rays_total": total, "rounds": rounds, "bytes_forwarded": forwarded,
            "scheduler": schedule.scheduler,
            "cell_tree_nodes": schedule.nodes,
            "fetches_per_rank": per_rank,
            "fetches_simulated_per_rank": schedule.simulated,
            "fetches_planned_per_rank": schedule.planned,
            "fetches_max_work_simulated_per_rank": schedule.max_work,
            "leftover_picks_per_rank": reports.iter().map(|r| r.leftover_picks).collect::<Vec<_>>(),
            "cells_processed_per_rank": reports.iter().map(|r| r.cells_processed).collect::<Vec<_>>(),
            "exchange_ms_per_rank": reports.iter().map(|r| r.exchange_ms).collect::<Vec<_>>(),
            "plan_seconds": plan_seconds,
            "seconds": seconds, "image": path.display().to_string(),
        });
        emit(&v.to_string());
    } else {
        let sim = if schedule.simulated == per_rank {
            "= sim".to_string()
        } else {
            format!("sim {:?}", schedule.simulated)
        };
        emit(&format!(
            "{f:>5} {:>8} {:>8} {:>8} {:>8} {total:>9} {rounds:>6} {:>8.0} KiB {:>6} {fetches:>8} {sim:>6} {seconds:>7.2}  {}",
            rays[0],
            rays[1],
            rays[2],
            rays[3],
            forwarded as f64 / 1024.0,
            schedule.nodes,
            schedule.scheduler,
        ));
    }
    Ok(())
}
