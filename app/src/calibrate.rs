//! `flexblock partition --calibrate` and `--measure` (docs/algorithms.md §13):
//! render a store over render nodes for a set of orbit views and read the
//! GPU timestamps. Calibration fits, per predictor of work (tiles,
//! non-empty voxels, samples under the TF), render time per node image as
//! `a + b·work` on half the views and scores it on the other half; the
//! predictor with the lowest held-out error is kept in a versioned profile
//! with the compositing time per pixel. Measuring renders partitions on
//! the held-out views and reports their parallel frame times (computed
//! from the measured per-node times on one device) and, with every node on
//! its own thread and device, the measured one. Calibration and
//! measurement time their partitions together, in interleaved rounds
//! ([`crate::rounds`]).

use crate::rounds::{Job, Timed};
use anyhow::{bail, Context, Result};
use flexblock_cluster::{barrier, composite, Composition, Exchange, ThreadTransport, Transport};
use flexblock_engine::{
    cost::brick_work, BrickOptions, Device, DeviceOptions, Frame, NodeFrameStats, NodeRenderer,
};
use flexblock_partition::partitioners::{
    fit_line, relative_error, CostProfile, Fit, FlexBlockTree, PartitionInput, Predictor,
    PROFILE_FORMAT, PROFILE_VERSION,
};
use flexblock_partition::store::{Store, StoreBricks};
use flexblock_partition::{BaseBrick, Box3, BrickSource};
use flexblock_raytrace::{Camera, RaycastSettings, TransferFunction, VolumeGeometry};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// A store opened for rendering views over nodes.
pub struct Bench {
    pub device: Device,
    pub source: Arc<dyn BrickSource>,
    pub geometry: VolumeGeometry,
    pub tf: TransferFunction,
    pub settings: RaycastSettings,
    pub size: (u32, u32),
    pub views: usize,
    pub device_memory: Option<u64>,
}

impl Bench {
    /// Opens `store` with the preset `tf` over its value range.
    pub fn open(
        store: &std::path::Path,
        tf: &str,
        size: (u32, u32),
        views: usize,
        device_memory: Option<u64>,
    ) -> Result<Self> {
        if views < 2 {
            bail!("--views must be at least 2 (half fit, half held out)");
        }
        let source: Arc<dyn BrickSource> = Arc::new(
            StoreBricks::open(store)
                .with_context(|| format!("opening store {}", store.display()))?,
        );
        let layout = *source.layout();
        let geometry = VolumeGeometry::centered(layout.dims, layout.spacing);
        let (lo, hi) = source
            .ranges()
            .value_range()
            .filter(|(a, b)| a < b)
            .unwrap_or((0.0, 1.0));
        let tf = TransferFunction::preset(tf, lo, hi)?;
        let settings = crate::predict::calibration_settings(&geometry);
        let device = Device::new(&DeviceOptions::from_env())?;
        Ok(Self {
            device,
            source,
            geometry,
            tf,
            settings,
            size,
            views,
            device_memory,
        })
    }

    /// View `i`: an orbit, elevation alternating above and below.
    pub fn camera(&self, i: usize) -> Camera {
        crate::predict::orbit_camera(&self.geometry, self.views, i)
    }

    /// The predictor's scorer for views `views` of this bench's orbit.
    pub fn scorer(&self, views: impl Iterator<Item = usize>) -> Result<crate::predict::ViewScorer> {
        crate::predict::ViewScorer::new(
            self.source.as_ref(),
            &self.tf,
            self.settings,
            self.geometry,
            self.size,
            views.map(|v| self.camera(v)).collect(),
        )
    }

    /// Work of each base brick under `p` and this bench's TF.
    pub fn work(&self, bricks: &[BaseBrick], p: Predictor) -> Vec<u64> {
        let exponent = self.settings.step / self.settings.step_ref;
        brick_work(self.source.as_ref(), bricks, p, &self.tf, exponent)
    }
}

/// Timed rounds ([`crate::rounds`]) of every calibration and measurement
/// view: each (partition, view) is timed this many times, a round apart.
pub const ROUNDS: usize = 3;

/// Sum of `work` over the base bricks whose tiles meet one of `cells`.
fn run_work(bricks: &[BaseBrick], work: &[u64], tile: u32, cells: &[Box3]) -> u64 {
    bricks
        .iter()
        .zip(work)
        .filter(|(b, _)| {
            let lo = b.tile.map(|v| v * tile);
            let t = Box3::new(lo, std::array::from_fn(|a| lo[a] + tile));
            cells.iter().any(|c| !c.intersect(&t).is_empty())
        })
        .map(|(_, &w)| w)
        .sum()
}

/// The held-out views of `bench`'s orbit (the odd ones).
pub fn held_out_views(bench: &Bench) -> Vec<usize> {
    (1..bench.views).step_by(2).collect()
}

