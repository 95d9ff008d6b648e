//! `flexblock render --lod auto`: each sample at the pyramid level its
//! pixel footprint wants, one pass per frame from what the pool holds,
//! the rays requesting the bricks they miss. A still view (`--frames 1`)
//! is rendered again until it converges or `--max-frames`; an orbit
//! renders each frame once and says whether it converged.

use crate::render::{report_lod_frame, store_dir, RenderArgs, Setup};
use anyhow::{bail, Context, Result};
use flexblock_engine::{LodOptions, LodRenderer, LodStats, Rendered};
use flexblock_partition::store::StoreBricks;
use flexblock_partition::BrickSource;
use std::sync::Arc;

/// The store's levels, finest first; `None` (after a warning) when there
/// is no pyramid to choose from, and level 0 is rendered as `--lod 0`.
pub(crate) fn levels(
    args: &RenderArgs,
    setup: &Setup,
) -> Result<Option<Vec<Arc<dyn BrickSource>>>> {
    let Some(dir) = store_dir(args) else {
        log::warn!(
            "{} is not a store, so it has no pyramid: --lod auto renders level 0 (`flexblock prep` writes a store with levels)",
            setup.source.describe()
        );
        return Ok(None);
    };
    let open = |l: u32| {
        StoreBricks::open_level(&dir, l).with_context(|| format!("opening store {}", dir.display()))
    };
    let count = open(0)?.manifest().levels.len();
    if count == 0 {
        log::warn!(
            "{} has no pyramid levels: --lod auto renders level 0 (`flexblock pyramid {}` adds them)",
            dir.display(),
            dir.display()
        );
        return Ok(None);
    }
    let mut levels: Vec<Arc<dyn BrickSource>> = Vec::with_capacity(count + 1);
    for l in 0..=count as u32 {
        levels.push(Arc::new(open(l)?));
    }
    Ok(Some(levels))
}

/// The level-of-detail options the arguments give.
pub(crate) fn options(args: &RenderArgs, setup: &Setup) -> LodOptions {
    LodOptions {
        device_memory: args.device_memory,
        host_memory: args.memory / 4,
        skipping: !args.no_skip,
        tf_table: setup.brick_options.tf_table,
        bias: args.lod_bias,
        stream_bytes: args.stream_bytes,
        gradient: setup.brick_options.gradient,
        ..LodOptions::default()
    }
}

/// Renders the frames and writes the last image.
pub(crate) fn run(
    args: &RenderArgs,
    setup: &Setup,
    levels: Vec<Arc<dyn BrickSource>>,
) -> Result<()> {
    let device = &setup.device;
    let options = options(args, setup);
    if args.nodes.is_some() || args.partition.is_some() {
        return run_nodes(args, setup, &levels, options);
    }
    let mut renderer = LodRenderer::new(device, levels, setup.geometry, options)?;
    let result = frames(args, setup, &mut renderer);
    let destroyed = renderer.destroy(device);
    let (mut rendered, stats, rendered_frames) = result?;
    destroyed?;
    let png = setup.save(args, &mut rendered)?;
    let msgs = device.validation_messages();
    if args.json {
        let last = setup.frame(args, args.frames - 1);
        let summary = serde_json::json!({
            "output": setup.output,
            "png": png,
            "width": args.size.0,
            "height": args.size.1,
            "dims": setup.geometry.dims,
            "source": setup.source.describe(),
            "device": device.info().name,
            "validation": device.info().validation,
            "validation_messages": msgs.len(),
            "camera": last.camera.describe(),
            "lod": "auto",
            "frames_rendered": rendered_frames,
            "converged": stats.converged,
            "lod_budget_limited": stats.lod_budget_limited,
            "samples": stats.samples,
            "gpu_ms": stats.gpu_ms,
            "last_frame": stats,
        });
        crate::emit(&serde_json::to_string(&summary)?);
    } else {
        eprintln!(
            "wrote {} and {} ({}x{}, --lod auto: {} frame(s), {}, levels sampled {:?}, bias {}, on {})",
            setup.output.display(),
            png.display(),
            args.size.0,
            args.size.1,
            rendered_frames,
            if stats.converged { "converged" } else { "not converged" },
            stats.levels_sampled,
            stats.lod_bias,
            device.info().name
        );
    }
    Ok(())
}

