//! The measured cost model (docs/algorithms.md §13): a versioned profile that
//! `flexblock partition --calibrate` fits from GPU timestamps and the
//! partitioners read. Render time of one node image is predicted as
//! `per_image_ms + per_unit_ms · work`, where work is the chosen
//! [`Predictor`] summed over the base bricks the image's cells meet;
//! compositing as `composite_ms_per_pixel` per pixel of a step.

use super::{CostModel, FlexBlockTree, LoadUnit, PartitionInput};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `format` of cost profiles.
pub const PROFILE_FORMAT: &str = "flexblock-cost-profile";
/// The profile version this code writes and reads (2: the view fit has
/// lookups, and its samples come from the blocks' voxel opacities, so a
/// version-1 view fit does not fit version-2 features).
pub const PROFILE_VERSION: u32 = 2;

/// What a unit of render work counts, per base brick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Predictor {
    /// 1 per brick with data.
    Tiles,
    /// Non-empty voxels of the brick.
    Voxels,
    /// Voxels of the brick's 8³ blocks that are not transparent under the
    /// transfer function (the samples a ray can take there).
    Samples,
}

impl Predictor {
    /// Every predictor, in a fixed order.
    pub const ALL: [Predictor; 3] = [Predictor::Tiles, Predictor::Voxels, Predictor::Samples];
}

/// How well a predictor did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    pub predictor: Predictor,
    pub per_image_ms: f64,
    pub per_unit_ms: f64,
    /// Mean |predicted − measured| / measured over the images of the
    /// views it was fitted on, and over held-out views.
    pub fit_error: f64,
    pub held_out_error: f64,
}

/// The view-dependent fit: a node image's time from what a view makes of
/// it, known before rendering (`engine::view_cost`): `per_image_ms +
/// per_pixel_ms · pixels + per_sample_ms · samples + per_lookup_ms ·
/// lookups + per_tile_ms · tiles` (estimated samples and lookups of the
/// image's rays; visible data tiles met).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewFit {
    pub per_image_ms: f64,
    pub per_pixel_ms: f64,
    pub per_sample_ms: f64,
    /// Per lookup of the image's rays: a jump over skipped space or a
    /// run of samples (profiles before it have none: 0).
    #[serde(default)]
    pub per_lookup_ms: f64,
    /// Per visible data tile the image's cells meet (profiles before it
    /// have none: 0).
    #[serde(default)]
    pub per_tile_ms: f64,
    /// Mean |predicted − measured| / measured per node image, on the
    /// views fitted and on the held-out views.
    pub fit_error: f64,
    pub held_out_error: f64,
    /// The same for whole frames (the slowest node plus the composite,
    /// against the computed parallel frame time) on the held-out views,
    /// the mean over partitions and views, and the worst partition's mean.
    pub held_out_frame_error: f64,
    pub worst_partition_error: f64,
    /// Median coefficient of variation of a node image's time over the
    /// repeats of a held-out view (what the errors can be judged against).
    pub held_out_cv: f64,
    /// Timed repeats per view.
    pub repeats: usize,
}

impl ViewFit {
    /// Predicted time of one node image from its features `[pixels,
    /// samples, lookups, tiles]`, ms.
    pub fn image_ms(&self, [pixels, samples, lookups, tiles]: [f64; 4]) -> f64 {
        self.per_image_ms
            + self.per_pixel_ms * pixels
            + self.per_sample_ms * samples
            + self.per_lookup_ms * lookups
            + self.per_tile_ms * tiles
    }

    /// The coefficients: the one per image, then those of the features in
    /// the order [`ViewFit::image_ms`] takes them.
    pub fn coefficients(&self) -> [f64; 5] {
        [
            self.per_image_ms,
            self.per_pixel_ms,
            self.per_sample_ms,
            self.per_lookup_ms,
            self.per_tile_ms,
        ]
    }
}

