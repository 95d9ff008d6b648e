//! The view-dependent predictor (docs/algorithms.md §18) as `partition` and
//! `render` use it: a partition's frame time for a view from its node
//! images' screen pixels, estimated samples and visible tiles
//! ([`flexblock_engine::view_cost`]) and the profile's [`ViewFit`];
//! the fit itself from calibration renders; and a partition's score over
//! an orbit (the mean of its views), which `--method auto` ranks by.

use anyhow::Result;
use flexblock_engine::nodes::{frame_runs, Partition};
use flexblock_engine::view_cost::{ImageFeatures, ViewCost};
use flexblock_engine::{Frame, NodeFrameStats};
use flexblock_partition::partitioners::{fit_nonneg, CostProfile, FlexBlockTree, ViewFit};
use flexblock_partition::BrickSource;
use flexblock_raytrace::{Camera, Projection, RaycastSettings, TransferFunction, VolumeGeometry};

/// View `i` of an orbit of `views`: elevation alternating above and below
/// (the calibration's and the predictor's views).
pub fn orbit_camera(geometry: &VolumeGeometry, views: usize, i: usize) -> Camera {
    Camera::orbit(
        geometry.center(),
        1.3 * geometry.diagonal(),
        360.0 * i as f32 / views.max(1) as f32 + 11.0,
        if i.is_multiple_of(2) { 25.0 } else { -15.0 },
        Projection::Perspective { fovy_deg: 40.0 },
    )
}

/// The ray-casting settings calibration renders with, and the predictor
/// and partitioners judge work at (half the smallest voxel spacing): one
/// place, so a profile and its predictions agree on the step.
pub fn calibration_settings(geometry: &VolumeGeometry) -> RaycastSettings {
    let mut settings = RaycastSettings::for_spacing(geometry.min_spacing());
    settings.step = 0.5 * geometry.min_spacing();
    settings
}

/// The store's partition input with work per base brick under
/// `predictor` and `tf` at `settings`' step and, with `blocks`, that work
/// spread over the 8³ blocks (walls inside tiles).
pub fn weighted_input<'a>(
    store: &'a flexblock_partition::store::Store,
    source: &dyn BrickSource,
    predictor: flexblock_partition::partitioners::Predictor,
    tf: &TransferFunction,
    settings: &RaycastSettings,
    blocks: bool,
) -> Result<flexblock_partition::partitioners::PartitionInput<'a>> {
    let exponent = settings.step / settings.step_ref;
    let work =
        flexblock_engine::cost::brick_work(source, &store.manifest.bricks, predictor, tf, exponent);
    let input =
        flexblock_partition::partitioners::PartitionInput::from_store(store)?.with_work(work)?;
    if !blocks {
        return Ok(input);
    }
    let (grid, weights) = flexblock_engine::cost::block_weights(source, tf, exponent);
    Ok(input.with_block_weights(grid, &weights)?)
}

/// One node image of a view, as the predictor sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub node: u32,
    pub cells: Vec<u32>,
    pub features: ImageFeatures,
}

impl Image {
    /// The view fit's features: pixels, samples, lookups, tiles.
    pub fn features(&self) -> [f64; 4] {
        self.features.to_array()
    }
}

/// `profile`'s frame time for a view's node `images`, ms (`None`: the
/// profile has no view fit).
pub fn frame_ms(profile: &CostProfile, images: &[Image]) -> Option<f64> {
    let im: Vec<(u32, [f64; 4])> = images.iter().map(|i| (i.node, i.features())).collect();
    profile.predict_view_ms(&im)
}

/// What the predictor needs of a volume and its views.
pub struct ViewScorer {
    cost: ViewCost,
    geometry: VolumeGeometry,
    pub tf: TransferFunction,
    pub settings: RaycastSettings,
    size: (u32, u32),
    pub cameras: Vec<Camera>,
}

