//! `flexblock partition`: partition a store for N render nodes with one or
//! more methods, write the partitions, and print a comparison table.

use crate::partition_measure::{measure_rows, MeasureJobs};
use anyhow::{bail, Context, Result};
use clap::Args;
use flexblock_partition::partitioners::MovingWalls;
use flexblock_partition::partitioners::{
    stats, Composite, CostModel, FlexBlockTree, Grid, GroupedPartition, GroupingParams, KdTree,
    PartitionInput, PartitionStats, Partitioner, SlabKd, WallGrain,
};
use flexblock_partition::partitioners::{CostProfile, Predictor};
use flexblock_partition::store::{Store, StoreBricks};
use flexblock_partition::BrickSource;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `flexblock partition`.
#[derive(Args, Debug)]
pub struct PartitionArgs {
    /// Store directory written by `flexblock prep`.
    #[arg(long, value_name = "DIR")]
    pub store: PathBuf,

    /// Render nodes.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub nodes: usize,

    /// Methods, comma-separated: grid, grid-3d, kd (baseline, re-reads the
    /// store; N a power of two), slab-kd, grouping (brick-grouping DP,
    /// orthographic views), moving-walls (DP over z-stages and x-walls), all,
    /// or auto: every tree method, each scored by the profile's predictor
    /// over the --views orbit (with --measure: over the held-out views it is
    /// measured on), the fastest predicted kept (its tree written as
    /// auto-N.json; needs --profile or STORE/cost-profile.json).
    #[arg(
        long,
        value_name = "METHODS",
        default_value = "all",
        value_delimiter = ','
    )]
    pub method: Vec<String>,

    /// Where partition files go (default: STORE/partitions): METHOD-N.json.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,

    /// Brick grouping: base bricks are coarsened by the smallest integer
    /// factor that leaves at most this many (the DP is exact and exponential;
    /// with two tiers at most 12).
    #[arg(long, value_name = "B", default_value_t = 20)]
    pub max_bricks: usize,

    /// Brick grouping: most bricks per cell (default: no limit).
    #[arg(long, value_name = "M")]
    pub max_per_cell: Option<usize>,

    /// Moving walls: stages G (groups of consecutive slabs; z-cuts between them).
    #[arg(long, value_name = "G", default_value_t = 8)]
    pub stages: usize,

    /// Moving walls: x-cut candidate spacing w in voxels (default: one
    /// unit of --wall-grain: 8 for blocks, the brick size for tiles).
    #[arg(long, value_name = "VOXELS")]
    pub spacing: Option<u32>,

    /// Moving walls with a profile: cut at whole base-brick tiles (`tile`)
    /// or at 8³ blocks (`block`: a wall may cut inside a tile and each
    /// node samples its side; work counted per block, which is also how
    /// `max_over_mean_work` counts it). Without a profile walls balance
    /// uploaded bricks and stay on tiles.
    #[arg(long, value_name = "GRAIN", default_value = "block", value_parser = grain_parser)]
    pub wall_grain: WallGrain,

    /// Moving walls' orientation: two letters, the axis stages are along
    /// then the axis walls cut inside them (`zx`: z-slabs cut along x; the
    /// third axis spans each cell whole); `default` (stages along z, walls
    /// along the longer of x and y); or `auto`: with a profile's view fit
    /// all six, keeping the one the view predictor says renders the
    /// --views orbit fastest (a cell spanning the orbit's up axis covers
    /// more screen), else `default`.
    #[arg(long, value_name = "AXES", default_value = "auto", value_parser = wall_axes_parser)]
    pub wall_axes: WallAxes,

    /// Cost model: render time per brick R, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.001)]
    pub render: f64,
    /// Cost model: local composite time L, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.0002)]
    pub composite: f64,
    /// Cost model: network time per inter-node image X, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.0005)]
    pub network: f64,
    /// Cost model, two tiers: network time of each image beyond the first
    /// N − 1 (brick grouping may then use more cells than nodes).
    #[arg(long, value_name = "S")]
    pub network2: Option<f64>,
    /// Cost model: take the max, not the sum, of local composite times.
    #[arg(long)]
    pub composite_max: bool,
    /// Cost model: bricks a node can hold.
    #[arg(long, value_name = "BRICKS")]
    pub capacity: Option<usize>,

    /// Also write plots here: max data per node vs node count (4…64) for
    /// every method, and slab pictures with each tree's cuts.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,

    /// Moving walls: exactly one cell per node (the cost model may
    /// otherwise prefer fewer, larger cells than nodes).
    #[arg(long)]
    pub one_cell_per_node: bool,

    /// A cost profile from `--calibrate`: moving walls and brick grouping
    /// balance its work (under --tf) instead of brick counts, and every partition's
    /// predicted frame time comes from it (without one: the constants
    /// above).
    #[arg(long, value_name = "FILE.json")]
    pub profile: Option<PathBuf>,

    /// Use this predictor's fit from the profile instead of the one it
    /// kept (tiles, voxels, samples): `samples` makes the work follow the
    /// transfer function.
    #[arg(long, value_name = "PREDICTOR", requires = "profile")]
    pub predictor: Option<String>,

    /// Calibrate the cost model: render --views orbit views of the store
    /// over 3D grids of --calibrate-nodes nodes (cells of widely different work), fit render time per node image
    /// against three predictors of work (tiles, non-empty voxels, samples
    /// under --tf) on half the views, score them on the other half, keep
    /// the best, and write the profile to --profile (default
    /// STORE/cost-profile.json). With --measure: calibrate in the same
    /// timing rounds as the measured partitions (the host's drift falls on
    /// the fit and the measurements alike) and predict them by the new fit;
    /// the partitions themselves (walls' orientation, --method auto's pick)
    /// are still chosen by the profile given before.
    #[arg(long)]
    pub calibrate: bool,

    /// Node counts of the calibration partitions (3D grids): cells from
    /// large to small, so the fit covers the cell sizes partitions use.
    #[arg(
        long,
        value_name = "N,..",
        default_value = "2,8,27",
        value_delimiter = ','
    )]
    pub calibrate_nodes: Vec<usize>,

    /// Also render every tree partition on the held-out views — all of them
    /// together, in interleaved timing rounds, each view timed once a
    /// round — and report its parallel frame time beside the prediction
    /// and the rounds' CV: computed from
    /// per-node GPU times on this one device (`parallel_ms_computed`), and
    /// measured with every node on its own thread and Vulkan device,
    /// composited by binary swap (`parallel_ms_measured`; on a CPU device
    /// only while nodes × LP_NUM_THREADS ≤ cores, say LP_NUM_THREADS=1).
    #[arg(long)]
    pub measure: bool,

    /// With --measure and a profile's view fit: render a calibration
    /// partition (the 3D grid of 8 nodes) in the same rounds as the
    /// partitions, and report each prediction's error also
    /// relative to it (`view_prediction_error_vs_reference`): what is left
    /// when the host's speed has drifted since calibrating
    /// (`reference_drift`: the reference's own error).
    #[arg(long, requires = "measure")]
    pub drift_reference: bool,

    /// Transfer-function preset (over the store's value range) for work
    /// under the TF, calibration and measurement.
    #[arg(long, value_name = "PRESET", default_value = "default")]
    pub tf: String,

    /// Views for calibration and measurement (even: fit; odd: held out).
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub views: usize,

    /// Image size for calibration and measurement.
    #[arg(long, value_name = "WxH", default_value = "256x256", value_parser = crate::render::size_parser)]
    pub size: (u32, u32),

    /// Device memory for all nodes' pools together (default: half the heap).
    #[arg(long, value_name = "SIZE", value_parser = crate::prep::size_parser)]
    pub device_memory: Option<u64>,

    /// Print the table as a JSON array on stdout.
    #[arg(long)]
    pub json: bool,
}

