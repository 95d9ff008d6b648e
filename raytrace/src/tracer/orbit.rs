//! Frame sequences over a camera orbit (ALGORITHMS.md §10): every frame is
//! traced under max-work and under the schedule peeled from the previous
//! frame's cell-tree (frame 0: max-work), and its figures are gathered —
//! rays by type, cell-tree size, fetches under both schedulers and the
//! lower bound. The CLI and the benchmark share this loop.

use super::{trace_recursive, Frame, QueueTracer, RayCounts};
use crate::schedule::{MaxWork, Peeled};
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
    /// Max-work picks after the previous frame's schedule ran out.
    pub leftover_picks: u32,
    /// Largest pixel difference between the two schedules' images.
    pub schedule_max_diff: f64,
    /// Largest pixel difference to the direct recursive tracer, if run.
    pub recursive_max_diff: Option<f64>,
    /// Seconds of the max-work trace, and of its cell-tree building.
    pub trace_seconds: f64,
    pub tree_seconds: f64,
}

/// The frames of an orbit, with the cell-tree-scheduled frame (max-work on
/// frame 0) handed to `on_frame` for output.
pub fn trace_orbit(
    tracer: &QueueTracer,
    frames: u32,
    deg_per_frame: f32,
    verify: bool,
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
        let peel = mw.tree.peel();
        schedule = Some(peel.schedule);
        let shown = ct.as_ref().unwrap_or(&mw);
        let schedule_max_diff = match &ct {
            Some(c) => c.image.compare(&mw.image)?.1,
            None => 0.0,
        };
        let recursive_max_diff = if verify {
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
            leftover_picks: shown.leftover_picks,
            schedule_max_diff,
            recursive_max_diff,
            trace_seconds: mw.seconds,
            tree_seconds: mw.tree_seconds,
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
    pub mean_leftover_picks: f64,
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
        Summary {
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
            mean_leftover_picks: mean(&|r| f64::from(r.leftover_picks)),
        }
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
        )
    }
}
