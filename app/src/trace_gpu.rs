//! `flexblock trace SCENE --gpu`: the frames of the orbit traced by the GPU
//! tracer (volumes with iso-surfaces, volume shadows and clips, geometry,
//! shadow / reflection / refraction rays; a world of more volumes than the
//! tracer holds is refused naming the limit). Each
//! frame is traced once: under max-work on the first frame, then under
//! cell-tree scheduling (the previous frame's cell-tree, built on the GPU,
//! planned on the host). `--compare-schedulers` traces every frame under
//! both, as the CPU benchmark does (`--compare-cpu` adds the max-work
//! trace the contract is about). Per frame: rays created per kind, the
//! cell-tree's nodes, fetches under both schedulers and the lower bound,
//! and seconds; the JSON adds the shader variant (the stages compiled in)
//! and the ray slots used. An EXR of the frame (cell-tree scheduled where
//! there is one). `--compare-cpu` traces the same frame with the CPU queue
//! tracer and prints the contract's figures: RMSE and largest difference
//! of the images, whether the ray counts per kind, the max-work picks and
//! fetches and the cell-trees agree.

use crate::emit;
use crate::trace::{load, TraceArgs};
use anyhow::{bail, Context, Result};
use flexblock_engine::trace::{trace_frame, CanonicalTree, GpuWalker, SceneJob, WalkOptions};
use flexblock_engine::{Device, DeviceOptions};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::schedule::{MaxWork, Peeled};
use flexblock_raytrace::search::{beam_width, plan};
use flexblock_raytrace::tracer::{trace_recursive, QueueTracer, TraceOptions};
use serde_json::json;

/// Runs `flexblock trace --gpu`.
pub fn run(args: &TraceArgs) -> Result<()> {
    if args.bounds || args.report.is_some() {
        bail!("--bounds and --report are measured on the CPU tracer: drop --gpu for them");
    }
    let (world, _, out_dir, deg) = load(args)?;
    SceneJob::of(&world).with_context(|| format!("{}: --gpu", args.scene.display()))?;
    let device = Device::new(&DeviceOptions::from_env())?;
    let limit = u64::from(device.info().max_storage_buffer_range).min(args.memory / 4);
    let cells = split_to_fit(&world, args.cells, args.capacity, limit)?;
    if cells != args.cells {
        eprintln!(
            "cells split from {}x{}x{} to {}x{}x{}: {} resident cell(s) of the requested size \
             would not fit the cell pool's {} MiB (the device's maxStorageBufferRange, and a \
             quarter of --memory)",
            args.cells[0],
            args.cells[1],
            args.cells[2],
            cells[0],
            cells[1],
            cells[2],
            args.capacity,
            limit >> 20
        );
    }
    let grid = CellGrid::new(world.bounds, cells);
    let walker = GpuWalker::new(&device)?;
    let result = frames(args, &world, &grid, &device, &walker, &out_dir, deg);
    device.wait_idle()?;
    walker.destroy(&device);
    let messages = device.message_counts().validation;
    if messages > 0 {
        eprintln!("warning: {messages} validation message(s) (see RUST_LOG=warn)");
    }
    result
}

