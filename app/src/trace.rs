//! `flexblock trace SCENE --frames F`: ray traces a scene with per-cell ray
//! queues over a camera orbit, and reports per frame the rays by type, the
//! cell-tree size and the fetches under max-work, under cell-tree
//! scheduling (the previous frame's tree, planned) and the lower bound.

use crate::emit;
use crate::report::{plot_lines, Line, Plot};
use anyhow::{bail, Context, Result};
use clap::Args;
use flexblock_partition::parse_dims;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::orbit::{trace_orbit, FrameRow, OrbitOptions, Summary};
use flexblock_raytrace::tracer::{Frame, QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use flexblock_raytrace::Error;
use std::path::{Path, PathBuf};

/// Options of `flexblock trace`.
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct TraceArgs {
    /// Scene file (TOML; every field is described in assets/scenes/README.md).
    #[arg(value_name = "SCENE")]
    pub scene: PathBuf,

    /// Frames to trace; the camera orbits the target between frames.
    #[arg(long, value_name = "F", default_value_t = 1)]
    pub frames: u32,

    /// Degrees the camera turns per frame (default: the scene's
    /// camera.orbit_deg_per_frame).
    #[arg(long, value_name = "DEG")]
    pub orbit_deg: Option<f32>,

    /// Cells tiling the volume box: N (N×N×N) or NXxNYxNZ. With a residency
    /// of one cell, 2 holds 1/8 of the volume in memory and 3 holds 1/27.
    #[arg(long, value_name = "N|XxYxZ", default_value = "2", value_parser = cells_parser)]
    pub cells: [u32; 3],

    /// Cells resident at once (the least recently used is evicted).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub capacity: usize,

    /// Host memory for the scene's volumes: one whose values (as f32) fit
    /// is held whole; a store larger than this is read through a brick
    /// cache of half of it (the tracer reads only the bricks its rays
    /// sample, every frame's reads in the JSON); another volume file larger
    /// than this is refused (prep it into a store).
    #[arg(long, value_name = "SIZE", default_value = "2G", value_parser = crate::prep::size_parser)]
    pub memory: u64,

    /// Image size WxH (default: the scene's).
    #[arg(long, value_name = "WxH", value_parser = crate::render::size_parser)]
    pub size: Option<(u32, u32)>,

    /// Directory for frame_NNN.exr (RGBA32F with metadata) and .png previews.
    #[arg(long, value_name = "DIR", default_value = "out/trace")]
    pub output: PathBuf,

    /// Print one JSON object per frame (JSON lines) instead of the table.
    #[arg(long)]
    pub json: bool,

    /// Write plots to DIR: fetches per frame for both schedulers and the
    /// bound, and cell-tree size against ray count at 100², 256² and 512².
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,

    /// Also trace each frame with the direct recursive tracer (no queues)
    /// and report the largest pixel difference.
    #[arg(long)]
    pub verify: bool,

    /// Take every volume sample, even in blocks where nothing can be seen
    /// (the same image, slower: for measuring empty-space skipping).
    #[arg(long)]
    pub no_skip: bool,

    /// Queue rays in every cell they cross, even where all their samples
    /// are empty (the original model; the same image, more fetches).
    #[arg(long)]
    pub no_pass: bool,

    /// Also compute, per frame, the stronger lower bounds and schedules of
    /// docs/algorithms.md §14 (capacity one cell): the pairwise bound, the true
    /// optimum where an A* search finds it within --states (at least 10⁶
    /// for trees of at most 150 nodes), the fetches of the same-frame
    /// schedule, and the share of max-work's excess over the best
    /// bound that cell-tree scheduling saves (headroom captured). Costs one
    /// more trace per frame and the searches.
    #[arg(long)]
    pub bounds: bool,

    /// States each A* search may visit with --bounds; a pair not solved
    /// within it counts no excess (the bound stays a bound, only weaker).
    #[arg(long, value_name = "N", default_value_t = OrbitOptions::DEFAULT_STATES)]
    pub states: usize,

    /// Trace on the GPU: the CPU tracer's kernel in device queues — up to
    /// four volumes with empty-space skipping and iso-surfaces, geometry,
    /// shadow, reflection and refraction rays, volume shadows in bounded
    /// waves; only the stages the scene calls for are compiled in
    /// (`gpu_stages` in --json). Cells are copied to the device when
    /// fetched, --capacity of them resident. Each frame is traced once:
    /// under max-work, then (from the second) under the previous frame's
    /// GPU-built cell-tree, scheduled on the GPU (--compare-schedulers
    /// traces both); FLEXBLOCK_DEVICE picks the device.
    #[arg(long)]
    pub gpu: bool,

    /// With --gpu: also trace each frame with the CPU queue tracer and
    /// print RMSE, largest difference and whether picks and fetches agree
    /// (--no-skip and --no-pass apply to both tracers).
    #[arg(long, requires = "gpu")]
    pub compare_cpu: bool,
    /// With --gpu: trace every frame under max-work as well as under the
    /// planned cell-tree schedule (each frame is otherwise traced once),
    /// filling both fetch columns (`fetches_max_work`, `fetches_cell_tree`).
    #[arg(long, requires = "gpu")]
    pub compare_schedulers: bool,
}

/// `N` (N×N×N cells) or `NXxNYxNZ` (as `--dims` is parsed).
fn cells_parser(s: &str) -> Result<[u32; 3], String> {
    match s.trim().parse::<u32>() {
        Ok(n) if n >= 1 => Ok([n; 3]),
        Ok(_) => Err("at least one cell per axis".into()),
        Err(_) => parse_dims(s).map_err(|e| e.to_string()),
    }
}

/// The scene's world as the arguments adjust it, its name, the frames'
/// output directory (created) and the orbit's degrees per frame.
pub(crate) fn load(args: &TraceArgs) -> Result<(World, String, PathBuf, f32)> {
    let options = flexblock_raytrace::world::WorldOptions {
        memory: args.memory,
    };
    let mut world = World::load_with(&args.scene, options)?;
    if let Some((w, h)) = args.size {
        flexblock_raytrace::scene::check_image_size(w, h).context("--size")?;
        world.scene.image.width = w;
        world.scene.image.height = h;
    }
    world.skip_empty = !args.no_skip;
    world.pass_empty_cells = !args.no_pass;
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let deg = args
        .orbit_deg
        .unwrap_or(world.scene.camera.orbit_deg_per_frame);
    let name = args
        .scene
        .file_stem()
        .map_or("scene".into(), |s| s.to_string_lossy().into_owned());
    let out_dir = args.output.join(&name);
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    Ok((world, name, out_dir, deg))
}

/// Runs `flexblock trace`.
pub fn run(args: &TraceArgs) -> Result<()> {
    if args.gpu {
        return crate::trace_gpu::run(args);
    }
    let (world, name, out_dir, deg) = load(args)?;
    let cells = args.cells;
    let grid = CellGrid::new(world.bounds, cells);
    let options = TraceOptions {
        capacity: args.capacity,
        ..Default::default()
    };
    eprintln!(
        "{}: {}x{} image, {} volume(s), {} object(s), {} light(s), effects [{}], {}x{}x{} cells, capacity {}, {deg}° per frame",
        args.scene.display(),
        world.scene.image.width,
        world.scene.image.height,
        world.volumes.len(),
        world.objects.len(),
        world.lights.len(),
        world.effects.names().join(", "),
        cells[0],
        cells[1],
        cells[2],
        options.capacity,
    );
    let tracer = QueueTracer::new(&world, grid, options);
    let bar = progress(u64::from(args.frames), args.json);
    if !args.json {
        emit(&header());
    }
    let orbit = OrbitOptions {
        verify: args.verify,
        bounds: args.bounds,
        max_states: args.states,
    };
    let mut read_before = brick_reads(&world);
    let rows = trace_orbit(&tracer, args.frames, deg, orbit, |row, frame| {
        // A sample that met a failed read is missing: the frame is not good.
        world.take_read_error()?;
        let read_now = brick_reads(&world);
        let read = (read_now.0 - read_before.0, read_now.1 - read_before.1);
        read_before = read_now;
        let path = out_dir.join(format!("frame_{:03}.exr", row.frame));
        let mut image = frame.image.clone();
        let m = &mut image.metadata;
        m.set("scene", args.scene.display());
        m.set("frame", row.frame);
        let scheduler = if row.frame > 0 {
            "cell-tree"
        } else {
            "max-work"
        };
        m.set("scheduler", scheduler);
        m.set("fetches", frame.fetches);
        m.set("rays", frame.created.total());
        // The background is already in the colour of escaping rays.
        image.save(&path, [0.0; 3])?;
        if args.json {
            let mut v = serde_json::to_value(row).map_err(|e| Error::Invalid {
                field: "json",
                reason: e.to_string(),
            })?;
            v["image"] = path.display().to_string().into();
            v["peak_rss_bytes"] = crate::prep::peak_rss().into();
            v["bricks_read"] = read.0.into();
            v["brick_bytes_read"] = read.1.into();
            emit(&v.to_string());
        } else {
            bar.suspend(|| {
                emit(&line(row));
                if let Some(b) = &row.bounds {
                    emit(&bounds_line(b));
                }
            });
        }
        bar.inc(1);
        Ok(())
    })?;
    bar.finish_and_clear();
    eprintln!("{}", Summary::of(&rows).describe());
    if let Some(dir) = &args.report {
        report(&world, &grid, options, &rows, dir, &name)?;
    }
    Ok(())
}

/// Brick records and bytes read so far by the volumes read through bricks.
fn brick_reads(world: &World) -> (u64, u64) {
    world
        .brick_stats()
        .iter()
        .flatten()
        .fold((0, 0), |(n, b), s| (n + s.reads, b + s.bytes_read))
}

fn progress(n: u64, hidden: bool) -> indicatif::ProgressBar {
    if hidden {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(n);
    bar.set_style(
        indicatif::ProgressStyle::with_template("tracing {bar:30} frame {pos}/{len} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

fn header() -> String {
    format!(
        "{:>5} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6} {:>8} {:>9} {:>6} {:>8} {:>11} {:>7}",
        "frame",
        "eye",
        "shadow",
        "reflect",
        "refract",
        "rays",
        "nodes",
        "max-work",
        "cell-tree",
        "bound",
        "ct/mw",
        "split/compl",
        "s"
    )
}

fn line(r: &FrameRow) -> String {
    format!(
        "{:>5} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6} {:>8} {:>9} {:>6} {:>8.3} {:>11} {:>7.2}",
        r.frame,
        r.rays.eye,
        r.rays.shadow,
        r.rays.reflection,
        r.rays.refraction,
        r.rays_total,
        r.cell_tree_nodes,
        r.fetches_max_work,
        r.fetches_cell_tree,
        r.fetch_bound,
        r.fetches_cell_tree as f64 / r.fetches_max_work.max(1) as f64,
        format!("{}/{}", r.split_peels, r.completion_peels),
        r.trace_seconds,
    )
}

fn bounds_line(b: &flexblock_raytrace::tracer::orbit::BoundsRow) -> String {
    let opt = b.optimum.map_or("not found".into(), |o| o.to_string());
    let h = |x: Option<f64>| x.map_or("n/a".into(), |v| format!("{v:.2}"));
    format!(
        "      bounds: pairwise {} ({}/{} pairs solved), optimum {opt}, same-frame {}; \
         headroom captured {} (same-frame {})",
        b.pairwise_bound,
        b.pairs_solved,
        b.pairs,
        b.fetches_same_frame,
        h(b.headroom_captured),
        h(b.headroom_same_frame),
    )
}

fn report(
    world: &World,
    grid: &CellGrid,
    options: TraceOptions,
    rows: &[FrameRow],
    dir: &Path,
    name: &str,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let pts = |f: &dyn Fn(&FrameRow) -> u64| -> Vec<(f64, f64)> {
        rows.iter()
            .map(|r| (f64::from(r.frame), f(r) as f64))
            .collect()
    };
    let lines: Vec<Line> = vec![
        ("max-work".into(), pts(&|r| r.fetches_max_work)),
        (
            "cell-tree (previous frame)".into(),
            pts(&|r| r.fetches_cell_tree),
        ),
        ("lower bound Σ maxGen".into(), pts(&|r| r.fetch_bound)),
    ];
    let ymax = lines
        .iter()
        .flat_map(|l| l.1.iter().map(|p| p.1))
        .fold(1.0, f64::max);
    let title = format!("{name}: fetches per frame");
    let plot = Plot {
        title: &title,
        x_desc: "frame",
        y_desc: "fetches",
        x: (0.0, f64::from(rows.len().max(2) as u32 - 1)),
        y: (0.0, ymax * 1.15),
        log: (false, false),
    };
    let fetches_png = dir.join(format!("{name}-fetches.png"));
    plot_lines(&plot, &lines, &fetches_png)?;
    // Cell-tree size against ray count at three image sizes (frame 0).
    let mut sized = Vec::new();
    for side in [100u32, 256, 512] {
        let mut t = QueueTracer::new(world, *grid, options);
        t.size = (side, side);
        let frame: Frame = t.trace(&world.camera(0, 0.0), &mut MaxWork)?;
        sized.push((side, frame.created.total(), frame.tree.len()));
    }
    let size_line: Line = (
        "cell-tree nodes".into(),
        sized
            .iter()
            .map(|&(_, r, n)| (r as f64, n as f64))
            .collect(),
    );
    let hundredth: Line = (
        "rays / 100".into(),
        sized
            .iter()
            .map(|&(_, r, _)| (r as f64, r as f64 / 100.0))
            .collect(),
    );
    let xs: Vec<f64> = sized.iter().map(|s| s.1 as f64).collect();
    let x0 = xs.iter().copied().fold(f64::MAX, f64::min);
    let x1 = xs.iter().copied().fold(1.0, f64::max);
    let y0 = sized
        .iter()
        .map(|s| s.2 as f64)
        .fold(f64::MAX, f64::min)
        .min(x0 / 100.0);
    let title = format!("{name}: cell-tree size vs rays (100², 256², 512²)");
    let plot = Plot {
        title: &title,
        x_desc: "rays per frame",
        y_desc: "cell-tree nodes",
        x: (x0 / 1.5, x1 * 1.5),
        y: ((y0 / 2.0).max(0.5), x1 / 20.0),
        log: (true, true),
    };
    let tree_png = dir.join(format!("{name}-tree-vs-rays.png"));
    plot_lines(&plot, &[size_line, hundredth], &tree_png)?;
    let json = serde_json::json!({
        "scene": name,
        "frames": rows,
        "tree_vs_rays": sized.iter().map(|&(side, rays, nodes)| serde_json::json!({
            "image": format!("{side}x{side}"), "rays": rays, "cell_tree_nodes": nodes
        })).collect::<Vec<_>>(),
    });
    let path = dir.join(format!("{name}-report.json"));
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "report: {}, {}, {}",
        fetches_png.display(),
        tree_png.display(),
        path.display()
    );
    Ok(())
}