/// A calibrated profile.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CostProfile {
    pub format: String,
    pub version: u32,
    /// The device the times were measured on.
    pub device: String,
    /// The store and transfer function they were measured with.
    pub store: String,
    pub transfer_function: String,
    /// The kept predictor (lowest held-out error) and its fit.
    pub best: Fit,
    /// Every predictor tried.
    pub fits: Vec<Fit>,
    /// GPU time per pixel of a compositing step, ms.
    pub composite_ms_per_pixel: f64,
    /// Mean pixels per node image in the calibration (for predictions
    /// without a view).
    pub mean_image_pixels: f64,
    /// Time to move one node image between nodes, ms: not measurable on
    /// one device (no transfer happens); 0 unless measured across ranks.
    pub transfer_ms_per_image: f64,
    /// Views fitted on and scored on.
    pub fit_views: usize,
    pub held_out_views: usize,
    /// The view-dependent fit (profiles before it have none).
    #[serde(default)]
    pub view: Option<ViewFit>,
}

impl CostProfile {
    /// Reads and checks a profile; errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::Invalid(format!("{name}: cannot read the cost profile: {e}")))?;
        let p: CostProfile = serde_json::from_str(&text)
            .map_err(|e| Error::Invalid(format!("{name}: not a cost profile: {e}")))?;
        if p.format != PROFILE_FORMAT || p.version != PROFILE_VERSION {
            return Err(Error::Invalid(format!(
                "{name}: format `{}` version {} (expected `{PROFILE_FORMAT}` {PROFILE_VERSION}; make a new one with `flexblock partition --store STORE --calibrate`)",
                p.format, p.version
            )));
        }
        let mut finite = vec![
            p.best.per_image_ms,
            p.best.per_unit_ms,
            p.composite_ms_per_pixel,
            p.mean_image_pixels,
            p.transfer_ms_per_image,
        ];
        if let Some(v) = &p.view {
            finite.extend(v.coefficients());
        }
        if finite.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err(Error::Invalid(format!(
                "{name}: times must be finite and not negative"
            )));
        }
        Ok(p)
    }

    /// Writes the profile (atomically: a temporary file, then a rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Invalid(format!("cost profile: {e}")))?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    }

    /// The DP cost model in work units: `R` per unit of work (seconds),
    /// `X` per image (the composite step of a mean image plus transfer),
    /// `L` unused (a cell is one image). The fixed time per image is paid
    /// by every node in parallel, once per frame: a constant the DP can
    /// leave out.
    pub fn cost_model(&self) -> CostModel {
        CostModel {
            render: self.best.per_unit_ms * 1e-3,
            composite: 0.0,
            network: (self.composite_ms_per_pixel * self.mean_image_pixels
                + self.transfer_ms_per_image)
                * 1e-3,
            unit: LoadUnit::Work,
            ..CostModel::default()
        }
    }

    /// Predicted frame time of one view from its node images — `(node,
    /// [pixels, samples, lookups, tiles])` each — with the view fit: the
    /// slowest node's images plus a chain composite of every image's
    /// pixels, ms. `None` without a view fit.
    pub fn predict_view_ms(&self, images: &[(u32, [f64; 4])]) -> Option<f64> {
        let v = self.view.as_ref()?;
        let mut per_node: std::collections::BTreeMap<u32, f64> = Default::default();
        let mut pixels = 0.0;
        for &(node, x) in images {
            *per_node.entry(node).or_default() += v.image_ms(x);
            pixels += x[0];
        }
        let slowest = per_node.values().copied().fold(0.0, f64::max);
        Some(slowest + self.composite_ms_per_pixel * pixels)
    }

    /// Predicted frame time of `tree` on its own devices, ms: the slowest
    /// node (`per_image_ms` per cell plus its work) plus a chain composite
    /// of one mean image per cell. `input.work` must be in this profile's
    /// predictor.
    pub fn predict_ms(
        &self,
        tree: &FlexBlockTree,
        input: &PartitionInput<'_>,
        nodes: usize,
    ) -> f64 {
        let work = input.node_work(tree, nodes);
        let mut cells = vec![0usize; nodes];
        for c in &tree.cells {
            if let Some(n) = cells.get_mut(c.node as usize) {
                *n += 1;
            }
        }
        let slowest = work
            .iter()
            .zip(&cells)
            .filter(|(_, &c)| c > 0)
            .map(|(&w, &c)| c as f64 * self.best.per_image_ms + w as f64 * self.best.per_unit_ms)
            .fold(0.0, f64::max);
        slowest
            + tree.cells.len() as f64
                * (self.composite_ms_per_pixel * self.mean_image_pixels
                    + self.transfer_ms_per_image)
    }
}