impl ViewScorer {
    /// A scorer of `source` under `tf` for `cameras` at `size` (reads the
    /// store's visible data once: [`ViewCost::new`]).
    pub fn new(
        source: &dyn BrickSource,
        tf: &TransferFunction,
        settings: RaycastSettings,
        geometry: VolumeGeometry,
        size: (u32, u32),
        cameras: Vec<Camera>,
    ) -> Result<Self> {
        Ok(Self {
            cost: ViewCost::new(source, tf, &settings, geometry)?,
            geometry,
            tf: tf.clone(),
            settings,
            size,
            cameras,
        })
    }

    /// The node images of `tree` for `camera`, front to back (off-screen
    /// ones included, with no pixels).
    pub fn images(&self, tree: &FlexBlockTree, camera: &Camera) -> Result<Vec<Image>> {
        let frame = Frame {
            camera: *camera,
            tf: &self.tf,
            settings: self.settings,
            width: self.size.0,
            height: self.size.1,
        };
        let runs = frame_runs(&Partition::Tree(tree.clone()), &self.geometry, &frame)?;
        let boxes: Vec<_> = runs.iter().map(|r| r.2.clone()).collect();
        let f = self
            .cost
            .features(camera, self.size.0, self.size.1, &boxes)?;
        Ok(runs
            .into_iter()
            .zip(f)
            .map(|((node, cells, _), features)| Image {
                node,
                cells,
                features,
            })
            .collect())
    }

    /// Predicted frame time of `tree` for each camera, ms (`None`: the
    /// profile has no view fit).
    pub fn predict_each(
        &self,
        profile: &CostProfile,
        tree: &FlexBlockTree,
    ) -> Result<Option<Vec<f64>>> {
        if profile.view.is_none() {
            return Ok(None);
        }
        let mut out = Vec::with_capacity(self.cameras.len());
        for c in &self.cameras {
            out.extend(frame_ms(profile, &self.images(tree, c)?));
        }
        Ok(Some(out))
    }

    /// Moving walls in every orientation ([`MovingWalls::ORIENTATIONS`]),
    /// each tree made by `make` (`None`: not made), scored over the
    /// cameras: the orientation, predicted ms and tree of the fastest.
    /// `None` without a view fit or when no tree was made.
    pub fn fastest_walls(
        &self,
        profile: &CostProfile,
        mut make: impl FnMut([usize; 2]) -> Option<FlexBlockTree>,
    ) -> Result<Option<([usize; 2], f64, FlexBlockTree)>> {
        let mut best: Option<([usize; 2], f64, FlexBlockTree)> = None;
        for axes in flexblock_partition::partitioners::MovingWalls::ORIENTATIONS {
            let Some(tree) = make(axes) else { continue };
            let Some(ms) = self.predict_ms(profile, &tree)? else {
                return Ok(None);
            };
            if best.as_ref().is_none_or(|b| ms < b.1) {
                best = Some((axes, ms, tree));
            }
        }
        Ok(best)
    }

    /// The mean of [`ViewScorer::predict_each`] over the cameras.
    pub fn predict_ms(&self, profile: &CostProfile, tree: &FlexBlockTree) -> Result<Option<f64>> {
        Ok(self
            .predict_each(profile, tree)?
            .map(|v| v.iter().sum::<f64>() / v.len().max(1) as f64))
    }
}

/// One calibration render: its view, the partition, the frame's figures
/// (node images' median times over the repeats) and each image's CV.
pub struct Calibrated<'a> {
    pub view: usize,
    pub tree: &'a FlexBlockTree,
    pub stats: NodeFrameStats,
    pub cvs: Vec<f64>,
}