/// Fits the profile of `bench` from renders of `trees` (partitions whose
/// cells span a wide range of work): even views fit, odd views score.
/// `also` are rendered on the held-out views in the same rounds (so that
/// the fit and their times see the host alike); their timings are
/// returned, in order.
pub fn calibrate(
    bench: &Bench,
    store: &Store,
    trees: &[FlexBlockTree],
    also: &[&FlexBlockTree],
) -> Result<(CostProfile, Vec<Vec<Timed>>)> {
    let bricks = &store.manifest.bricks;
    let tile = store.manifest.brick_size;
    let jobs: Vec<Job<'_>> = trees
        .iter()
        .map(|tree| Job {
            tree,
            views: (0..bench.views).collect(),
        })
        .chain(also.iter().map(|&tree| Job {
            tree,
            views: held_out_views(bench),
        }))
        .collect();
    let mut timed = bench.render_rounds(&jobs, ROUNDS)?;
    let others = timed.split_off(trees.len());
    let mut frames = Vec::new();
    let mut calibrated = Vec::new();
    for (tree, per_view) in trees.iter().zip(timed) {
        for (v, s, cvs) in per_view {
            frames.push((v, s.clone(), tree));
            calibrated.push(crate::predict::Calibrated {
                view: v,
                tree,
                stats: s,
                cvs,
            });
        }
    }
    let works: HashMap<Predictor, Vec<u64>> = Predictor::ALL
        .iter()
        .map(|&p| (p, bench.work(bricks, p)))
        .collect();
    let mut fits = Vec::new();
    for p in Predictor::ALL {
        let w = &works[&p];
        let mut fit_pts = Vec::new();
        let mut held = Vec::new();
        for (v, stats, tree) in &frames {
            for r in &stats.runs {
                let cells: Vec<Box3> = r
                    .cells
                    .iter()
                    .map(|&c| tree.cells[c as usize].bounds)
                    .collect();
                let x = run_work(bricks, w, tile, &cells) as f64;
                if std::env::var_os("FLEXBLOCK_CALIBRATION_DUMP").is_some() {
                    eprintln!(
                        "RUN {p:?} {v} {x} {} {} {}",
                        r.pixels,
                        r.gpu_ms,
                        r.cells.len()
                    );
                }
                if v.is_multiple_of(2) {
                    fit_pts.push((x, r.gpu_ms));
                } else {
                    held.push((x, r.gpu_ms));
                }
            }
        }
        let (a, b) = fit_line(&fit_pts);
        fits.push(Fit {
            predictor: p,
            per_image_ms: a,
            per_unit_ms: b,
            fit_error: relative_error(&fit_pts, (a, b)),
            held_out_error: relative_error(&held, (a, b)),
        });
    }
    let best = fits
        .iter()
        .min_by(|a, b| a.held_out_error.total_cmp(&b.held_out_error))
        .cloned()
        .context("no predictor")?;
    let (mut ms, mut px, mut runs, mut run_px) = (0.0, 0u64, 0usize, 0u64);
    for (_, s, _) in &frames {
        ms += s.composite.gpu_ms.unwrap_or(0.0);
        px += s.composite.pixels;
        runs += s.runs.len();
        run_px += s.runs.iter().map(|r| r.pixels).sum::<u64>();
    }
    let composite_ms_per_pixel = if px > 0 { ms / px as f64 } else { 0.0 };
    let view = crate::predict::fit_view(
        &bench.scorer(0..bench.views)?,
        &calibrated,
        composite_ms_per_pixel,
        ROUNDS,
    )?;
    let profile = CostProfile {
        format: PROFILE_FORMAT.into(),
        version: PROFILE_VERSION,
        device: bench.device.info().name.clone(),
        store: bench.source.describe(),
        transfer_function: bench.tf.name.clone(),
        best,
        fits,
        composite_ms_per_pixel,
        mean_image_pixels: if runs > 0 {
            run_px as f64 / runs as f64
        } else {
            0.0
        },
        transfer_ms_per_image: 0.0,
        fit_views: bench.views.div_ceil(2),
        held_out_views: bench.views / 2,
        view: Some(view),
    };
    Ok((profile, others))
}

/// What `--measure` found for one partition on the held-out views.
#[derive(Clone, Debug)]
pub struct Measured {
    /// Mean over the views of the computed parallel GPU frame time (the
    /// median of the repeats), and of the serial one, ms.
    pub parallel_ms: f64,
    pub serial_ms: f64,
    /// Each view's computed parallel time, in view order.
    pub per_view: Vec<f64>,
    /// Median CV of a node image's time over the repeats.
    pub cv: f64,
    /// Each view rendered: its index and figures.
    pub frames: Vec<(usize, NodeFrameStats)>,
    /// With a reference partition: its computed parallel time per view,
    /// rendered right after the partition's.
    pub reference_per_view: Option<Vec<f64>>,
}

