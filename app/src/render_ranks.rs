//! `mpirun -n N flexblock render --store STORE`: every rank is one render
//! node (docs/algorithms.md §15) with its own Vulkan device. Rank 0 partitions
//! the store for `N` nodes and broadcasts the partition, and each frame's
//! camera; each rank renders only its own runs of cells (reading only
//! their bricks from the shared store) and reads their images back; the
//! images are exchanged by `--exchange` (direct send, binary swap,
//! radix-k) into the frame on rank 0, which writes the EXR. Printed per
//! rank: bytes sent, exchange and blend time; per frame: the slowest rank.

use crate::render::{RenderArgs, Setup};
use anyhow::{bail, Context, Result};
use flexblock_cluster::{all_gather, Transport};
use flexblock_cluster::{broadcast, composite, gather, Composition, Exchange, ExchangeStats};
use flexblock_engine::nodes::Partition;
use flexblock_engine::{BrickOptions, Frame, Gradient, NodeRenderer, OwnImages};
use flexblock_partition::partitioners::{FlexBlockTree, GroupedPartition};
use flexblock_raytrace::Image;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// A partition on the wire (rank 0 to the others).
#[derive(Serialize, Deserialize)]
enum WirePartition {
    Tree(String),
    Grouping { json: String, side: u32 },
}

/// What one rank did in one frame (gathered on rank 0).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct RankReport {
    rank: usize,
    cells: usize,
    images: usize,
    passes: usize,
    uploaded: usize,
    bytes_uploaded: u64,
    samples: u64,
    gpu_ms: f64,
    /// Host time from the camera's arrival to its images on the host.
    render_ms: f64,
    read_back_ms: f64,
    /// Waiting for the slowest rank before the exchanges.
    wait_ms: f64,
    /// Validation-layer messages on this rank's device so far.
    validation_messages: usize,
    /// Per exchange, in `--exchange` order.
    exchanges: Vec<ExchangeStats>,
}