/// One method's result at one node count.
struct Evaluated {
    stats: PartitionStats,
    seconds: f64,
    file: Option<PathBuf>,
    extra: serde_json::Value,
    tree: Option<FlexBlockTree>,
}

/// Runs `method` for `nodes` nodes; writes its file into `out` when given
/// (checking it loads back identically). `None`: the method does not apply
/// (the kd baseline at a node count that is not a power of two).
#[allow(clippy::too_many_arguments, reason = "one method's evaluation")]
fn evaluate(
    method: &str,
    nodes: usize,
    input: &PartitionInput<'_>,
    weighted: &PartitionInput<'_>,
    walls_cost: Option<CostModel>,
    args: &PartitionArgs,
    cost: CostModel,
    out: Option<&std::path::Path>,
    axes: Option<[usize; 2]>,
) -> Result<Option<Evaluated>> {
    let t0 = Instant::now();
    if method == "grouping" && args.network2.is_some() {
        return two_tier(nodes, input, args, cost, t0).map(Some);
    }
    if method == "grouping" {
        // Under a profile, loads in its work (as moving walls).
        let (gin, gcost) = match walls_cost {
            Some(c) => (weighted, c),
            None => (input, cost),
        };
        let params = GroupingParams {
            nodes,
            max_per_cell: args.max_per_cell.unwrap_or(usize::MAX),
            cost: gcost,
        };
        let g = GroupedPartition::build(gin, &params, args.max_bricks)?;
        let seconds = t0.elapsed().as_secs_f64();
        let mut file = None;
        if let Some(dir) = out {
            let f = dir.join(format!("grouping-{nodes}.json"));
            write_atomic(&f, &serde_json::to_string_pretty(&g)?)?;
            let back = GroupedPartition::from_json(
                &std::fs::read_to_string(&f)?,
                &f.display().to_string(),
            )?;
            if back != g {
                bail!("{}: does not load back identically", f.display());
            }
            file = Some(f);
        }
        let extra = serde_json::json!({"coarsening": g.factor, "bricks": g.tiles.len()});
        return Ok(Some(Evaluated {
            stats: g.stats(input, nodes),
            seconds,
            file,
            extra,
            tree: None,
        }));
    }
    let unit = match args.wall_grain {
        WallGrain::Block if walls_cost.is_some() => 8,
        _ => input.store.manifest.brick_size,
    };
    let walls = MovingWalls {
        stages: args.stages,
        spacing: args.spacing.unwrap_or(unit),
        cost: walls_cost.unwrap_or(cost),
        one_cell_per_node: args.one_cell_per_node,
        grain: args.wall_grain,
        axes,
    };
    if method == "kd" && !nodes.is_power_of_two() {
        return Ok(None);
    }
    let p = tree_partitioner(method, walls)?;
    // Moving walls balances work under a profile; the others their own
    // measures (voxels by slab projections, or the grid).
    let tree = p.partition(
        if walls_cost.is_some() {
            weighted
        } else {
            input
        },
        nodes,
    )?;
    let seconds = t0.elapsed().as_secs_f64();
    let mut file = None;
    if let Some(dir) = out {
        let f = dir.join(format!("{method}-{nodes}.json"));
        write_atomic(&f, &tree.to_json()?)?;
        let back =
            FlexBlockTree::from_json(&std::fs::read_to_string(&f)?, &f.display().to_string())?;
        if back != tree {
            bail!("{}: does not load back identically", f.display());
        }
        file = Some(f);
    }
    Ok(Some(Evaluated {
        stats: stats(&tree, input, nodes)?,
        seconds,
        file,
        extra: serde_json::json!({}),
        tree: Some(tree),
    }))
}

