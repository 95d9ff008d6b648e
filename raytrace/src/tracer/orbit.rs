//! Frame sequences over a camera orbit (docs/algorithms.md §10): every frame is
//! traced under max-work and under the schedule planned from the previous
//! frame's cell-tree ([`crate::search::plan`]: peeled, or searched where
//! that is shorter on the tree; frame 0: max-work), and its figures are
//! gathered —
//! rays by type, cell-tree size, fetches under both schedulers and the
//! lower bound; with [`OrbitOptions::bounds`], also the pairwise bound, the
//! exact optimum where A* finds it, same-frame peeling and the headroom
//! captured (docs/algorithms.md §14). The CLI and the benchmark share this loop.

use super::{trace_recursive, Frame, QueueTracer, RayCounts};
use crate::bounds::{headroom_captured, pairwise_bound};
use crate::celltree::optimal_fetches;
use crate::schedule::{MaxWork, Peeled};
use crate::search::{beam_width, plan};
use crate::Result;
use serde::Serialize;

/// One frame's figures.
#[derive(Clone, Debug, Serialize)]
pub struct FrameRow {
    pub frame: u32,
    pub rays: RayCounts,
    pub rays_total: u64,
    pub cell_tree_nodes: usize,
    pub fetches_max_work: u64,
    pub fetches_cell_tree: u64,
    /// `Σ maxGen` of this frame's cell-tree.
    pub fetch_bound: u64,
    /// Peels of this frame's tree (its schedule serves the next frame).
    pub completion_peels: u32,
    pub split_peels: u32,
    /// The next frame's schedule replayed on this frame's tree: fetches
    /// of the plan and of the peeled schedule, whether the searched
    /// schedule was kept, and seconds spent planning.
    pub planned_fetches: u64,
    pub peeled_fetches: u64,
    pub searched: bool,
    pub plan_seconds: f64,
    /// Max-work picks after the previous frame's schedule ran out.
    pub leftover_picks: u32,
    /// Largest pixel difference between the two schedules' images.
    pub schedule_max_diff: f64,
    /// Largest pixel difference to the direct recursive tracer, if run.
    pub recursive_max_diff: Option<f64>,
    /// Seconds of the max-work trace, and of its cell-tree building.
    pub trace_seconds: f64,
    pub tree_seconds: f64,
    /// With [`OrbitOptions::bounds`]: the figures of §14.
    pub bounds: Option<BoundsRow>,
}

/// A frame's fetch bounds and schedules beyond the original (§14), all at
/// a residency of one cell.
#[derive(Clone, Debug, Serialize)]
pub struct BoundsRow {
    /// `Σ maxGen` + the fractional matching of pairwise excesses.
    pub pairwise_bound: u64,
    pub pairs: usize,
    /// Pairs solved exactly (the others count no excess).
    pub pairs_solved: usize,
    /// The fewest fetches of any schedule (A*), when found within the
    /// state budget.
    pub optimum: Option<u64>,
    /// Fetches following this frame's own planned schedule (no lag).
    pub fetches_same_frame: u64,
    /// The best lower bound known: the optimum, else the pairwise bound.
    pub best_bound: u64,
    /// `(max-work − cell-tree) / (max-work − best bound)`, for the
    /// previous-frame schedule and for the same-frame one.
    pub headroom_captured: Option<f64>,
    pub headroom_same_frame: Option<f64>,
}

/// What [`trace_orbit`] computes besides the two schedulers' frames.
#[derive(Clone, Copy, Debug, Default)]
pub struct OrbitOptions {
    /// Also trace each frame with the direct recursive tracer.
    pub verify: bool,
    /// Compute [`BoundsRow`] (one more trace per frame, and searches).
    pub bounds: bool,
    /// States A* may visit per search (the optimum, and each pair).
    pub max_states: usize,
}

impl OrbitOptions {
    /// The state budget used when none is given.
    pub const DEFAULT_STATES: usize = 20_000;
}

/// Trees of at most this many nodes get at least [`SMALL_TREE_STATES`]
/// states for the optimum.
pub const SMALL_TREE: usize = 150;
pub const SMALL_TREE_STATES: usize = 1_000_000;

fn bounds_row(
    tracer: &QueueTracer,
    camera: &crate::Camera,
    mw: &Frame,
    own_schedule: &[u32],
    shown_fetches: u64,
    states: usize,
) -> Result<BoundsRow> {
    let states = if states == 0 {
        OrbitOptions::DEFAULT_STATES
    } else {
        states
    };
    let pair = pairwise_bound(&mw.tree, states);
    // Small trees get a larger budget for the optimum (under a second
    // here), so their best bound is the optimum itself.
    let a_star = if mw.tree.len() <= SMALL_TREE {
        states.max(SMALL_TREE_STATES)
    } else {
        states
    };
    let optimum = optimal_fetches(&mw.tree, a_star);
    let same = tracer.trace(camera, &mut Peeled::new(own_schedule.to_vec()))?;
    let best = optimum.unwrap_or(pair.fetches).max(pair.fetches);
    let captured = |f: u64| headroom_captured(mw.fetches as f64, f as f64, best as f64);
    Ok(BoundsRow {
        pairwise_bound: pair.fetches,
        pairs: pair.pairs,
        pairs_solved: pair.pairs_solved,
        optimum,
        fetches_same_frame: same.fetches,
        best_bound: best,
        headroom_captured: captured(shown_fetches),
        headroom_same_frame: captured(same.fetches),
    })
}

