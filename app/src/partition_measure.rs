//! `flexblock partition --measure` (docs/algorithms.md §13, §18): every
//! partition the command made is rendered on the held-out views in the
//! same interleaved rounds ([`crate::rounds`]), so that their times, and
//! with `--calibrate` the profile they are predicted by, see the host at
//! the same speeds; then each row gets its measured times, the view
//! predictor's error beside the rounds' CV, and the threaded measurement.

use crate::calibrate::{Bench, Measured};
use crate::partition::PartitionArgs;
use crate::predict::{frame_ms, ViewScorer};
use anyhow::Result;
use flexblock_partition::partitioners::{
    CostProfile, FlexBlockTree, Grid, PartitionInput, Partitioner,
};
use flexblock_partition::store::Store;
use std::time::Instant;

/// The partitions to measure: the trees made, and which row each fills.
pub struct MeasureJobs<'a> {
    /// (method, tree) in the order made.
    pub trees: &'a [(String, FlexBlockTree)],
    /// (row index, tree index) of each row with a tree.
    pub at: &'a [(usize, usize)],
}

/// Measures `jobs` and fills their rows. With `--calibrate` the
/// calibration partitions join the rounds, the refitted profile replaces
/// `profile` (and is written), and every row's view prediction is made
/// again from it; with `--drift-reference`, the 8-node 3D grid joins them.
#[allow(clippy::too_many_arguments, reason = "the command's state, once")]
pub fn measure_rows(
    args: &PartitionArgs,
    bench: &Bench,
    store: &Store,
    input: &PartitionInput<'_>,
    rows: &mut [serde_json::Value],
    jobs: MeasureJobs<'_>,
    profile: &mut Option<CostProfile>,
    scorer: Option<&ViewScorer>,
) -> Result<()> {
    let reference = match (args.drift_reference, scorer) {
        (true, Some(_)) => Some(Grid { three_d: true }.partition(input, 8)?),
        _ => None,
    };
    let list: Vec<&FlexBlockTree> = jobs.at.iter().map(|&(_, t)| &jobs.trees[t].1).collect();
    let measured: Vec<Measured> = if args.calibrate {
        let t0 = Instant::now();
        let cal = crate::partition::calibration_trees(args, input)?;
        let also: Vec<&FlexBlockTree> = list.iter().copied().chain(reference.as_ref()).collect();
        let (refit, mut timed) = crate::calibrate::calibrate(bench, store, &cal, &also)?;
        let path = crate::partition::profile_path(args);
        refit.save(&path)?;
        crate::partition::print_profile(&refit, t0.elapsed().as_secs_f64());
        eprintln!("calibrated in the same rounds; wrote {}", path.display());
        *profile = Some(refit);
        let r = reference.as_ref().and_then(|_| timed.pop());
        timed
            .into_iter()
            .map(|t| Measured::from_timed(t, r.as_deref()))
            .collect()
    } else {
        crate::calibrate::measure(bench, &list, reference.as_ref())?
    };
    for (&(row, t), m) in jobs.at.iter().zip(measured) {
        let t = &jobs.trees[t].1;
        let Some(r) = rows[row].as_object_mut() else {
            continue;
        };
        // The prediction of each measured (held-out) view, from the same
        // node images the dump records. Under --measure the scorer's
        // cameras are these views, so this is also `predicted_view_ms`.
        let mut held_out_pred = Vec::new();
        if let Some(sc) = scorer {
            for (v, stats) in &m.frames {
                let images = sc.images(t, &bench.camera(*v))?;
                crate::predict::dump_images("measure", *v, t, &images, stats)?;
                held_out_pred.extend(profile.as_ref().and_then(|p| frame_ms(p, &images)));
            }
        }
        r.insert(
            "parallel_ms_computed".into(),
            serde_json::json!(m.parallel_ms),
        );
        r.insert("measured_serial_ms".into(), serde_json::json!(m.serial_ms));
        r.insert("repeat_cv".into(), serde_json::json!(m.cv));
        if held_out_pred.len() == m.per_view.len() && !held_out_pred.is_empty() {
            let v = &held_out_pred;
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            r.insert("predicted_view_ms".into(), serde_json::json!(mean));
            r.insert("predicted_held_out_ms".into(), serde_json::json!(mean));
            // Per held-out view, then the median over views.
            let mut errs: Vec<f64> = v
                .iter()
                .zip(&m.per_view)
                .filter(|(_, &q)| q > 0.0)
                .map(|(&p, &q)| (p - q) / q)
                .collect();
            errs.sort_by(f64::total_cmp);
            if let Some(&e) = errs.get(errs.len() / 2) {
                r.insert("view_prediction_error".into(), serde_json::json!(e));
            }
            if let (Some(rt), Some(rm), Some(p), Some(sc)) =
                (&reference, &m.reference_per_view, profile.as_ref(), scorer)
            {
                let rp = sc.predict_each(p, rt)?.unwrap_or_default();
                r.extend(drift_corrected(v, &m.per_view, &rp, rm));
            }
        }
        r.extend(parallel_measured(bench, t, args.nodes)?);
    }
    Ok(())
}

