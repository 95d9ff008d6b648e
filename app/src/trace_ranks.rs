//! `mpirun -n N flexblock trace SCENE`: the CPU queue tracer across ranks
//! (docs/algorithms.md §15). The cells are dealt to the ranks in contiguous
//! runs; rank 0 broadcasts each frame's camera; each rank creates the eye
//! rays of every N-th pixel and runs its own cells' queues; rays entering
//! another rank's cell are sent to it in one batch per round, bit for bit;
//! the rounds end when the global created and finished counts agree.
//! Rank 0 sums the ranks' images (the single-process image, to the
//! rounding of that sum, with the same ray counts) and writes the EXR.

use crate::emit;
use crate::trace::TraceArgs;
use anyhow::{bail, Context, Result};
use flexblock_cluster::{broadcast, forward_rounds, gather, RoundOut, Transport};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::schedule::MaxWork;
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
        build_tree: false,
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
                "{:>5} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6} {:>12} {:>8} {:>7}",
                "frame",
                "eye",
                "shadow",
                "reflect",
                "refract",
                "rays",
                "rounds",
                "forwarded",
                "fetches",
                "s"
            ));
        }
    }
    for f in 0..args.frames {
        let start = Instant::now();
        let camera = world.camera(f, deg);
        let camera: Camera =
            serde_json::from_slice(&broadcast(t, 0, &serde_json::to_vec(&camera)?)?)
                .context("the camera from rank 0")?;
        let mut part = tracer.part(&camera, rank, n)?;
        let stats = forward_rounds(t, |incoming| {
            let mut rays = Vec::new();
            for (from, b) in incoming.iter().enumerate() {
                rays.extend(decode_rays(b, pixels).map_err(|e| {
                    flexblock_cluster::Error::Invalid(format!("rays from rank {from}: {e}"))
                })?);
            }
            let out = part
                .run(&tracer, &mut MaxWork, rays)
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
        let frame = part.finish(&tracer, &camera, &MaxWork);
        let report = RankFrame {
            created: counts(&frame.created),
            fetches: frame.fetches,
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
        write_frame(args, &out_dir, &name, f, image, &reports, n, start)?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn write_frame(
    args: &TraceArgs,
    out_dir: &std::path::Path,
    name: &str,
    f: u32,
    mut image: Image,
    reports: &[RankFrame],
    n: usize,
    start: Instant,
) -> Result<()> {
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
    let seconds = start.elapsed().as_secs_f64();
    let path = out_dir.join(format!("frame_{f:03}.exr"));
    let m = &mut image.metadata;
    m.set("scene", args.scene.display())
        .set("frame", f)
        .set("scheduler", "max-work per rank")
        .set("ranks", n)
        .set("rounds", rounds)
        .set("fetches", fetches)
        .set("rays", total);
    image.save(&path, [0.0; 3])?;
    if args.json {
        let v = serde_json::json!({
            "frame": f, "scene": name, "ranks": n,
            "rays": {"eye": rays[0], "shadow": rays[1], "reflection": rays[2], "refraction": rays[3]},
            "rays_total": total, "rounds": rounds, "bytes_forwarded": forwarded,
            "fetches_per_rank": reports.iter().map(|r| r.fetches).collect::<Vec<_>>(),
            "exchange_ms_per_rank": reports.iter().map(|r| r.exchange_ms).collect::<Vec<_>>(),
            "seconds": seconds, "image": path.display().to_string(),
        });
        emit(&v.to_string());
    } else {
        emit(&format!(
            "{f:>5} {:>8} {:>8} {:>8} {:>8} {total:>9} {rounds:>6} {:>8.0} KiB {fetches:>8} {seconds:>7.2}",
            rays[0],
            rays[1],
            rays[2],
            rays[3],
            forwarded as f64 / 1024.0
        ));
    }
    Ok(())
}