/// The frames of an orbit, with the cell-tree-scheduled frame (max-work on
/// frame 0) handed to `on_frame` for output.
pub fn trace_orbit(
    tracer: &QueueTracer,
    frames: u32,
    deg_per_frame: f32,
    options: OrbitOptions,
    mut on_frame: impl FnMut(&FrameRow, &Frame) -> Result<()>,
) -> Result<Vec<FrameRow>> {
    let mut rows = Vec::new();
    let mut schedule: Option<Vec<u32>> = None;
    for f in 0..frames {
        let camera = tracer.world.camera(f, deg_per_frame);
        let mw = tracer.trace(&camera, &mut MaxWork)?;
        let ct = match schedule.take() {
            Some(s) => Some(tracer.trace(&camera, &mut Peeled::new(s))?),
            None => None,
        };
        let clock = std::time::Instant::now();
        let planned = plan(&mw.tree, beam_width(&mw.tree), tracer.options.capacity);
        let plan_seconds = clock.elapsed().as_secs_f64();
        let peel = &planned.peeling;
        schedule = Some(planned.schedule.clone());
        let shown = ct.as_ref().unwrap_or(&mw);
        let schedule_max_diff = match &ct {
            Some(c) => c.image.compare(&mw.image)?.1,
            None => 0.0,
        };
        let recursive_max_diff = if options.verify {
            let r = trace_recursive(tracer.world, &tracer.grid, &camera, false)?;
            Some(r.image.compare(&mw.image)?.1)
        } else {
            None
        };
        let row = FrameRow {
            frame: f,
            rays: mw.created,
            rays_total: mw.created.total(),
            cell_tree_nodes: mw.tree.len(),
            fetches_max_work: mw.fetches,
            fetches_cell_tree: shown.fetches,
            fetch_bound: mw.tree.fetch_bound(),
            completion_peels: peel.completion_peels,
            split_peels: peel.split_peels,
            planned_fetches: planned.fetches,
            peeled_fetches: planned.peeled_fetches,
            searched: planned.searched,
            plan_seconds,
            leftover_picks: shown.leftover_picks,
            schedule_max_diff,
            recursive_max_diff,
            trace_seconds: mw.seconds,
            tree_seconds: mw.tree_seconds,
            bounds: if options.bounds {
                Some(bounds_row(
                    tracer,
                    &camera,
                    &mw,
                    schedule.as_deref().unwrap_or_default(),
                    shown.fetches,
                    options.max_states,
                )?)
            } else {
                None
            },
        };
        on_frame(&row, shown)?;
        rows.push(row);
    }
    Ok(rows)
}

/// Means over the frames that follow a previous frame (on frame 0 both
/// schedulers are max-work); over all frames when there is only one.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub frames: usize,
    pub mean_fetches_max_work: f64,
    pub mean_fetches_cell_tree: f64,
    pub mean_fetch_bound: f64,
    /// `1 − mean cell-tree / mean max-work` (a ratio of means, so frames
    /// that see no cell do not count as a 100% saving).
    pub mean_reduction: f64,
    /// `mean cell-tree / mean bound − 1`.
    pub mean_over_bound: f64,
    pub mean_rays: f64,
    pub mean_tree_nodes: f64,
    /// Rays traced per second of max-work tracing, over all frames.
    pub rays_per_second: f64,
    /// Share of tracing time spent building cell-trees.
    pub tree_time_share: f64,
    pub mean_split_peels: f64,
    pub mean_completion_peels: f64,
    /// The next frame's schedule replayed on its own tree: the plan's
    /// fetches and the peeled schedule's, the share of frames whose plan
    /// is the searched schedule, and seconds spent planning per frame.
    pub mean_planned_fetches: f64,
    pub mean_peeled_fetches: f64,
    pub searched_share: f64,
    pub mean_plan_seconds: f64,
    pub mean_leftover_picks: f64,
    /// With bounds: means of the pairwise and best bounds, same-frame
    /// fetches, and the headroom captured, as a ratio of means
    /// `(mw − ct) / (mw − best)` (frames with no headroom still count).
    pub mean_pairwise_bound: Option<f64>,
    pub mean_best_bound: Option<f64>,
    pub mean_fetches_same_frame: Option<f64>,
    pub headroom_captured: Option<f64>,
    pub headroom_same_frame: Option<f64>,
}