/// `parallel_ms_measured`: the nodes on their own threads and devices
/// ([`crate::calibrate::measure_threads`]), when the host has a core per
/// node; else `null` and the reason. Labelled with what shares the cores.
fn parallel_measured(
    bench: &crate::calibrate::Bench,
    tree: &FlexBlockTree,
    nodes: usize,
) -> Result<serde_json::Map<String, serde_json::Value>> {
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let lp = std::env::var("LP_NUM_THREADS").ok();
    let per_node = lp
        .as_deref()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(cores);
    let cpu = bench.device.info().kind == "CPU";
    let mut m = serde_json::Map::new();
    let note = if cpu && nodes * per_node > cores {
        m.insert("parallel_ms_measured".into(), serde_json::Value::Null);
        format!(
            "not measured: {nodes} nodes x {per_node} device threads (LP_NUM_THREADS) > {cores} cores on a CPU device"
        )
    } else {
        let ms = crate::calibrate::measure_threads(bench, tree)?;
        m.insert("parallel_ms_measured".into(), serde_json::json!(ms));
        if cpu {
            format!("measured: {nodes} threads on one CPU device's host ({cores} cores, LP_NUM_THREADS={})", lp.unwrap_or_else(|| "unset".into()))
        } else {
            format!("measured: {nodes} threads, one device each")
        }
    };
    m.insert("parallel_ms_measured_on".into(), note.into());
    Ok(m)
}

/// Per held-out view: the partition's prediction `p` and measurement `m`,
/// the reference's `rp` and `rm` (from the same rounds); the median
/// over views of the reference's error (`reference_drift`) and of the
/// partition's error with the reference's measured-over-predicted ratio
/// applied to its prediction (`view_prediction_error_vs_reference`).
fn drift_corrected(
    p: &[f64],
    m: &[f64],
    rp: &[f64],
    rm: &[f64],
) -> serde_json::Map<String, serde_json::Value> {
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let n = p.len().min(m.len()).min(rp.len()).min(rm.len());
    let ok = |i: &usize| m[*i] > 0.0 && rp[*i] > 0.0 && rm[*i] > 0.0;
    let drift = median((0..n).filter(ok).map(|i| (rm[i] - rp[i]) / rp[i]).collect());
    let corrected = median(
        (0..n)
            .filter(ok)
            .map(|i| (p[i] * rm[i] / rp[i] - m[i]) / m[i])
            .collect(),
    );
    let mut out = serde_json::Map::new();
    out.insert("reference_drift".into(), serde_json::json!(drift));
    out.insert(
        "view_prediction_error_vs_reference".into(),
        serde_json::json!(corrected),
    );
    out.insert(
        "reference_ms".into(),
        serde_json::json!(rm.iter().sum::<f64>() / rm.len().max(1) as f64),
    );
    out
}