/// The tree partitioner called `method` (`walls` is short for
/// `moving-walls`, configured by `walls`).
pub fn tree_partitioner(method: &str, walls: MovingWalls) -> Result<Box<dyn Partitioner>> {
    Ok(match method {
        "moving-walls" | "walls" => Box::new(walls),
        "grid" => Box::new(Grid { three_d: false }),
        "grid-3d" => Box::new(Grid { three_d: true }),
        "kd" => Box::new(KdTree),
        "slab-kd" => Box::new(SlabKd),
        "grouping" => bail!(
            "brick grouping makes cells per view octant, not a flex-block tree; use it with `flexblock partition`"
        ),
        other => bail!(
            "unknown --method `{other}` (grid, grid-3d, kd, slab-kd, grouping, moving-walls, all)"
        ),
    })
}

/// Brick grouping with two network tiers, for the octant (+, +, +).
fn two_tier(
    nodes: usize,
    input: &PartitionInput<'_>,
    args: &PartitionArgs,
    cost: CostModel,
    t0: Instant,
) -> Result<Evaluated> {
    use flexblock_partition::partitioners::{
        coarsen, group_bricks_two_tier, node_loads, BrickGraph, TwoTierParams,
    };
    // Coarsen as one-tier grouping does, then solve the first octant.
    let coarse = coarsen(input, args.max_bricks.min(12))?;
    let g = BrickGraph::new(&coarse.tiles, [true, true, true])?;
    let p = TwoTierParams {
        nodes,
        max_per_cell: args.max_per_cell.unwrap_or(usize::MAX),
        render: cost.render,
        composite: cost.composite,
        x1: cost.network,
        x2: args.network2.unwrap_or(cost.network),
        combine: cost.combine,
        capacity: cost.capacity,
    };
    let r = group_bricks_two_tier(&g, &p)?;
    let seconds = t0.elapsed().as_secs_f64();
    let (voxels, bytes) = node_loads(input, &coarse.members, &r.cells, |k| r.node_of[k], nodes);
    let stats = PartitionStats::from_loads(
        nodes,
        r.cells.len(),
        r.cells.len().saturating_sub(1),
        voxels,
        bytes,
    );
    let extra = serde_json::json!({"two_tier": true, "coarsening": coarse.factor, "bricks": coarse.tiles.len(), "cost": r.cost});
    Ok(Evaluated {
        stats,
        seconds,
        file: None,
        extra,
        tree: None,
    })
}