/// The view fit from calibration renders: node image times against their
/// pixels and estimated samples, fitted on the even views and scored on
/// the odd ones, per image and per frame (with the profile's composite
/// cost per pixel), beside the repeats' CV.
pub fn fit_view(
    scorer: &ViewScorer,
    frames: &[Calibrated<'_>],
    composite_ms_per_pixel: f64,
    repeats: usize,
) -> Result<ViewFit> {
    // Per frame: (node, features, measured ms) of every image on screen.
    let mut per_frame = Vec::with_capacity(frames.len());
    for f in frames {
        let images = scorer.images(f.tree, &scorer.cameras[f.view])?;
        dump_images("calibration", f.view, f.tree, &images, &f.stats)?;
        let mut rows = Vec::new();
        for r in &f.stats.runs {
            if let Some(i) = images.iter().find(|i| i.cells == r.cells) {
                rows.push((r.node, i.features(), r.gpu_ms));
            }
        }
        per_frame.push(rows);
    }
    let pts = |even: bool| -> Vec<(Vec<f64>, f64)> {
        frames
            .iter()
            .zip(&per_frame)
            .filter(|(f, _)| f.view.is_multiple_of(2) == even)
            .flat_map(|(_, rows)| rows.iter().map(|&(_, x, y)| (x.to_vec(), y)))
            .collect()
    };
    let (fit_pts, held) = (pts(true), pts(false));
    // Unweighted: the large images, which make a frame's slowest node,
    // weigh most (weighting by 1 / time lowered the image error and
    // raised the frame error, 15.4 % -> 21.9 % on the uneven volume).
    let c = fit_nonneg(&fit_pts, 4);
    let mut fit = ViewFit {
        per_image_ms: c[0],
        per_pixel_ms: c[1],
        per_sample_ms: c[2],
        per_lookup_ms: c[3],
        per_tile_ms: c[4],
        fit_error: 0.0,
        held_out_error: 0.0,
        held_out_frame_error: 0.0,
        worst_partition_error: 0.0,
        held_out_cv: 0.0,
        repeats,
    };
    let model = fit.clone();
    let err = |p: &[(Vec<f64>, f64)]| -> f64 {
        let v: Vec<f64> = p
            .iter()
            .filter(|q| q.1 > 0.0)
            .map(|q| (model.image_ms(std::array::from_fn(|i| q.0[i])) - q.1).abs() / q.1)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    fit.fit_error = err(&fit_pts);
    fit.held_out_error = err(&held);
    // Frames: the slowest node plus the chain composite, against the
    // computed parallel frame time; per partition, the mean over views.
    let mut by_tree: Vec<(String, Vec<f64>)> = Vec::new();
    let mut cvs = Vec::new();
    for (f, rows) in frames.iter().zip(&per_frame) {
        if f.view.is_multiple_of(2) || f.stats.parallel_gpu_ms <= 0.0 {
            continue;
        }
        cvs.extend(f.cvs.iter().copied());
        let mut nodes: std::collections::BTreeMap<u32, f64> = Default::default();
        let mut pixels = 0.0;
        for &(node, x, _) in rows {
            *nodes.entry(node).or_default() += fit.image_ms(x);
            pixels += x[0];
        }
        let predicted =
            nodes.values().copied().fold(0.0, f64::max) + composite_ms_per_pixel * pixels;
        let e = (predicted - f.stats.parallel_gpu_ms).abs() / f.stats.parallel_gpu_ms;
        match by_tree.iter_mut().find(|t| t.0 == f.tree.made_by) {
            Some(t) => t.1.push(e),
            None => by_tree.push((f.tree.made_by.clone(), vec![e])),
        }
    }
    let means: Vec<f64> = by_tree
        .iter()
        .map(|t| t.1.iter().sum::<f64>() / t.1.len().max(1) as f64)
        .collect();
    fit.held_out_frame_error = means.iter().sum::<f64>() / means.len().max(1) as f64;
    fit.worst_partition_error = means.iter().copied().fold(0.0, f64::max);
    cvs.sort_by(f64::total_cmp);
    fit.held_out_cv = cvs.get(cvs.len() / 2).copied().unwrap_or(0.0);
    Ok(fit)
}

/// With `FLEXBLOCK_VIEW_DUMP=FILE`, appends a JSON line per node image of
/// a rendered view to FILE — its features and measured time — for
/// studying the predictor outside the program (`kind`: calibration or
/// measure).
pub fn dump_images(
    kind: &str,
    view: usize,
    tree: &FlexBlockTree,
    images: &[Image],
    stats: &NodeFrameStats,
) -> Result<()> {
    let Some(path) = std::env::var_os("FLEXBLOCK_VIEW_DUMP") else {
        return Ok(());
    };
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)?;
    for r in &stats.runs {
        if let Some(i) = images.iter().find(|i| i.cells == r.cells) {
            let line = serde_json::json!({
                "kind": kind, "method": tree.made_by, "nodes": tree.node_count(),
                "view": view, "node": r.node, "cells": r.cells, "features": i.features,
                "gpu_ms": r.gpu_ms, "parallel_ms": stats.parallel_gpu_ms,
                "pixels_measured": r.pixels, "samples_measured": r.samples,
                "lookups_measured": r.lookups,
            });
            writeln!(f, "{line}")?;
        }
    }
    Ok(())
}

/// Which partition `--method auto` chose, and why.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AutoChoice {
    pub method: String,
    pub predicted_ms: f64,
    /// `predicted_view_ms` (the view fit over the cameras) or
    /// `predicted_ms` (the profile's view-independent prediction).
    pub predicted_by: &'static str,
    pub runner_up: String,
}