/// Least squares of `y ≈ a + b·x` over `(x, y)`; `b ≥ 0`, `a ≥ 0` (a fit
/// that wants a negative term is refitted without it).
pub fn fit_line(points: &[(f64, f64)]) -> (f64, f64) {
    let n = points.len() as f64;
    if points.is_empty() {
        return (0.0, 0.0);
    }
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x, b + y));
    let (mx, my) = (sx / n, sy / n);
    let sxx: f64 = points.iter().map(|&(x, _)| (x - mx) * (x - mx)).sum();
    let sxy: f64 = points.iter().map(|&(x, y)| (x - mx) * (y - my)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let a = my - b * mx;
    if b < 0.0 {
        return (my.max(0.0), 0.0);
    }
    if a < 0.0 {
        // Through the origin.
        let sxx0: f64 = points.iter().map(|&(x, _)| x * x).sum();
        let sxy0: f64 = points.iter().map(|&(x, y)| x * y).sum();
        return (
            0.0,
            if sxx0 > 0.0 {
                (sxy0 / sxx0).max(0.0)
            } else {
                0.0
            },
        );
    }
    (a, b)
}

/// Least squares of `y ≈ c₀ + c₁·x₁ + c₂·x₂` over `(x₁, x₂, y)` with
/// every `cᵢ ≥ 0` ([`fit_nonneg`] with two terms).
pub fn fit_plane(points: &[([f64; 2], f64)]) -> [f64; 3] {
    let pts: Vec<(Vec<f64>, f64)> = points.iter().map(|p| (p.0.to_vec(), p.1)).collect();
    let c = fit_nonneg(&pts, 2);
    [c[0], c[1], c[2]]
}

/// Least squares of `y ≈ c₀ + Σ cᵢ·xᵢ` over points `(x, y)` with `terms`
/// values each and every `cᵢ ≥ 0`: of the fits on each subset of the terms
/// (the intercept one of them), the non-negative one with the smallest
/// squared error — an exact non-negative least squares for a few terms.
/// Returns `terms + 1` coefficients, the intercept first.
pub fn fit_nonneg(points: &[(Vec<f64>, f64)], terms: usize) -> Vec<f64> {
    let k = terms + 1;
    let col = |t: usize, p: &(Vec<f64>, f64)| if t == 0 { 1.0 } else { p.0[t - 1] };
    let mut best: Option<(f64, Vec<f64>)> = None;
    for mask in 1u32..(1 << k) {
        let used: Vec<usize> = (0..k).filter(|&t| mask >> t & 1 == 1).collect();
        let n = used.len();
        // Normal equations, solved by Gauss-Jordan elimination.
        let mut m = vec![vec![0.0f64; n + 1]; n];
        for p in points {
            for (i, &ti) in used.iter().enumerate() {
                for (j, &tj) in used.iter().enumerate() {
                    m[i][j] += col(ti, p) * col(tj, p);
                }
                m[i][n] += col(ti, p) * p.1;
            }
        }
        let mut ok = true;
        for i in 0..n {
            let piv = (i..n)
                .max_by(|&a, &b| m[a][i].abs().total_cmp(&m[b][i].abs()))
                .unwrap_or(i);
            m.swap(i, piv);
            if m[i][i].abs() < 1e-300 {
                ok = false;
                break;
            }
            let pivot = m[i].clone();
            for (r, row) in m.iter_mut().enumerate() {
                if r != i {
                    let f = row[i] / pivot[i];
                    for (x, p) in row.iter_mut().zip(&pivot).skip(i) {
                        *x -= f * p;
                    }
                }
            }
        }
        if !ok {
            continue;
        }
        let mut c = vec![0.0; k];
        for (i, &t) in used.iter().enumerate() {
            c[t] = m[i][n] / m[i][i];
        }
        if c.iter().any(|&v| v < 0.0 || !v.is_finite()) {
            continue;
        }
        let sse: f64 = points
            .iter()
            .map(|p| {
                let f: f64 = (0..k).map(|t| c[t] * col(t, p)).sum();
                (f - p.1).powi(2)
            })
            .sum();
        if best.as_ref().is_none_or(|(b, _)| sse < *b) {
            best = Some((sse, c));
        }
    }
    best.map_or(vec![0.0; k], |b| b.1)
}

