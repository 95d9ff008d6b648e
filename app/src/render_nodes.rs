//! `flexblock render --nodes N`: partition the store on the spot (or read
//! a partition file), render every node's cells with its own pool and
//! composite the node images on the GPU; print each node's measured GPU
//! time, the compositing time, the serial frame time (measured, one device)
//! and the parallel frame time (computed: slowest node + compositing
//! critical path).

use crate::render::{CompositeArg, RenderArgs, Setup};
use anyhow::{bail, Context, Result};
use flexblock_engine::nodes::Partition;
use flexblock_engine::{CompositeMethod, NodeFrameStats, NodeRenderer};
use flexblock_partition::partitioners::{
    CostModel, FlexBlockTree, GroupedPartition, GroupingParams, MovingWalls, PartitionInput,
    GROUPING_FORMAT, TREE_FORMAT,
};
use flexblock_partition::store::Store;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// The partition to render for `nodes` render nodes (default 1): a file,
/// or `--method` over the store; at `--lod N` the full-resolution
/// partition coarsened to level N (a tree; brick groupings render level 0
/// only).
pub(crate) fn partition(args: &RenderArgs, brick: u32, nodes: Option<usize>) -> Result<Partition> {
    at_level(args.level(), full_partition(args, brick, nodes)?)
}

/// Full-resolution partition `p` at pyramid level `lod` (ranks agree on
/// the full-resolution one and coarsen it each: a coarsened tree keeps
/// cells that vanish, which a tree read from JSON may not).
pub(crate) fn at_level(lod: u32, p: Partition) -> Result<Partition> {
    match (lod, p) {
        (0, p) => Ok(p),
        (l, Partition::Tree(t)) => Ok(Partition::Tree(t.coarsened(l)?)),
        (l, Partition::Grouping { .. }) => bail!(
            "brick groupings render full resolution only; --lod {l} needs a tree partition (--method kd, slab-kd, grid, grid-3d or walls)"
        ),
    }
}

/// The full-resolution partition for `nodes` render nodes: a file, or
/// `--method` over the store.
pub(crate) fn full_partition(
    args: &RenderArgs,
    brick: u32,
    nodes: Option<usize>,
) -> Result<Partition> {
    if let Some(file) = &args.partition {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let name = file.display().to_string();
        let (p, have) = if text.contains(GROUPING_FORMAT) {
            let g = GroupedPartition::from_json(&text, &name)?;
            let n = g.octants.iter().map(Vec::len).max().unwrap_or(0);
            let side = g.factor * brick;
            (Partition::Grouping { grouping: g, side }, n)
        } else if text.contains(TREE_FORMAT) {
            let t = FlexBlockTree::from_json(&text, &name)?;
            let n = t.node_count();
            (Partition::Tree(t), n)
        } else {
            bail!("{name}: neither a flex-block tree nor a brick grouping (write one with `flexblock partition`)");
        };
        if let Some(n) = nodes.filter(|&n| n != have) {
            bail!("{name}: the partition has {have} render nodes, --nodes says {n}");
        }
        return Ok(p);
    }
    let nodes = nodes.unwrap_or(1);
    let dir = store_dir(args)?;
    let store = Store::open(dir).with_context(|| format!("opening store {}", dir.display()))?;
    let input = PartitionInput::from_store(&store)?;
    let method = args.method.trim().to_ascii_lowercase();
    if method == "grouping" {
        let params = GroupingParams {
            nodes,
            max_per_cell: usize::MAX,
            cost: CostModel::default(),
        };
        let t0 = Instant::now();
        let g = GroupedPartition::build(&input, &params, 20)?;
        eprintln!(
            "grouped for {nodes} nodes in {:.3} s (coarsening {}, {} coarse bricks; orthographic views only)",
            t0.elapsed().as_secs_f64(),
            g.factor,
            g.tiles.len()
        );
        let side = g.factor * store.manifest.brick_size;
        return Ok(Partition::Grouping { grouping: g, side });
    }
    if method == "auto" {
        return auto_partition(args, dir, &store, nodes);
    }
    if method == "kd" && !nodes.is_power_of_two() {
        bail!("--method kd needs a power-of-two --nodes, got {nodes} (slab-kd takes any)");
    }
    let walls = MovingWalls {
        stages: 8,
        spacing: store.manifest.brick_size,
        cost: CostModel::default(),
        one_cell_per_node: args.one_cell_per_node,
        // Brick-count loads: tiles are atomic.
        grain: flexblock_partition::partitioners::WallGrain::Tile,
        axes: None,
    };
    let p = crate::partition::tree_partitioner(&method, walls)?;
    let t0 = Instant::now();
    let tree = p.partition(&input, nodes)?;
    eprintln!(
        "partitioned by {method} for {nodes} nodes in {:.3} s: {} cells",
        t0.elapsed().as_secs_f64(),
        tree.cells.len()
    );
    Ok(Partition::Tree(tree))
}