impl Summary {
    /// Summarizes `rows`.
    pub fn of(rows: &[FrameRow]) -> Self {
        let later: Vec<&FrameRow> = rows.iter().filter(|r| r.frame > 0).collect();
        let set: Vec<&FrameRow> = if later.is_empty() {
            rows.iter().collect()
        } else {
            later
        };
        let n = set.len().max(1) as f64;
        let mean = |f: &dyn Fn(&FrameRow) -> f64| set.iter().map(|r| f(r)).sum::<f64>() / n;
        let seconds: f64 = rows.iter().map(|r| r.trace_seconds).sum();
        let rays: u64 = rows.iter().map(|r| r.rays_total).sum();
        let tree: f64 = rows.iter().map(|r| r.tree_seconds).sum();
        let mut s = Summary {
            frames: set.len(),
            mean_fetches_max_work: mean(&|r| r.fetches_max_work as f64),
            mean_fetches_cell_tree: mean(&|r| r.fetches_cell_tree as f64),
            mean_fetch_bound: mean(&|r| r.fetch_bound as f64),
            mean_reduction: 1.0
                - mean(&|r| r.fetches_cell_tree as f64)
                    / mean(&|r| r.fetches_max_work as f64).max(1e-9),
            mean_over_bound: mean(&|r| r.fetches_cell_tree as f64)
                / mean(&|r| r.fetch_bound as f64).max(1e-9)
                - 1.0,
            mean_rays: mean(&|r| r.rays_total as f64),
            mean_tree_nodes: mean(&|r| r.cell_tree_nodes as f64),
            rays_per_second: rays as f64 / seconds.max(1e-9),
            tree_time_share: tree / seconds.max(1e-9),
            mean_split_peels: mean(&|r| f64::from(r.split_peels)),
            mean_completion_peels: mean(&|r| f64::from(r.completion_peels)),
            mean_planned_fetches: mean(&|r| r.planned_fetches as f64),
            mean_peeled_fetches: mean(&|r| r.peeled_fetches as f64),
            searched_share: mean(&|r| f64::from(u8::from(r.searched))),
            mean_plan_seconds: mean(&|r| r.plan_seconds),
            mean_leftover_picks: mean(&|r| f64::from(r.leftover_picks)),
            mean_pairwise_bound: None,
            mean_best_bound: None,
            mean_fetches_same_frame: None,
            headroom_captured: None,
            headroom_same_frame: None,
        };
        if set.iter().all(|r| r.bounds.is_some()) && !set.is_empty() {
            let b = |f: &dyn Fn(&BoundsRow) -> f64| mean(&|r| r.bounds.as_ref().map_or(0.0, f));
            let (mw, ct) = (s.mean_fetches_max_work, s.mean_fetches_cell_tree);
            let best = b(&|x| x.best_bound as f64);
            let same = b(&|x| x.fetches_same_frame as f64);
            s.mean_pairwise_bound = Some(b(&|x| x.pairwise_bound as f64));
            s.mean_best_bound = Some(best);
            s.mean_fetches_same_frame = Some(same);
            s.headroom_captured = headroom_captured(mw, ct, best);
            s.headroom_same_frame = headroom_captured(mw, same, best);
        }
        s
    }

    /// One line for people.
    pub fn describe(&self) -> String {
        format!(
            "over {} frame(s): fetches max-work {:.1}, cell-tree {:.1} ({:+.1}%), bound {:.1} \
             (cell-tree {:+.1}% over it); {:.0} rays and {:.0} cell-tree nodes per frame \
             ({:.0}x fewer nodes); {:.2} M rays/s; cell-tree building {:.1}% of tracing time",
            self.frames,
            self.mean_fetches_max_work,
            self.mean_fetches_cell_tree,
            -100.0 * self.mean_reduction,
            self.mean_fetch_bound,
            100.0 * self.mean_over_bound,
            self.mean_rays,
            self.mean_tree_nodes,
            self.mean_rays / self.mean_tree_nodes.max(1.0),
            self.rays_per_second / 1e6,
            100.0 * self.tree_time_share,
        ) + &match (self.mean_best_bound, self.headroom_captured) {
            (Some(best), captured) => format!(
                "; best lower bound {best:.1} (pairwise {:.1}), same-frame peeling {:.1}; \
                 headroom captured {} (same-frame {})",
                self.mean_pairwise_bound.unwrap_or(0.0),
                self.mean_fetches_same_frame.unwrap_or(0.0),
                captured.map_or("n/a".into(), |h| format!("{h:.2}")),
                self.headroom_same_frame
                    .map_or("n/a".into(), |h| format!("{h:.2}")),
            ),
            (None, _) => String::new(),
        }
    }
}