/// Mean relative error of `a + b·x` against `y` (points with `y > 0`).
pub fn relative_error(points: &[(f64, f64)], (a, b): (f64, f64)) -> f64 {
    let v: Vec<f64> = points
        .iter()
        .filter(|p| p.1 > 0.0)
        .map(|&(x, y)| ((a + b * x) - y).abs() / y)
        .collect();
    if v.is_empty() {
        return f64::INFINITY;
    }
    v.iter().sum::<f64>() / v.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn profile() -> CostProfile {
        let fit = Fit {
            predictor: Predictor::Samples,
            per_image_ms: 1.5,
            per_unit_ms: 2e-5,
            fit_error: 0.05,
            held_out_error: 0.08,
        };
        CostProfile {
            format: PROFILE_FORMAT.into(),
            version: PROFILE_VERSION,
            device: "test".into(),
            store: "s".into(),
            transfer_function: "default".into(),
            best: fit.clone(),
            fits: vec![fit],
            composite_ms_per_pixel: 1e-5,
            mean_image_pixels: 1e4,
            transfer_ms_per_image: 0.0,
            fit_views: 4,
            held_out_views: 4,
            view: None,
        }
    }

    #[test]
    fn profile_round_trips_and_bad_files_name_themselves() {
        let dir = tempfile::tempdir().expect("dir");
        let f = dir.path().join("p.json");
        let p = profile();
        p.save(&f).expect("save");
        assert_eq!(CostProfile::load(&f).expect("load"), p);
        let missing = dir.path().join("missing.json");
        let e = CostProfile::load(&missing)
            .expect_err("missing")
            .to_string();
        assert!(e.contains("missing.json"), "{e}");
        let foreign = dir.path().join("tree.json");
        std::fs::write(&foreign, r#"{"format": "flexblock-tree", "version": 1}"#).expect("write");
        let e = CostProfile::load(&foreign)
            .expect_err("foreign")
            .to_string();
        assert!(e.contains("tree.json"), "{e}");
        let mut other = profile();
        other.format = "flexblock-tree".into();
        other.save(&foreign).expect("save");
        let e = CostProfile::load(&foreign)
            .expect_err("foreign")
            .to_string();
        assert!(e.contains("tree.json") && e.contains(PROFILE_FORMAT), "{e}");
        let mut neg = profile();
        neg.best.per_unit_ms = -1.0;
        neg.save(&f).expect("save");
        assert!(CostProfile::load(&f).is_err());
    }

    #[test]
    fn plane_fits_recover_a_plane_and_stay_non_negative() {
        let pts: Vec<([f64; 2], f64)> = (0..30)
            .map(|i| {
                let (x, y) = (f64::from(i % 7) * 3.0, f64::from(i / 5) * 11.0);
                ([x, y], 2.0 + 0.5 * x + 0.25 * y)
            })
            .collect();
        let c = fit_plane(&pts);
        assert!(
            (c[0] - 2.0).abs() < 1e-9 && (c[1] - 0.5).abs() < 1e-9 && (c[2] - 0.25).abs() < 1e-9,
            "{c:?}"
        );
        // A term that wants to be negative is dropped.
        let pts: Vec<([f64; 2], f64)> = (0..30)
            .map(|i| {
                let (x, y) = (f64::from(i % 7), f64::from(i / 5));
                ([x, y], 5.0 + 2.0 * x - 0.1 * y)
            })
            .collect();
        let c = fit_plane(&pts);
        assert!(c.iter().all(|&v| v >= 0.0) && c[2] == 0.0, "{c:?}");
    }

    #[test]
    fn line_fits_recover_a_line_and_stay_non_negative() {
        let pts: Vec<(f64, f64)> = (0..10)
            .map(|i| (f64::from(i), 2.0 + 0.5 * f64::from(i)))
            .collect();
        let (a, b) = fit_line(&pts);
        assert!((a - 2.0).abs() < 1e-12 && (b - 0.5).abs() < 1e-12);
        assert!(relative_error(&pts, (a, b)) < 1e-12);
        let down: Vec<(f64, f64)> = (0..10)
            .map(|i| (f64::from(i), 10.0 - f64::from(i)))
            .collect();
        let (_, b) = fit_line(&down);
        assert_eq!(b, 0.0);
        let through: Vec<(f64, f64)> = (1..10)
            .map(|i| (f64::from(i), 3.0 * f64::from(i) - 1.0))
            .collect();
        let (a, b) = fit_line(&through);
        assert!(a >= 0.0 && b > 0.0);
    }
}