fn store_dir(args: &RenderArgs) -> Result<&Path> {
    if let Some(s) = &args.store {
        return Ok(s);
    }
    match &args.input.input {
        Some(p) if p.join("manifest.json").is_file() => Ok(p),
        _ => bail!(
            "--nodes with --method partitions a store: pass --store STORE (from `flexblock prep`), or --partition FILE"
        ),
    }
}

/// Runs a render over nodes.
pub fn run(args: &RenderArgs, setup: Setup) -> Result<()> {
    let (source, device) = (&setup.source, &setup.device);
    let tree = partition(args, source.layout().tile, args.nodes)?;
    let method = match args.composite {
        CompositeArg::Chain => CompositeMethod::Chain,
        CompositeArg::Tree => CompositeMethod::Tree,
    };
    let made_by = match &tree {
        Partition::Tree(t) => t.made_by.clone(),
        Partition::Grouping { grouping, .. } => {
            format!("brick grouping (coarsening {})", grouping.factor)
        }
    };
    let mut nodes = NodeRenderer::new(
        device,
        Arc::clone(source),
        setup.geometry,
        setup.brick_options,
        tree,
        method,
    )?;
    nodes.set_node_colours(args.node_colours);
    let mut last = None;
    for i in 0..args.frames {
        let frame = setup.frame(args, i);
        let (rendered, stats) = match nodes.render(device, &frame) {
            Ok(r) => r,
            Err(e) => {
                let _ = nodes.destroy(device);
                return Err(e.into());
            }
        };
        if args.json {
            let line =
                serde_json::json!({"frame": i, "camera": frame.camera.describe(), "stats": stats});
            crate::emit(&line.to_string());
        } else if args.frames > 1 {
            eprintln!(
                "frame {i:>3}: {:>8.2} ms, serial GPU {:>8.2} ms, parallel GPU {:>8.2} ms (computed), {} images",
                stats.frame_ms, stats.serial_gpu_ms, stats.parallel_gpu_ms, stats.images
            );
        }
        last = Some((rendered, stats));
    }
    let count = nodes.node_count();
    nodes.destroy(device)?;
    let Some((mut rendered, stats)) = last else {
        bail!("no frame rendered");
    };
    let png = setup.save(args, &mut rendered)?;
    let output = &setup.output;
    let msgs = device.validation_messages();
    if args.json {
        let summary = serde_json::json!({
            "output": output, "png": png, "nodes": count, "partition": made_by,
            "composite": format!("{method:?}").to_lowercase(),
            "device": device.info().name, "validation_messages": msgs.len(),
            "serial_gpu_ms": stats.serial_gpu_ms,
            "parallel_gpu_ms_computed": stats.parallel_gpu_ms,
            "last_frame": stats,
        });
        crate::emit(&serde_json::to_string(&summary)?);
        return Ok(());
    }
    print_table(&stats, method);
    eprintln!(
        "wrote {} and {} ({}x{}, {count} nodes by {made_by}, on {})",
        output.display(),
        png.display(),
        args.size.0,
        args.size.1,
        device.info().name
    );
    Ok(())
}