/// `--method auto` for `render --nodes`: every tree method over the store
/// for `nodes` nodes (moving walls on the profile's work, at block grain),
/// each scored by `profile` over `scorer`'s cameras (without a view fit,
/// by its view-independent prediction); the fastest predicted.
pub fn auto_tree(
    store: &flexblock_partition::store::Store,
    source: &dyn BrickSource,
    nodes: usize,
    profile: &CostProfile,
    scorer: &ViewScorer,
    one_cell_per_node: bool,
) -> Result<(FlexBlockTree, AutoChoice)> {
    use flexblock_partition::partitioners::{MovingWalls, PartitionInput, WallGrain};
    let input = PartitionInput::from_store(store)?;
    let weighted = weighted_input(
        store,
        source,
        profile.best.predictor,
        &scorer.tf,
        &scorer.settings,
        true,
    )?;
    let walls = MovingWalls {
        stages: 8,
        spacing: 8,
        cost: profile.cost_model(),
        one_cell_per_node,
        grain: WallGrain::Block,
        axes: None,
    };
    let mut scored: Vec<(String, f64, FlexBlockTree)> = Vec::new();
    let by_view = profile.view.is_some();
    for m in ["grid", "grid-3d", "kd", "slab-kd", "moving-walls"] {
        if m == "kd" && !nodes.is_power_of_two() {
            continue;
        }
        let partition = |axes: Option<[usize; 2]>| -> Result<Option<FlexBlockTree>> {
            let p = crate::partition::tree_partitioner(m, MovingWalls { axes, ..walls })?;
            let data = if m == "moving-walls" {
                &weighted
            } else {
                &input
            };
            Ok(match p.partition(data, nodes) {
                Ok(t) => Some(t),
                Err(e) => {
                    eprintln!("auto: {m} skipped: {e}");
                    None
                }
            })
        };
        // Walls in every orientation: the view tells them apart.
        if m == "moving-walls" && by_view {
            let best = scorer.fastest_walls(profile, |a| partition(Some(a)).ok().flatten())?;
            if let Some((_, ms, tree)) = best {
                scored.push((m.to_string(), ms, tree));
            }
            continue;
        }
        let Some(tree) = partition(None)? else {
            continue;
        };
        let ms = match scorer.predict_ms(profile, &tree)? {
            Some(v) => v,
            None => profile.predict_ms(&tree, &weighted, nodes),
        };
        scored.push((m.to_string(), ms, tree));
    }
    scored.sort_by(|a, b| a.1.total_cmp(&b.1));
    let runner_up = scored.get(1).map_or("none".into(), |s| s.0.clone());
    let Some((method, predicted_ms, tree)) = scored.into_iter().next() else {
        anyhow::bail!("--method auto: no partitioner made a partition for {nodes} nodes");
    };
    Ok((
        tree,
        AutoChoice {
            method,
            predicted_ms,
            predicted_by: if by_view {
                "predicted_view_ms"
            } else {
                "predicted_ms"
            },
            runner_up,
        },
    ))
}