impl Measured {
    /// A partition's held-out views' timings as measured; `reference`:
    /// the reference partition's, from the same rounds.
    pub fn from_timed(frames: Vec<Timed>, reference: Option<&[Timed]>) -> Self {
        let n = frames.len().max(1) as f64;
        let per_view: Vec<f64> = frames.iter().map(|(_, s, _)| s.parallel_gpu_ms).collect();
        let mut cvs: Vec<f64> = frames
            .iter()
            .flat_map(|(_, _, c)| c.iter().copied())
            .collect();
        cvs.sort_by(f64::total_cmp);
        Self {
            parallel_ms: per_view.iter().sum::<f64>() / n,
            serial_ms: frames.iter().map(|(_, s, _)| s.serial_gpu_ms).sum::<f64>() / n,
            per_view,
            cv: cvs.get(cvs.len() / 2).copied().unwrap_or(0.0),
            frames: frames.into_iter().map(|(v, s, _)| (v, s)).collect(),
            reference_per_view: reference
                .map(|r| r.iter().map(|(_, s, _)| s.parallel_gpu_ms).collect()),
        }
    }
}

/// `trees` rendered on the held-out (odd) views in [`ROUNDS`] interleaved
/// rounds; with a `reference`, it too, in the same rounds (so that all see
/// the host at the same speeds).
pub fn measure(
    bench: &Bench,
    trees: &[&FlexBlockTree],
    reference: Option<&FlexBlockTree>,
) -> Result<Vec<Measured>> {
    let jobs: Vec<Job<'_>> = trees
        .iter()
        .copied()
        .chain(reference)
        .map(|tree| Job {
            tree,
            views: held_out_views(bench),
        })
        .collect();
    let mut timed = bench.render_rounds(&jobs, ROUNDS)?;
    let reference = reference.and_then(|_| timed.pop());
    Ok(timed
        .into_iter()
        .map(|t| Measured::from_timed(t, reference.as_deref()))
        .collect())
}

/// Mean frame time of `tree` over the held-out (odd) views with every
/// node on its own thread and its own Vulkan device, node images read back
/// and composited on the host by binary swap (as ranks do, over a thread
/// transport) — *measured*, ms, from the moment all nodes start a view to
/// the composite on node 0. Each view is rendered once untimed (pools
/// warm). On a CPU device the nodes share the host's cores: meaningful
/// while nodes × `LP_NUM_THREADS` ≤ cores.
pub fn measure_threads(bench: &Bench, tree: &FlexBlockTree) -> Result<f64> {
    let n = tree.node_count().max(1);
    let cameras: Vec<Camera> = (1..bench.views)
        .step_by(2)
        .map(|v| bench.camera(v))
        .collect();
    let (source, geometry, tf, settings) =
        (&bench.source, bench.geometry, &bench.tf, bench.settings);
    let (size, device_memory) = (bench.size, bench.device_memory);
    let results = ThreadTransport::run(n, |t| -> Result<Vec<f64>> {
        let device = Device::new(&DeviceOptions::from_env())?;
        let options = BrickOptions {
            device_memory,
            readers: 2,
            ..BrickOptions::default()
        };
        let rank = t.rank();
        let mut node = NodeRenderer::for_node(
            &device,
            Arc::clone(source),
            geometry,
            options,
            tree.clone(),
            rank as u32,
        )?;
        let result = (|| -> Result<Vec<f64>> {
            let mut times = Vec::new();
            for camera in &cameras {
                let frame = Frame {
                    camera: *camera,
                    tf,
                    settings,
                    width: size.0,
                    height: size.1,
                };
                node.render_own(&device, &frame)?;
                barrier(t)?;
                let start = Instant::now();
                let own = node.render_own(&device, &frame)?;
                let job = Composition {
                    width: size.0,
                    height: size.1,
                    owners: own.owners.iter().map(|&o| o as usize).collect(),
                };
                let pieces = crate::ranks::pieces(&own)?;
                composite(t, &job, pieces, Exchange::Swap)?;
                times.push(start.elapsed().as_secs_f64() * 1e3);
            }
            Ok(times)
        })();
        node.destroy(&device)?;
        result
    });
    let mut first = None;
    for (r, res) in results.into_iter().enumerate() {
        let times = match res {
            Ok(t) => t.with_context(|| format!("node {r} on its own thread"))?,
            Err(_) => bail!("node {r} on its own thread panicked"),
        };
        first.get_or_insert(times);
    }
    let times = first.unwrap_or_default();
    Ok(times.iter().sum::<f64>() / times.len().max(1) as f64)
}

/// Predicted frame time without a profile: the wave-1 cost model's
/// constants (`R` per brick on the fullest node, `X` per extra cell), ms.
pub fn predict_wave1(
    tree: &FlexBlockTree,
    input: &PartitionInput<'_>,
    nodes: usize,
    render_s: f64,
    network_s: f64,
) -> f64 {
    let max = input.node_work(tree, nodes).into_iter().max().unwrap_or(0);
    (render_s * max as f64 + network_s * (tree.cells.len() as f64 - 1.0).max(0.0)) * 1e3
}
