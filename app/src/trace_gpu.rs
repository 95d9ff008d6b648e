//! `flexblock trace SCENE --gpu`: the frames of the orbit traced by the GPU
//! tracer's march stage (scenes of one volume without geometry,
//! iso-surfaces or volume shadows; others are refused naming what), under
//! max-work scheduling. Per frame: the eye rays, the rays that missed the
//! box, ray steps, cells picked, fetches, batches and seconds, and an EXR.
//! `--compare-cpu` traces the same frame with the CPU queue tracer and
//! prints the contract's figures: RMSE and largest difference of the
//! images, and whether picks and fetches agree.

use crate::emit;
use crate::trace::{load, TraceArgs};
use anyhow::{bail, Context, Result};
use flexblock_engine::trace::{trace_frame, GpuWalker, VolumeJob, WalkOptions};
use flexblock_engine::{Device, DeviceOptions};
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::{trace_recursive, QueueTracer, TraceOptions};
use serde_json::json;

/// Runs `flexblock trace --gpu`.
pub fn run(args: &TraceArgs) -> Result<()> {
    if args.bounds || args.report.is_some() {
        bail!("--bounds and --report are measured on the CPU tracer: drop --gpu for them");
    }
    let (world, _, out_dir, deg) = load(args)?;
    VolumeJob::of(&world).with_context(|| format!("{}: --gpu", args.scene.display()))?;
    let grid = CellGrid::new(world.bounds, args.cells);
    let device = Device::new(&DeviceOptions::from_env())?;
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
        ..Default::default()
    };
    let (w, h) = world.image_size();
    eprintln!(
        "{}: {w}x{h} image on {} (GPU march stage), {}x{}x{} cells, capacity {}, {deg}° per frame",
        args.scene.display(),
        device.info().name,
        args.cells[0],
        args.cells[1],
        args.cells[2],
        args.capacity,
    );
    if !args.json {
        let mut head = format!(
            "{:>5} {:>8} {:>7} {:>9} {:>6} {:>7} {:>7} {:>7}",
            "frame", "eye", "missed", "steps", "picks", "fetches", "batches", "gpu s"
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
    for f in 0..args.frames {
        let camera = world.camera(f, deg);
        let t = trace_frame(walker, device, world, grid, &camera, &mut MaxWork, options)?;
        let eye = t.walk.created + t.missed;
        let path = out_dir.join(format!("frame_{f:03}.exr"));
        let mut image = t.image.clone();
        image
            .metadata
            .set("scene", args.scene.display())
            .set("frame", f)
            .set("tracer", "gpu march")
            .set("device", &device.info().name)
            .set("scheduler", "max-work")
            .set("fetches", t.walk.fetches)
            .set("rays", eye);
        image.save(&path, [0.0; 3])?;
        let mut row = json!({
            "frame": f, "eye_rays": eye, "missed": t.missed, "steps": t.walk.steps,
            "picks": t.walk.picks.len(), "fetches": t.walk.fetches, "batches": t.walk.batches,
            "gpu_seconds": t.walk.seconds, "image": path.display().to_string(),
        });
        let mut text = format!(
            "{:>5} {:>8} {:>7} {:>9} {:>6} {:>7} {:>7} {:>7.3}",
            f,
            eye,
            t.missed,
            t.walk.steps,
            t.walk.picks.len(),
            t.walk.fetches,
            t.walk.batches,
            t.walk.seconds
        );
        if args.compare_cpu {
            let opts = TraceOptions {
                capacity: args.capacity,
                ..Default::default()
            };
            let c = QueueTracer::new(world, *grid, opts).trace(&camera, &mut MaxWork)?;
            let (rmse, max) = t.image.compare(&c.image)?;
            let same = c.picks == t.walk.picks && c.fetches == t.walk.fetches;
            row["cpu"] = json!({
                "seconds": c.seconds, "rmse": rmse, "max_abs": max, "fetches": c.fetches,
                "picks_and_fetches_equal": same, "rays": c.created.total(),
            });
            text += &format!(
                " {:>7.3} {:>10.3e} {:>10.3e} {:>5} {:>6.1}x",
                c.seconds,
                rmse,
                max,
                if same { "yes" } else { "no" },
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