/// The cell grid the GPU tracer uses for `cells` asked for: that one when
/// `capacity` resident cells' regions (every volume's, as `f32`) fit
/// `limit` bytes — the pool is bound whole, never beyond the device's
/// range — else the first finer grid (one more cell on every axis at a
/// time) whose cells fit: cells are made smaller, never bound whole.
fn split_to_fit(
    world: &flexblock_raytrace::world::World,
    cells: [u32; 3],
    capacity: usize,
    limit: u64,
) -> Result<[u32; 3]> {
    use flexblock_engine::trace::cells::CellRegions;
    let max = flexblock_engine::trace::MAX_CELLS;
    for more in 0u32.. {
        let n = cells.map(|c| c + more);
        let count = n.iter().map(|&c| u64::from(c)).product::<u64>();
        if count >= u64::from(max) && more == 0 {
            // Too many cells already: the walker refuses them, naming its limit.
            return Ok(n);
        }
        if count >= u64::from(max) {
            bail!(
                "the cells' regions do not fit {limit} bytes (the device's maxStorageBufferRange \
                 and a quarter of --memory) below {max} cells: raise --memory, lower --capacity, \
                 or trace on the CPU"
            );
        }
        let regions = CellRegions::of(world, &CellGrid::new(world.bounds, n));
        let bytes: u64 = regions.slot_voxels.iter().sum::<u64>() * 4 * capacity.max(1) as u64;
        if bytes <= limit {
            return Ok(n);
        }
    }
    unreachable!("the loop returns or fails")
}

