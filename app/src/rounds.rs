//! Interleaved timing rounds for calibration and measurement
//! (docs/algorithms.md §18): every partition's renderer is built at once,
//! every (partition, view) is rendered once untimed, then the whole set is
//! rendered again once per round, view by view and partition by partition
//! within a view, alternating direction each round.
//!
//! Why: this host's speed drifts by tens of percent over minutes, and the
//! same tree and view measured minutes apart in two processes differed by
//! 45 %. Timing partitions one after another, each with back-to-back
//! repeats, read that drift as differences between partitions and as
//! prediction error, and the back-to-back repeats' CV hid it. Rounds give
//! every partition the same mix of the host's speeds, spread each
//! (partition, view)'s repeats over the whole measurement (so their
//! median resists bursts and their CV says how much the host moved), and
//! let a calibration be fitted from renders made beside the ones it
//! predicts.

use crate::calibrate::Bench;
use anyhow::{bail, Context, Result};
use flexblock_engine::{BrickOptions, CompositeMethod, Frame, NodeFrameStats, NodeRenderer};
use flexblock_partition::partitioners::FlexBlockTree;
use std::sync::Arc;

/// One partition to time: its tree and the orbit views it renders.
pub struct Job<'a> {
    pub tree: &'a FlexBlockTree,
    pub views: Vec<usize>,
}

/// One (partition, view) over the rounds: the view, the first round's
/// figures with every node image's time and the frame's parallel and
/// serial times the rounds' medians, and each image's coefficient of
/// variation over the rounds.
pub type Timed = (usize, NodeFrameStats, Vec<f64>);

/// The order a round renders in, as (job, view) given each job's views:
/// view-major, each view's jobs in job order; `reverse` walks it
/// backwards (every other round), so that a drift that is linear over a
/// round falls evenly on early and late entries.
pub fn schedule(jobs: &[&[usize]], reverse: bool) -> Vec<(usize, usize)> {
    let mut views: Vec<usize> = jobs.iter().flat_map(|j| j.iter().copied()).collect();
    views.sort_unstable();
    views.dedup();
    let mut out: Vec<(usize, usize)> = views
        .iter()
        .flat_map(|&v| {
            jobs.iter()
                .enumerate()
                .filter(move |(_, j)| j.contains(&v))
                .map(move |(k, _)| (k, v))
        })
        .collect();
    if reverse {
        out.reverse();
    }
    out
}

impl Bench {
    /// Renders every job's views in `rounds` interleaved rounds after one
    /// untimed round (pools warm, every brick loaded; the device and host
    /// memory are shared out among the jobs' renderers). Per job, per view in the
    /// job's order: [`Timed`].
    pub fn render_rounds(&self, jobs: &[Job<'_>], rounds: usize) -> Result<Vec<Vec<Timed>>> {
        let total = self
            .device_memory
            .unwrap_or(self.device.info().device_local_heap / 2);
        // Device and host memory shared out among the jobs' renderers (the
        // host's staging and read-ahead, too: ten jobs of the default
        // 256 MiB each took 3.2 GB of RSS on a 20 MB store).
        let share = jobs.len().max(1) as u64;
        let options = BrickOptions {
            device_memory: Some(total / share),
            host_memory: (BrickOptions::default().host_memory / share).max(1),
            readers: 2,
            ..BrickOptions::default()
        };
        let mut renderers = Vec::with_capacity(jobs.len());
        let mut made = Ok(());
        for j in jobs {
            match NodeRenderer::new(
                &self.device,
                Arc::clone(&self.source),
                self.geometry,
                options,
                j.tree.clone(),
                CompositeMethod::Chain,
            ) {
                Ok(r) => renderers.push(r),
                Err(e) => {
                    made = Err(anyhow::Error::from(e)).with_context(|| {
                        format!("a renderer for the partition {}", j.tree.made_by)
                    });
                    break;
                }
            }
        }
        let result = made.and_then(|()| self.time_rounds(jobs, &mut renderers, rounds));
        for r in renderers {
            r.destroy(&self.device)?;
        }
        result
    }

    /// The rounds themselves over built renderers (one per job).
    fn time_rounds(
        &self,
        jobs: &[Job<'_>],
        renderers: &mut [NodeRenderer],
        rounds: usize,
    ) -> Result<Vec<Vec<Timed>>> {
        let mut all: Vec<Vec<Vec<NodeFrameStats>>> = jobs
            .iter()
            .map(|j| vec![Vec::new(); j.views.len()])
            .collect();
        let views: Vec<&[usize]> = jobs.iter().map(|j| j.views.as_slice()).collect();
        for round in 0..=rounds.max(1) {
            for (k, v) in schedule(&views, round % 2 == 0) {
                let frame = Frame {
                    camera: self.camera(v),
                    tf: &self.tf,
                    settings: self.settings,
                    width: self.size.0,
                    height: self.size.1,
                };
                let stats = renderers[k].render(&self.device, &frame)?.1;
                // Round 0 is untimed: pools warm, every brick loaded.
                if round > 0 {
                    let at = jobs[k].views.iter().position(|&w| w == v).unwrap_or(0);
                    all[k][at].push(stats);
                }
            }
        }
        jobs.iter()
            .zip(all)
            .map(|(j, per_view)| {
                j.views
                    .iter()
                    .zip(per_view)
                    .map(|(&v, s)| {
                        let (stats, cvs) = median_stats(s)?;
                        Ok((v, stats, cvs))
                    })
                    .collect()
            })
            .collect()
    }
}

/// The median of `xs` (not empty).
fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// Repeats of one view as one: the first's figures with every image's
/// time, and the parallel and serial frame times, the repeats' medians;
/// and each image's coefficient of variation over the repeats.
fn median_stats(all: Vec<NodeFrameStats>) -> Result<(NodeFrameStats, Vec<f64>)> {
    let first = all.first().cloned().context("no repeat")?;
    if all.iter().any(|s| s.runs.len() != first.runs.len()) {
        bail!("the repeats of a view rendered different images");
    }
    let mut out = first;
    let mut cvs = Vec::with_capacity(out.runs.len());
    for (k, run) in out.runs.iter_mut().enumerate() {
        let xs: Vec<f64> = all.iter().map(|s| s.runs[k].gpu_ms).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        cvs.push(if mean > 0.0 { var.sqrt() / mean } else { 0.0 });
        run.gpu_ms = median(xs);
    }
    out.parallel_gpu_ms = median(all.iter().map(|s| s.parallel_gpu_ms).collect());
    out.serial_gpu_ms = median(all.iter().map(|s| s.serial_gpu_ms).collect());
    Ok((out, cvs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_visits_every_job_view_once_view_by_view() {
        let jobs: [&[usize]; 2] = [&[0, 1, 2, 3], &[1, 3]];
        let fwd = schedule(&jobs, false);
        assert_eq!(fwd, vec![(0, 0), (0, 1), (1, 1), (0, 2), (0, 3), (1, 3)]);
        let mut back = schedule(&jobs, true);
        back.reverse();
        assert_eq!(back, fwd);
    }
}