/// Runs `render` as rank `t.rank()` of `t.size()`.
pub fn run(args: &RenderArgs, t: &dyn Transport) -> Result<()> {
    let (rank, n) = (t.rank(), t.size());
    if let Some(k) = args.nodes.filter(|&k| k != n) {
        bail!(
            "--nodes {k}, but mpirun started {n} ranks (one render node per rank): run `mpirun -n {k}` or leave --nodes out"
        );
    }
    let mut methods: Vec<Exchange> = Vec::new();
    for &e in &args.exchange {
        if !methods.contains(&e.into()) {
            methods.push(e.into());
        }
    }
    let setup = crate::render::setup(args)?;
    let partition = agreed_partition(args, &setup, t)?;
    let made_by = match &partition {
        Partition::Tree(t) => t.made_by.clone(),
        Partition::Grouping { grouping, .. } => {
            format!("brick grouping (coarsening {})", grouping.factor)
        }
    };
    let mut nodes = renderer(&setup, partition, t)?;
    // Fault injection for the failure test: FLEXBLOCK_PANIC_RANK=R makes
    // rank R panic here, while the others wait in the first frame.
    if std::env::var("FLEXBLOCK_PANIC_RANK")
        .ok()
        .and_then(|v| v.parse().ok())
        == Some(rank)
    {
        panic!("FLEXBLOCK_PANIC_RANK={rank}: rank {rank} panics on purpose");
    }
    let device = &setup.device;
    let mut last = None;
    let result = (|| -> Result<()> {
        for i in 0..args.frames {
            let start = Instant::now();
            let mut frame = setup.frame(args, i);
            let camera = broadcast(t, 0, &serde_json::to_vec(&frame.camera)?)?;
            frame.camera = serde_json::from_slice(&camera).context("the camera from rank 0")?;
            let own = nodes.render_own(device, &frame)?;
            let render_ms = start.elapsed().as_secs_f64() * 1e3;
            let job = Composition {
                width: frame.width,
                height: frame.height,
                owners: own.owners.iter().map(|&o| o as usize).collect(),
            };
            let mut report = report_of(rank, &own, render_ms);
            // Every rank derived the frame's runs from the same partition
            // and camera; check that they agree before exchanging by them.
            // This also waits for the slowest rank, so that exchange times
            // are the exchange's and not a peer's rendering.
            let t0 = Instant::now();
            agree_on_runs(t, &own.owners)?;
            report.wait_ms = t0.elapsed().as_secs_f64() * 1e3;
            let mut frames = Vec::new();
            for &m in &methods {
                let (image, stats) = composite(t, &job, crate::ranks::pieces(&own)?, m)?;
                report.exchanges.push(stats);
                frames.extend(image.map(|p| (m, p)));
            }
            let frame_ms = start.elapsed().as_secs_f64() * 1e3;
            report.validation_messages = device.validation_messages().len();
            let all = gather(t, 0, &serde_json::to_vec(&report)?)?;
            let Some(all) = all else { continue };
            let reports = all
                .iter()
                .map(|b| serde_json::from_slice::<RankReport>(b))
                .collect::<Result<Vec<_>, _>>()
                .context("a rank's report")?;
            print_frame(args, i, &frame, &reports, &methods, frame_ms);
            last = Some((frame.camera, frames, reports, frame_ms, job.owners.len()));
        }
        Ok(())
    })();
    let written = result.and_then(|()| match &last {
        Some((camera, frames, reports, frame_ms, images)) => {
            let mut frame = setup.frame(args, args.frames - 1);
            frame.camera = *camera;
            let samples = reports.iter().map(|r| r.samples).sum();
            let gpu: f64 = reports.iter().map(|r| r.gpu_ms).sum();
            let mut written = Vec::new();
            for (m, piece) in frames {
                let image = Image {
                    width: frame.width,
                    height: frame.height,
                    pixels: piece.pixels.clone(),
                    metadata: Default::default(),
                };
                let mut rendered =
                    nodes.frame_image(device, &frame, image, samples, (*frame_ms, gpu), *images);
                rendered
                    .image
                    .metadata
                    .set("ranks", n)
                    .set("exchange", m.name())
                    .set("partition", &made_by)
                    .set("volume", setup.source.describe())
                    .set("level", args.level());
                let path = output_for(&setup.output, *m, methods.len() > 1);
                let png = rendered
                    .image
                    .save(&path, args.background.to_array())
                    .with_context(|| format!("writing {}", path.display()))?;
                written.push((path, png));
            }
            Ok(written)
        }
        None => Ok(Vec::new()),
    });
    let destroyed = nodes.destroy(device);
    let written = written?;
    destroyed?;
    let Some((_, _, reports, frame_ms, _)) = last else {
        return Ok(()); // not rank 0
    };
    let (width, height) = (args.size.0, args.size.1);
    if args.json {
        let summary = serde_json::json!({
            "ranks": n, "partition": made_by,
            "exchanges": methods.iter().map(|m| m.name()).collect::<Vec<_>>(),
            "output": written.iter().map(|w| &w.0).collect::<Vec<_>>(),
            "device": device.info().name,
            "validation_messages": reports.iter().map(|r| r.validation_messages).sum::<usize>(),
            "last_frame": {"frame_ms": frame_ms, "ranks": reports},
        });
        crate::emit(&serde_json::to_string(&summary)?);
        return Ok(());
    }
    print_table(&reports, &methods);
    for r in reports.iter().filter(|r| r.validation_messages > 0) {
        eprintln!(
            "warning: rank {} had {} validation message(s) (its stderr shows them)",
            r.rank, r.validation_messages
        );
    }
    for (exr, png) in &written {
        eprintln!(
            "wrote {} and {} ({}x{}, {n} ranks by {made_by}, on {})",
            exr.display(),
            png.display(),
            width,
            height,
            device.info().name
        );
    }
    Ok(())
}

/// Rank 0's full-resolution partition, on every rank, at `--lod`.
fn agreed_partition(args: &RenderArgs, setup: &Setup, t: &dyn Transport) -> Result<Partition> {
    let wire = if t.rank() == 0 {
        let tile = setup.source.layout().tile;
        let p = crate::render_nodes::full_partition(args, tile, Some(t.size()))?;
        let w = match &p {
            Partition::Tree(tree) => WirePartition::Tree(tree.to_json()?),
            Partition::Grouping { grouping, side } => WirePartition::Grouping {
                json: serde_json::to_string(grouping)?,
                side: *side,
            },
        };
        serde_json::to_vec(&w)?
    } else {
        Vec::new()
    };
    let got = broadcast(t, 0, &wire)?;
    let w: WirePartition = serde_json::from_slice(&got).context("the partition from rank 0")?;
    let name = "the partition from rank 0";
    let full = match w {
        WirePartition::Tree(json) => Partition::Tree(FlexBlockTree::from_json(&json, name)?),
        WirePartition::Grouping { json, side } => Partition::Grouping {
            grouping: GroupedPartition::from_json(&json, name)?,
            side,
        },
    };
    crate::render_nodes::at_level(args.level(), full)
}

/// Fails on every rank unless all ranks list the same node for every run
/// of the frame (ranks on different hardware could order cells on a tie
/// differently; exchanging by different orders would garble the frame).
fn agree_on_runs(t: &dyn Transport, owners: &[u32]) -> Result<()> {
    let mine: Vec<u8> = owners.iter().flat_map(|o| o.to_le_bytes()).collect();
    let all = all_gather(t, &mine)?;
    if let Some(r) = all.iter().position(|o| *o != all[0]) {
        let runs = |b: &[u8]| b.len() / 4;
        bail!(
            "ranks disagree on the frame's runs: rank 0 has {} runs, rank {r} has {} (or other owners); the partition and camera are the same, so the ranks order cells differently",
            runs(&all[0]),
            runs(&all[r])
        );
    }
    Ok(())
}