fn frames(
    args: &TraceArgs,
    world: &flexblock_raytrace::world::World,
    grid: &CellGrid,
    device: &Device,
    walker: &GpuWalker,
    out_dir: &std::path::Path,
    deg: f32,
) -> Result<()> {
    let options = WalkOptions {
        capacity: args.capacity,
        // Records read ahead of the cells share --memory with the volumes'
        // brick caches (half of it).
        host_memory: (args.memory / 4).clamp(1 << 20, 256 << 20),
        ..Default::default()
    };
    let (w, h) = world.image_size();
    eprintln!(
        "{}: {w}x{h} image on {} (GPU tracer), {}x{}x{} cells, capacity {}, {deg}° per frame",
        args.scene.display(),
        device.info().name,
        grid.n[0],
        grid.n[1],
        grid.n[2],
        args.capacity,
    );
    if !args.json {
        let mut head = format!(
            "{:>5} {:>8} {:>8} {:>8} {:>8} {:>6} {:>8} {:>9} {:>6} {:>7}",
            "frame",
            "eye",
            "shadow",
            "reflect",
            "refract",
            "nodes",
            "max-work",
            "cell-tree",
            "bound",
            "gpu s"
        );
        if args.compare_cpu {
            head += &format!(
                " {:>7} {:>10} {:>10} {:>5} {:>7}",
                "cpu s", "rmse", "max diff", "same", "speedup"
            );
        }
        if args.verify {
            head += &format!(" {:>12}", "vs recursive");
        }
        emit(&head);
    }
    // Planned from the previous frame's cell-tree: this frame's schedule.
    let mut schedule: Option<Vec<u32>> = None;
    for f in 0..args.frames {
        let camera = world.camera(f, deg);
        // Each frame is traced once, under the planned cell-tree schedule
        // (max-work on the first); max-work as well only to compare.
        let max_work = (schedule.is_none() || args.compare_schedulers || args.compare_cpu)
            .then(|| trace_frame(walker, device, world, grid, &camera, &mut MaxWork, options))
            .transpose()?;
        let ct = schedule
            .take()
            .map(|s| {
                let mut s = Peeled::new(s);
                trace_frame(walker, device, world, grid, &camera, &mut s, options)
            })
            .transpose()?;
        let Some(shown) = ct.as_ref().or(max_work.as_ref()) else {
            bail!("frame {f}: no trace");
        };
        let t = shown;
        let tree = shown.walk.tree.to_cell_tree();
        let bound = tree.fetch_bound();
        schedule = Some(plan(&tree, beam_width(&tree), args.capacity).schedule);
        let rays = t.walk.created_kinds;
        let path = out_dir.join(format!("frame_{f:03}.exr"));
        let mut image = shown.image.clone();
        image
            .metadata
            .set("scene", args.scene.display())
            .set("frame", f)
            .set("tracer", "gpu")
            .set(
                "gpu_stages",
                t.walk
                    .variant
                    .map(|v| v.names().join(","))
                    .unwrap_or_default(),
            )
            .set("device", &device.info().name)
            .set(
                "scheduler",
                if ct.is_some() {
                    "cell-tree"
                } else {
                    "max-work"
                },
            )
            .set("fetches", shown.walk.fetches)
            .set("rays", rays.total());
        image.save(&path, [0.0; 3])?;
        let ct_fetches = ct.as_ref().map(|c| c.walk.fetches);
        let mw_fetches = max_work.as_ref().map(|m| m.walk.fetches);
        // The frame's round trips: every trace it made.
        let mut host = flexblock_engine::HostCounters::default();
        for traced in max_work.iter().chain(&ct) {
            host.add(&traced.host);
        }
        let mut row = json!({
            "frame": f, "rays": rays, "finished": t.walk.finished_kinds, "steps": t.walk.steps,
            "gpu_stages": t.walk.variant.map(|v| v.names()),
            "ray_slots_used": t.walk.ray_slots.0, "ray_slots": t.walk.ray_slots.1,
            "cell_bytes_uploaded": t.walk.uploaded_bytes, "cell_pool_misses": t.walk.pool_misses,
            "cell_fetches_kept": t.walk.fetches_kept,
            "cell_bricks_read": t.walk.bricks_read, "cell_brick_wait_s": t.walk.brick_wait_s,
            "cell_tree_brick_wait_s": ct.as_ref().map(|c| c.walk.brick_wait_s),
            "cell_tree_nodes": t.walk.tree.len(), "picks": t.walk.picks.len(),
            "fetches_max_work": mw_fetches, "fetches_cell_tree": ct_fetches,
            "scheduler": if ct.is_some() { "cell-tree" } else { "max-work" },
            "fetch_bound": bound, "batches": t.walk.batches,
            "gpu_seconds": t.walk.seconds, "image": path.display().to_string(),
            "submissions": host.submissions, "host_waits": host.host_waits,
            "host_wait_reasons": host.host_wait_reasons, "host_blocked_ms": host.host_blocked_ms,
            "peak_rss_bytes": crate::prep::peak_rss(),
        });
        let mut text = format!(
            "{:>5} {:>8} {:>8} {:>8} {:>8} {:>6} {:>8} {:>9} {:>6} {:>7.3}",
            f,
            rays.eye,
            rays.shadow,
            rays.reflection,
            rays.refraction,
            t.walk.tree.len(),
            mw_fetches.map_or("-".into(), |x| x.to_string()),
            ct_fetches.map_or("-".into(), |x| x.to_string()),
            bound,
            t.walk.seconds
        );
        if let (true, Some(t)) = (args.compare_cpu, max_work.as_ref()) {
            // The contract is of the max-work trace.
            let opts = TraceOptions {
                capacity: args.capacity,
                ..Default::default()
            };
            let c = QueueTracer::new(world, *grid, opts).trace(&camera, &mut MaxWork)?;
            let (rmse, max) = t.image.compare(&c.image)?;
            let same = c.picks == t.walk.picks
                && c.fetches == t.walk.fetches
                && c.created == t.walk.created_kinds;
            let same_tree = CanonicalTree::of_cpu(&c.tree) == t.walk.tree;
            row["cpu"] = json!({
                "seconds": c.seconds, "rmse": rmse, "max_abs": max, "fetches": c.fetches,
                "picks_and_fetches_equal": same, "cell_tree_equal": same_tree,
                "rays": c.created,
            });
            text += &format!(
                " {:>7.3} {:>10.3e} {:>10.3e} {:>5} {:>6.1}x",
                c.seconds,
                rmse,
                max,
                if same && same_tree { "yes" } else { "no" },
                c.seconds / t.walk.seconds.max(1e-9)
            );
        }
        if args.verify {
            let r = trace_recursive(world, grid, &camera, false)?;
            let diff = t.image.compare(&r.image)?.1;
            row["recursive_max_diff"] = json!(diff);
            text += &format!(" {diff:>12.3e}");
        }
        emit(&if args.json { row.to_string() } else { text });
    }
    Ok(())
}