fn print_table(s: &NodeFrameStats, method: CompositeMethod) {
    if s.turns {
        eprintln!(
            "the nodes' shares of --device-memory were below a few brick slots each: they took turns on one pool of the whole budget"
        );
    }
    eprintln!(
        "{:>5} {:>6} {:>7} {:>7} {:>9} {:>10} {:>12} {:>10}",
        "node", "cells", "images", "passes", "uploaded", "MiB", "samples", "GPU ms"
    );
    for (i, n) in s.nodes.iter().enumerate() {
        eprintln!(
            "{i:>5} {:>6} {:>7} {:>7} {:>9} {:>10.1} {:>12} {:>10.2}",
            n.cells,
            n.images,
            n.passes,
            n.uploaded,
            n.bytes_uploaded as f64 / 1048576.0,
            n.samples,
            n.gpu_ms
        );
    }
    let c = &s.composite;
    eprintln!(
        "composite ({}): {} images, {} steps over {} pixels, GPU {:.3} ms, critical path {:.3} ms (computed)",
        format!("{method:?}").to_lowercase(),
        s.images,
        c.steps,
        c.pixels,
        c.gpu_ms.unwrap_or(0.0),
        c.critical_ms.unwrap_or(0.0)
    );
    eprintln!(
        "frame: serial GPU {:.2} ms (measured, nodes one after another), parallel GPU {:.2} ms (computed: slowest node + composite critical path), host {:.1} ms; duplicated bytes {:.1} MiB",
        s.serial_gpu_ms,
        s.parallel_gpu_ms,
        s.frame_ms,
        s.duplicated_bytes as f64 / 1048576.0
    );
    if s.reassigned_bytes > 0 {
        eprintln!(
            "the view crossed an octant: brick grouping re-assigned {:.1} MiB of bricks to other nodes",
            s.reassigned_bytes as f64 / 1048576.0
        );
    }
}

/// `--method auto`: the partition the profile (`--profile`, or the
/// store's `cost-profile.json`) predicts fastest over this render's views.
fn auto_partition(args: &RenderArgs, dir: &Path, store: &Store, nodes: usize) -> Result<Partition> {
    let path = match &args.profile {
        Some(p) => p.clone(),
        None => dir.join("cost-profile.json"),
    };
    if !path.is_file() {
        bail!(
            "--method auto ranks partitions by a cost profile, and {} is missing: run `flexblock partition --store {} --calibrate` first, or pass --profile FILE",
            path.display(),
            dir.display()
        );
    }
    let profile = flexblock_partition::partitioners::CostProfile::load(&path)?;
    let source = flexblock_partition::store::StoreBricks::open(dir)
        .with_context(|| format!("opening store {}", dir.display()))?;
    let layout = *flexblock_partition::BrickSource::layout(&source);
    let geometry = flexblock_raytrace::VolumeGeometry::centered(layout.dims, layout.spacing);
    let range = flexblock_partition::BrickSource::ranges(&source).value_range();
    let tf = crate::render::transfer_function(args, range)?;
    let mut settings = flexblock_raytrace::RaycastSettings::for_spacing(geometry.min_spacing());
    settings.step = args.step * geometry.min_spacing();
    settings.ert_threshold = args.ert;
    let cameras = (0..args.frames)
        .map(|i| crate::render::camera(args, &geometry, i as f32 * args.orbit_deg))
        .collect();
    let scorer =
        crate::predict::ViewScorer::new(&source, &tf, settings, geometry, args.size, cameras)?;
    let t0 = Instant::now();
    let (tree, choice) = crate::predict::auto_tree(
        store,
        &source,
        nodes,
        &profile,
        &scorer,
        args.one_cell_per_node,
    )?;
    eprintln!(
        "auto: {} for {nodes} nodes ({} {:.2} ms over {} view(s); runner-up {}), chosen in {:.2} s",
        choice.method,
        choice.predicted_by,
        choice.predicted_ms,
        args.frames,
        choice.runner_up,
        t0.elapsed().as_secs_f64()
    );
    Ok(Partition::Tree(FlexBlockTree {
        made_by: format!("auto: {}", tree.made_by),
        ..tree
    }))
}