/// This rank's node renderer; every rank uses the same gradients (exact
/// when their pools disagree), or node images would not match.
fn renderer(setup: &Setup, partition: Partition, t: &dyn Transport) -> Result<NodeRenderer> {
    let make = |options: BrickOptions, p: Partition| {
        NodeRenderer::for_node(
            &setup.device,
            Arc::clone(&setup.source),
            setup.geometry,
            options,
            p,
            t.rank() as u32,
        )
        .with_context(|| format!("render node {} of {}", t.rank(), t.size()))
    };
    let nodes = make(setup.brick_options, partition.clone())?;
    let mine = nodes
        .node(t.rank())
        .map(|r| format!("{:?}", r.gradient()))
        .unwrap_or_default();
    let all = all_gather(t, mine.as_bytes())?;
    if all.iter().all(|g| g == mine.as_bytes()) {
        return Ok(nodes);
    }
    nodes.destroy(&setup.device)?;
    let exact = BrickOptions {
        gradient: Gradient::Exact,
        ..setup.brick_options
    };
    make(exact, partition)
}

fn report_of(rank: usize, own: &OwnImages, render_ms: f64) -> RankReport {
    let s = &own.stats;
    RankReport {
        rank,
        cells: s.cells,
        images: own.images.len(),
        passes: s.passes,
        uploaded: s.uploaded,
        bytes_uploaded: s.bytes_uploaded,
        samples: s.samples,
        gpu_ms: s.gpu_ms,
        render_ms,
        read_back_ms: own.read_back_ms,
        wait_ms: 0.0,
        validation_messages: 0,
        exchanges: Vec::new(),
    }
}

/// `out.exr`, or `out-swap.exr` when several exchanges write.
fn output_for(out: &std::path::Path, m: Exchange, suffix: bool) -> PathBuf {
    if !suffix {
        return out.to_path_buf();
    }
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{}-{}.exr", stem.unwrap_or_default(), m.name()))
}

fn print_frame(
    args: &RenderArgs,
    i: u32,
    frame: &Frame<'_>,
    reports: &[RankReport],
    methods: &[Exchange],
    frame_ms: f64,
) {
    let slowest = reports.iter().map(|r| r.render_ms).fold(0.0, f64::max);
    if args.json {
        let line = serde_json::json!({
            "frame": i, "camera": frame.camera.describe(), "frame_ms": frame_ms,
            "slowest_render_ms": slowest, "ranks": reports,
        });
        crate::emit(&line.to_string());
    } else if args.frames > 1 {
        let ex: Vec<String> = methods
            .iter()
            .enumerate()
            .map(|(k, m)| {
                let ms = reports
                    .iter()
                    .map(|r| r.exchanges[k].exchange_ms)
                    .fold(0.0, f64::max);
                let kib: u64 = reports.iter().map(|r| r.exchanges[k].bytes_sent).sum();
                format!("{} {ms:.2} ms / {:.0} KiB", m.name(), kib as f64 / 1024.0)
            })
            .collect();
        eprintln!(
            "frame {i:>3}: {frame_ms:>8.2} ms, slowest rank renders {slowest:>8.2} ms, exchange {}",
            ex.join(", ")
        );
    }
}

fn print_table(reports: &[RankReport], methods: &[Exchange]) {
    let mut head = format!(
        "{:>5} {:>6} {:>7} {:>7} {:>9} {:>9} {:>10} {:>9} {:>8}",
        "rank",
        "cells",
        "images",
        "passes",
        "uploaded",
        "GPU ms",
        "render ms",
        "readback",
        "wait ms"
    );
    for m in methods {
        head += &format!(
            " {:>12} {:>9} {:>9}",
            format!("{} KiB", m.name()),
            "ms",
            "blend ms"
        );
    }
    eprintln!("{head}");
    for r in reports {
        let mut line = format!(
            "{:>5} {:>6} {:>7} {:>7} {:>9} {:>9.2} {:>10.2} {:>9.2} {:>8.2}",
            r.rank,
            r.cells,
            r.images,
            r.passes,
            r.uploaded,
            r.gpu_ms,
            r.render_ms,
            r.read_back_ms,
            r.wait_ms
        );
        for x in &r.exchanges {
            line += &format!(
                " {:>12.1} {:>9.2} {:>9.2}",
                x.bytes_sent as f64 / 1024.0,
                x.exchange_ms,
                x.composite_ms
            );
        }
        eprintln!("{line}");
    }
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    eprintln!(
        "ranks on one machine share its {cores} cores (and here one CPU Vulkan device each); exchange ms is each rank's wall time, the frame's is the slowest"
    );
}