/// Runs `flexblock partition`.
pub fn run(args: &PartitionArgs) -> Result<()> {
    let store = Store::open(&args.store)?;
    let input = PartitionInput::from_store(&store)?;
    if args.calibrate && !args.measure {
        return calibrate(args, &store, &input);
    }
    let auto = args
        .method
        .iter()
        .any(|m| m.trim().eq_ignore_ascii_case("auto"));
    let profile_path = match (&args.profile, auto) {
        (Some(p), _) => Some(p.clone()),
        (None, true) => {
            let p = args.store.join("cost-profile.json");
            if !p.is_file() {
                bail!(
                    "--method auto ranks partitions by a cost profile, and {} has none: run `flexblock partition --store {} --calibrate` first, or pass --profile FILE",
                    args.store.display(),
                    args.store.display()
                );
            }
            Some(p)
        }
        (None, false) => None,
    };
    // --calibrate --measure writes the profile it will predict by: one
    // that is not there yet is not needed, except to choose by (auto).
    let refits = args.calibrate && args.measure;
    let mut profile = match &profile_path {
        Some(p) if refits && !auto && !p.exists() => None,
        Some(p) => Some(CostProfile::load(p).with_context(|| {
            if refits {
                "--method auto chooses by the profile given before --calibrate refits it beside the measurements: run `flexblock partition --calibrate` alone first"
            } else {
                "--profile"
            }
        })?),
        None => None,
    };
    if let (Some(p), Some(name)) = (profile.as_mut(), &args.predictor) {
        let fit = p
            .fits
            .iter()
            .find(|f| format!("{:?}", f.predictor).eq_ignore_ascii_case(name))
            .cloned()
            .with_context(|| {
                format!("--predictor {name}: the profile has no such fit (tiles, voxels, samples)")
            })?;
        p.best = fit;
    }
    // Work per base brick under the TF: the profile's predictor, or
    // samples under the TF when there is none (reported, not balanced).
    let source = StoreBricks::open(&args.store)
        .with_context(|| format!("opening store {}", args.store.display()))?;
    let layout = *source.layout();
    let geometry = flexblock_raytrace::VolumeGeometry::centered(layout.dims, layout.spacing);
    let (lo, hi) = source
        .ranges()
        .value_range()
        .filter(|(a, b)| a < b)
        .unwrap_or((0.0, 1.0));
    let tf = flexblock_raytrace::TransferFunction::preset(&args.tf, lo, hi)?;
    let settings = crate::predict::calibration_settings(&geometry);
    let predictor = profile
        .as_ref()
        .map_or(Predictor::Samples, |p| p.best.predictor);
    let weighted = crate::predict::weighted_input(
        &store,
        &source,
        predictor,
        &tf,
        &settings,
        args.wall_grain == WallGrain::Block,
    )?;
    let walls_cost = profile.as_ref().map(CostProfile::cost_model);
    let bench = if args.measure {
        Some(crate::calibrate::Bench::open(
            &args.store,
            &args.tf,
            args.size,
            args.views,
            args.device_memory,
        )?)
    } else {
        None
    };
    // The view predictor over the held-out views of the --views orbit
    // (all of them for --method auto, unless measured), when the profile
    // has a view fit.
    // With --calibrate --measure the refitted profile will have one.
    let viewed =
        profile.as_ref().is_some_and(|p| p.view.is_some()) || (args.calibrate && bench.is_some());
    let scorer = viewed.then(|| {
        let views: Vec<usize> = if auto && !args.measure {
            (0..args.views).collect()
        } else {
            (1..args.views).step_by(2).collect()
        };
        let cameras = views
            .iter()
            .map(|&v| crate::predict::orbit_camera(&geometry, args.views, v))
            .collect();
        crate::predict::ViewScorer::new(&source, &tf, settings, geometry, args.size, cameras)
    });
    let scorer = scorer.transpose()?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.store.join("partitions"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut methods: Vec<String> = args
        .method
        .iter()
        .map(|m| m.trim().to_ascii_lowercase())
        .collect();
    if auto {
        methods = ["grid", "grid-3d", "kd", "slab-kd", "moving-walls"]
            .map(String::from)
            .to_vec();
    } else if methods.iter().any(|m| m == "all") {
        methods = [
            "grid",
            "grid-3d",
            "kd",
            "slab-kd",
            "grouping",
            "moving-walls",
        ]
        .map(String::from)
        .to_vec();
    }
    let cost = CostModel {
        render: args.render,
        composite: args.composite,
        network: args.network,
        combine: if args.composite_max {
            Composite::Max
        } else {
            Composite::Sum
        },
        capacity: args.capacity.unwrap_or(usize::MAX),
        unit: flexblock_partition::partitioners::LoadUnit::Bricks,
    };
    let mut rows = Vec::new();
    let mut trees = Vec::new();
    // (row, tree) of each partition that has a tree: what --measure renders.
    let mut measured_at = Vec::new();
    for m in &methods {
        let eval = |out: Option<&std::path::Path>, axes| {
            evaluate(
                m, args.nodes, &input, &weighted, walls_cost, args, cost, out, axes,
            )
        };
        // Walls in every orientation when the view predictor can tell them
        // apart: the one predicted fastest is kept (and written).
        let mut axes = args.wall_axes.fixed();
        let is_walls = m == "moving-walls" || m == "walls";
        if let (true, WallAxes::Auto, Some(p), Some(sc)) =
            (is_walls, args.wall_axes, &profile, &scorer)
        {
            let best = sc.fastest_walls(p, |a| match eval(None, Some(a)) {
                Ok(Some(Evaluated { tree, .. })) => tree,
                _ => None,
            })?;
            axes = best.map(|b| b.0).or(axes);
        }
        let Some(e) = eval(Some(&out), axes)? else {
            eprintln!(
                "{m}: skipped, {} is not a power of two (slab-kd takes any)",
                args.nodes
            );
            continue;
        };
        let s = &e.stats;
        let mut row = serde_json::json!({
            "method": m, "nodes": args.nodes, "max_bytes": s.max_bytes, "mean_bytes": s.mean_bytes,
            "max_over_mean": s.max_over_mean, "cells": s.cells, "images_per_frame": s.images_per_frame,
            "max_voxels": s.voxels.iter().max(), "idle_nodes": s.voxels.iter().filter(|&&v| v == 0).count(),
            "seconds": e.seconds, "file": e.file,
        });
        if let (Some(r), Some(x)) = (row.as_object_mut(), e.extra.as_object()) {
            r.extend(x.clone());
        }
        if let (Some(t), Some(r)) = (&e.tree, row.as_object_mut()) {
            let w = weighted.node_work(t, args.nodes);
            let mean = w.iter().sum::<u64>() as f64 / args.nodes as f64;
            let max = w.iter().copied().max().unwrap_or(0) as f64;
            let predicted = match &profile {
                Some(p) => p.predict_ms(t, &weighted, args.nodes),
                None => crate::calibrate::predict_wave1(
                    t,
                    &input,
                    args.nodes,
                    args.render,
                    args.network,
                ),
            };
            r.insert(
                "max_over_mean_work".into(),
                serde_json::json!(if mean > 0.0 { max / mean } else { 0.0 }),
            );
            r.insert("work_unit".into(), serde_json::json!(predictor));
            r.insert("predicted_ms".into(), serde_json::json!(predicted));
            r.insert(
                "predicted_by".into(),
                serde_json::json!(if profile.is_some() {
                    "profile"
                } else {
                    "wave-1 constants"
                }),
            );
            // Measured, each view is predicted beside its measurement.
            let view_pred = match (&profile, &scorer, &bench) {
                (Some(p), Some(sc), None) => sc.predict_each(p, t)?,
                _ => None,
            };
            if let Some(v) = &view_pred {
                let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
                r.insert("predicted_view_ms".into(), serde_json::json!(mean));
            }
        }
        if let Some(t) = e.tree {
            measured_at.push((rows.len(), trees.len()));
            trees.push((m.clone(), t));
        }
        rows.push(row);
    }
    // Every partition measured together, in interleaved rounds.
    if let Some(b) = &bench {
        let jobs = MeasureJobs {
            trees: &trees,
            at: &measured_at,
        };
        measure_rows(
            args,
            b,
            &store,
            &input,
            &mut rows,
            jobs,
            &mut profile,
            scorer.as_ref(),
        )?;
    }
    if auto {
        let chosen = choose_auto(&rows)?;
        let (i, runner_up) = chosen;
        let mut row = rows[i].clone();
        let key = if row.get("predicted_view_ms").is_some() {
            "predicted_view_ms"
        } else {
            "predicted_ms"
        };
        let method = row["method"].as_str().unwrap_or_default().to_string();
        if let Some((_, t)) = trees.iter().find(|(m, _)| *m == method) {
            let f = out.join(format!("auto-{}.json", args.nodes));
            write_atomic(&f, &t.to_json()?)?;
            row["file"] = f.display().to_string().into();
        }
        row["auto"] = serde_json::json!({
            "method": method, "predicted_ms": row[key], "predicted_by": key,
            "runner_up": runner_up,
        });
        row["method"] = "auto".into();
        eprintln!(
            "auto: {method} ({} {:.2} ms), runner-up {}",
            key,
            row[key].as_f64().unwrap_or(0.0),
            runner_up
        );
        rows.push(row);
    }
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut series = Vec::new();
        for m in &methods {
            let mut pts = Vec::new();
            for n in [4usize, 8, 16, 32, 64] {
                match evaluate(
                    m,
                    n,
                    &input,
                    &weighted,
                    walls_cost,
                    args,
                    cost,
                    None,
                    args.wall_axes.fixed(),
                ) {
                    Ok(Some(e)) => pts.push((n, e.stats.max_bytes)),
                    Ok(None) => {}
                    // Exactly N cells may not exist in the cut family.
                    Err(e) if args.one_cell_per_node => eprintln!("{m} at {n} nodes: {e}"),
                    Err(e) => return Err(e),
                }
            }
            series.push((m.clone(), pts));
        }
        let title = format!("max data per node: {}", args.store.display());
        crate::report::plot_max_data(&series, dir, &title)?;
        if bench.is_some() {
            crate::report::plot_predicted(
                &rows,
                dir,
                &format!("predicted vs measured, {} nodes", args.nodes),
            )?;
        }
        for (m, t) in &trees {
            crate::report::draw_cuts(&input, t, m, dir)?;
        }
        eprintln!("report in {}", dir.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    print_table(&rows);
    eprintln!("partitions in {}", out.display());
    Ok(())
}

fn print_table(rows: &[serde_json::Value]) {
    eprintln!(
        "{:<12} {:>5} {:>6} {:>14} {:>14} {:>9} {:>7} {:>6} {:>9}",
        "method",
        "nodes",
        "cells",
        "max bytes",
        "mean bytes",
        "max/mean",
        "images",
        "idle",
        "seconds"
    );
    for r in rows {
        eprintln!(
            "{:<12} {:>5} {:>6} {:>14} {:>14.0} {:>9.3} {:>7} {:>6} {:>9.4}",
            r["method"].as_str().unwrap_or(""),
            r["nodes"].as_u64().unwrap_or(0),
            r["cells"].as_u64().unwrap_or(0),
            r["max_bytes"].as_u64().unwrap_or(0),
            r["mean_bytes"].as_f64().unwrap_or(0.0),
            r["max_over_mean"].as_f64().unwrap_or(0.0),
            r["images_per_frame"].as_u64().unwrap_or(0),
            r["idle_nodes"].as_u64().unwrap_or(0),
            r["seconds"].as_f64().unwrap_or(0.0)
        );
    }
}

fn write_atomic(path: &std::path::Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// The calibration partitions: 3D grids of `--calibrate-nodes` nodes
/// (regular grids: their cells' work differs widely, what a fit needs).
pub(crate) fn calibration_trees(
    args: &PartitionArgs,
    input: &PartitionInput<'_>,
) -> Result<Vec<FlexBlockTree>> {
    Ok(args
        .calibrate_nodes
        .iter()
        .map(|&n| Grid { three_d: true }.partition(input, n))
        .collect::<flexblock_partition::Result<Vec<_>>>()?)
}

/// Where `--calibrate` writes the profile.
pub(crate) fn profile_path(args: &PartitionArgs) -> PathBuf {
    args.profile
        .clone()
        .unwrap_or_else(|| args.store.join("cost-profile.json"))
}

/// `--calibrate`: fit the profile from renders of 3D grid partitions.
fn calibrate(args: &PartitionArgs, store: &Store, input: &PartitionInput<'_>) -> Result<()> {
    let bench = crate::calibrate::Bench::open(
        &args.store,
        &args.tf,
        args.size,
        args.views,
        args.device_memory,
    )?;
    let trees = calibration_trees(args, input)?;
    let t0 = Instant::now();
    let (profile, _) = crate::calibrate::calibrate(&bench, store, &trees, &[])?;
    let path = profile_path(args);
    profile.save(&path)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&profile)?);
    } else {
        print_profile(&profile, t0.elapsed().as_secs_f64());
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The profile's fits as a table on stderr.
pub(crate) fn print_profile(profile: &CostProfile, seconds: f64) {
    eprintln!(
        "{:<9} {:>14} {:>14} {:>10} {:>10}",
        "predictor", "ms per image", "ms per unit", "fit err", "held out"
    );
    for f in &profile.fits {
        eprintln!(
            "{:<9} {:>14.4} {:>14.3e} {:>9.1}% {:>9.1}%",
            format!("{:?}", f.predictor).to_lowercase(),
            f.per_image_ms,
            f.per_unit_ms,
            100.0 * f.fit_error,
            100.0 * f.held_out_error
        );
    }
    if let Some(v) = &profile.view {
        eprintln!(
            "view fit: {:.4} ms per image + {:.3e} per pixel + {:.3e} per sample + {:.3e} per lookup + {:.3e} per tile; image error {:.1}% fitted, {:.1}% held out; held-out frames {:.1}% (worst partition {:.1}%); rounds' CV {:.1}% ({} rounds)",
            v.per_image_ms,
            v.per_pixel_ms,
            v.per_sample_ms,
            v.per_lookup_ms,
            v.per_tile_ms,
            100.0 * v.fit_error,
            100.0 * v.held_out_error,
            100.0 * v.held_out_frame_error,
            100.0 * v.worst_partition_error,
            100.0 * v.held_out_cv,
            v.repeats
        );
    }
    eprintln!(
        "kept {:?}; composite {:.3e} ms per pixel; {} views fitted, {} held out; {:.1} s on {}",
        profile.best.predictor,
        profile.composite_ms_per_pixel,
        profile.fit_views,
        profile.held_out_views,
        seconds,
        profile.device
    );
}

/// `--method auto`: the row with the lowest predicted frame time (the view
/// predictor's when there, else the profile's), and the runner-up's method.
fn choose_auto(rows: &[serde_json::Value]) -> Result<(usize, String)> {
    let score = |r: &serde_json::Value| {
        r["predicted_view_ms"]
            .as_f64()
            .or_else(|| r["predicted_ms"].as_f64())
    };
    let mut ranked: Vec<(usize, f64)> = rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| Some((i, score(r)?)))
        .collect();
    ranked.sort_by(|a, b| a.1.total_cmp(&b.1));
    let Some(&(best, _)) = ranked.first() else {
        bail!("--method auto: no partition could be scored");
    };
    let runner_up = ranked
        .get(1)
        .and_then(|&(i, _)| rows[i]["method"].as_str())
        .unwrap_or("none")
        .to_string();
    Ok((best, runner_up))
}

/// `--wall-axes`: moving walls' orientation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WallAxes {
    /// Every orientation, the one the view predictor prefers (without a
    /// view fit: the default).
    Auto,
    /// Stages along z, walls along the longer of x and y.
    Default,
    /// `[stage axis, wall axis]`.
    Fixed([usize; 2]),
}