/// A still view until it converges (at most `--max-frames`), or each
/// orbit frame once: the last image and figures, and the frames rendered.
fn frames(
    args: &RenderArgs,
    setup: &Setup,
    r: &mut LodRenderer,
) -> Result<(Rendered, LodStats, u32)> {
    let device = &setup.device;
    let still = args.frames == 1;
    let count = if still { args.max_frames } else { args.frames };
    let mut last = None;
    let mut rendered_frames = 0;
    for i in 0..count {
        let frame = setup.frame(args, if still { 0 } else { i });
        let (rendered, stats) = r.render(device, &frame)?;
        report_lod_frame(args, i, &frame, &stats, device);
        rendered_frames += 1;
        let done = still && stats.converged;
        last = Some((rendered, stats));
        if done {
            break;
        }
    }
    let Some((rendered, stats)) = last else {
        bail!("no frame rendered");
    };
    if still && !stats.converged {
        log::warn!(
            "the view did not converge in --max-frames {count} (raise it, or --stream-bytes)"
        );
    }
    Ok((rendered, stats, rendered_frames))
}

/// `--nodes N --lod auto`: each node renders its runs of the partition's
/// cells (a tree) at every sample's wanted level; the images are
/// composited in visibility order; a still view repeats until every run
/// converged.
fn run_nodes(
    args: &RenderArgs,
    setup: &Setup,
    levels: &[Arc<dyn BrickSource>],
    options: LodOptions,
) -> Result<()> {
    let device = &setup.device;
    let tree = match crate::render_nodes::partition(args, setup.source.layout().tile, args.nodes)? {
        flexblock_engine::nodes::Partition::Tree(t) => t,
        flexblock_engine::nodes::Partition::Grouping { .. } => {
            bail!("--lod auto renders nodes of a tree partition (--method kd, slab-kd, grid, grid-3d or walls), not a brick grouping")
        }
    };
    let method = match args.composite {
        crate::render::CompositeArg::Chain => flexblock_engine::CompositeMethod::Chain,
        crate::render::CompositeArg::Tree => flexblock_engine::CompositeMethod::Tree,
    };
    let mut nodes =
        flexblock_engine::LodNodes::new(device, levels, setup.geometry, options, tree, method)?;
    let still = args.frames == 1;
    let count = if still { args.max_frames } else { args.frames };
    let mut last = None;
    let mut rendered_frames = 0;
    let result = (|| -> Result<()> {
        for i in 0..count {
            let frame = setup.frame(args, if still { 0 } else { i });
            let (rendered, stats) = nodes.render(device, &frame)?;
            rendered_frames += 1;
            if args.json {
                let line = serde_json::json!({"frame": i, "level": "auto", "camera": frame.camera.describe(), "stats": stats});
                crate::emit(&line.to_string());
            } else {
                eprintln!(
                    "frame {i:>3}: {:>8.2} ms, serial GPU {:>8.2} ms, parallel GPU {:>8.2} ms (computed), {} images, levels {:?}, {} requests{}",
                    stats.frame_ms,
                    stats.serial_gpu_ms,
                    stats.parallel_gpu_ms,
                    stats.images,
                    stats.levels_sampled,
                    stats.lod_requests,
                    if stats.converged { ", converged" } else { "" }
                );
            }
            let done = still && stats.converged;
            last = Some((rendered, stats));
            if done {
                break;
            }
        }
        Ok(())
    })();
    let destroyed = nodes.destroy(device);
    result?;
    destroyed?;
    let Some((mut rendered, stats)) = last else {
        bail!("no frame rendered");
    };
    let png = setup.save(args, &mut rendered)?;
    if args.json {
        let summary = serde_json::json!({
            "output": setup.output,
            "png": png,
            "lod": "auto",
            "nodes": args.nodes,
            "frames_rendered": rendered_frames,
            "converged": stats.converged,
            "lod_budget_limited": stats.lod_budget_limited,
            "validation_messages": device.validation_messages().len(),
            "last_frame": stats,
        });
        crate::emit(&serde_json::to_string(&summary)?);
    } else {
        eprintln!(
            "wrote {} and {} (--lod auto over render nodes: {rendered_frames} frame(s), {})",
            setup.output.display(),
            png.display(),
            if stats.converged {
                "converged"
            } else {
                "not converged"
            }
        );
    }
    Ok(())
}