impl WallAxes {
    /// The orientation when it is fixed (`None`: the default, or chosen by
    /// the view).
    pub fn fixed(self) -> Option<[usize; 2]> {
        match self {
            Self::Fixed(a) => Some(a),
            Self::Auto | Self::Default => None,
        }
    }
}

fn wall_axes_parser(s: &str) -> std::result::Result<WallAxes, String> {
    let axis = |c: char| "xyz".find(c);
    match s {
        "auto" => Ok(WallAxes::Auto),
        "default" => Ok(WallAxes::Default),
        _ => {
            let c: Vec<char> = s.chars().collect();
            match c[..] {
                [a, b] if a != b => match (axis(a), axis(b)) {
                    (Some(a), Some(b)) => Ok(WallAxes::Fixed([a, b])),
                    _ => Err(format!("`{s}`: two of x, y, z, auto or default")),
                },
                _ => Err(format!(
                    "`{s}`: two different letters of x, y, z (stage axis, wall axis; e.g. zx), auto or default"
                )),
            }
        }
    }
}

/// `tile` or `block` (`--wall-grain`).
fn grain_parser(s: &str) -> Result<WallGrain, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "tile" => Ok(WallGrain::Tile),
        "block" => Ok(WallGrain::Block),
        other => Err(format!("`{other}`: tile or block")),
    }
}
