//! 1D RGBA transfer functions from sparse, piecewise-linear control points
//! in data units (raw voxel values), so one function serves u8, u16, i16
//! and f32 volumes alike (docs/algorithms.md §9).

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One control point: at data value `value`, colour `rgba` (straight, not
/// premultiplied; `a` is opacity per reference length `Δs_ref`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlPoint {
    pub value: f32,
    pub rgba: [f32; 4],
}

/// A transfer function: control points sorted by value.
///
/// Evaluation rule, identical on CPU and GPU: below the first point and
/// above the last the end colours hold; otherwise, with `i` the first point
/// whose value exceeds `v`, colours interpolate linearly between points
/// `i − 1` and `i` (so at a repeated value — a step — the upper colour
/// wins). A NaN value maps to fully transparent black.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransferFunction {
    pub name: String,
    pub points: Vec<ControlPoint>,
}

/// Most control points a transfer function may have (the GPU buffer size).
pub const MAX_CONTROL_POINTS: usize = 256;

impl TransferFunction {
    /// A validated transfer function.
    pub fn new(name: impl Into<String>, points: Vec<ControlPoint>) -> Result<Self> {
        let tf = Self {
            name: name.into(),
            points,
        };
        tf.validate()?;
        Ok(tf)
    }

    /// Checks point count, order and ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| {
            Error::invalid("transfer function", format!("`{}`: {reason}", self.name))
        };
        if self.points.is_empty() || self.points.len() > MAX_CONTROL_POINTS {
            return Err(bad(format!(
                "needs 1 to {MAX_CONTROL_POINTS} control points, has {}",
                self.points.len()
            )));
        }
        for (i, p) in self.points.iter().enumerate() {
            if !p.value.is_finite() {
                return Err(bad(format!("point {i} has a non-finite value")));
            }
            if p.rgba.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err(bad(format!(
                    "point {i}: colour and opacity must lie in [0, 1]"
                )));
            }
            if i > 0 && p.value < self.points[i - 1].value {
                return Err(bad(format!("point {i}: values must be sorted ascending")));
            }
        }
        Ok(())
    }

    /// Colour and opacity at data value `v` (see the type's rule).
    pub fn eval(&self, v: f32) -> [f32; 4] {
        if v.is_nan() {
            return [0.0; 4];
        }
        let p = &self.points;
        let i = p.partition_point(|c| c.value <= v);
        if i == 0 {
            return p[0].rgba;
        }
        if i == p.len() {
            return p[p.len() - 1].rgba;
        }
        let (a, b) = (&p[i - 1], &p[i]);
        let t = (v - a.value) / (b.value - a.value);
        std::array::from_fn(|c| a.rgba[c] + t * (b.rgba[c] - a.rgba[c]))
    }

    /// The largest opacity over the data interval `[lo, hi]` — exact, as
    /// the function is piecewise linear: the ends and the points between.
    pub fn max_alpha(&self, lo: f32, hi: f32) -> f32 {
        let inner = self
            .points
            .iter()
            .filter(|p| p.value > lo && p.value < hi)
            .map(|p| p.rgba[3]);
        inner.fold(self.eval(lo)[3].max(self.eval(hi)[3]), f32::max)
    }

    /// A built-in preset spread over the data range `[lo, hi]`:
    /// `default` (transparent low values, blue → orange → white with rising
    /// opacity), `ramp` (grey, opacity rising linearly), `opaque` (white,
    /// fully opaque everywhere), `transparent` (nothing visible).
    pub fn preset(name: &str, lo: f32, hi: f32) -> Result<Self> {
        let span = if hi > lo { hi - lo } else { 1.0 };
        let at = |f: f32| lo + f * span;
        let pt = |f: f32, rgba: [f32; 4]| ControlPoint { value: at(f), rgba };
        let points = match name {
            "default" => vec![
                pt(0.0, [0.0, 0.0, 0.0, 0.0]),
                pt(0.12, [0.1, 0.2, 0.6, 0.0]),
                pt(0.35, [0.2, 0.5, 0.9, 0.08]),
                pt(0.6, [0.95, 0.55, 0.15, 0.25]),
                pt(0.85, [1.0, 0.9, 0.7, 0.6]),
                pt(1.0, [1.0, 1.0, 1.0, 0.9]),
            ],
            "ramp" => vec![pt(0.0, [0.0, 0.0, 0.0, 0.0]), pt(1.0, [1.0, 1.0, 1.0, 1.0])],
            "opaque" => vec![pt(0.0, [1.0; 4])],
            "transparent" => vec![pt(0.0, [0.0; 4])],
            other => {
                return Err(Error::invalid(
                    "transfer function",
                    format!(
                        "unknown preset `{other}` (presets: default, ramp, opaque, transparent)"
                    ),
                ))
            }
        };
        TransferFunction::new(name, points)
    }

    /// Loads `{"name": .., "points": [{"value": v, "rgba": [r, g, b, a]}, ..]}`
    /// (values in data units). ParaView presets need a data range: see
    /// [`load_in`](Self::load_in).
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_in(path, || {
            Err(Error::invalid(
                "transfer function",
                "a ParaView preset needs a data range to map onto",
            ))
        })
    }

    /// True when `spec` names a transfer-function file (`*.json`, or
    /// `*.json#NAME` for one preset of a ParaView preset file) rather
    /// than a preset.
    pub fn is_file_spec(spec: &str) -> bool {
        spec.ends_with(".json") || spec.contains(".json#")
    }

    /// Loads flexblock's JSON, or a ParaView colormap preset
    /// (`FILE.json` or `FILE.json#NAME`, see [`crate::paraview`]) mapped
    /// onto the data range `range` yields (asked for only then).
    pub fn load_in(path: &Path, range: impl FnOnce() -> Result<(f32, f32)>) -> Result<Self> {
        let spec = path.to_string_lossy();
        let (file, name) = match spec.rsplit_once(".json#") {
            Some((f, n)) if !path.exists() => (format!("{f}.json"), Some(n.to_string())),
            _ => (spec.to_string(), None),
        };
        let file = Path::new(&file);
        let text = std::fs::read_to_string(file).map_err(|e| Error::file(file, e))?;
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::file(file, e))?;
        if crate::paraview::is_preset(&json) || name.is_some() {
            let (lo, hi) = range().map_err(|e| Error::file(file, e))?;
            return crate::paraview::from_preset(&json, name.as_deref(), lo, hi)
                .map_err(|e| Error::file(file, e));
        }
        let tf: TransferFunction =
            serde_json::from_value(json).map_err(|e| Error::file(file, e))?;
        tf.validate().map_err(|e| Error::file(file, e))?;
        Ok(tf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(points: &[(f32, f32)]) -> TransferFunction {
        let pts = points
            .iter()
            .map(|&(value, a)| ControlPoint {
                value,
                rgba: [a, a, a, a],
            })
            .collect();
        TransferFunction::new("t", pts).expect("valid")
    }

    #[test]
    fn eval_interpolates_and_clamps() {
        let f = tf(&[(10.0, 0.0), (20.0, 1.0)]);
        assert_eq!(f.eval(0.0)[3], 0.0);
        assert_eq!(f.eval(15.0)[3], 0.5);
        assert_eq!(f.eval(25.0)[3], 1.0);
        assert_eq!(f.eval(f32::INFINITY)[3], 1.0);
        assert_eq!(f.eval(f32::NEG_INFINITY)[3], 0.0);
        assert_eq!(f.eval(f32::NAN), [0.0; 4]);
    }

    #[test]
    fn step_takes_upper_colour() {
        let f = tf(&[(0.0, 0.0), (5.0, 0.0), (5.0, 1.0), (9.0, 1.0)]);
        assert_eq!(f.eval(4.999)[3], 0.0);
        assert_eq!(f.eval(5.0)[3], 1.0);
    }

    #[test]
    fn invalid_functions_are_rejected() {
        assert!(TransferFunction::new("e", vec![]).is_err());
        let p = |value, a| ControlPoint {
            value,
            rgba: [0.0, 0.0, 0.0, a],
        };
        assert!(TransferFunction::new("unsorted", vec![p(2.0, 0.0), p(1.0, 0.0)]).is_err());
        assert!(TransferFunction::new("range", vec![p(1.0, 1.5)]).is_err());
        assert!(TransferFunction::new("nan", vec![p(f32::NAN, 0.5)]).is_err());
        assert!(TransferFunction::preset("nope", 0.0, 1.0).is_err());
    }
}

#[cfg(test)]
mod asset_tests {
    use super::TransferFunction;

    #[test]
    fn every_shipped_transfer_function_loads() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tf");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).expect("assets/tf exists") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "json") {
                let tf = TransferFunction::load(&path).unwrap_or_else(|e| panic!("{e}"));
                assert!(!tf.points.is_empty());
                n += 1;
            }
        }
        assert!(
            n >= 2,
            "expected the shipped transfer functions in {}",
            dir.display()
        );
    }

    #[test]
    fn every_shipped_colormap_loads() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../assets/colormaps/paraview.json");
        let text = std::fs::read_to_string(&path).expect("assets/colormaps/paraview.json");
        let json: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        let names = crate::paraview::names(&json);
        assert!(names.len() >= 6, "{names:?}");
        for n in &names {
            let tf = crate::paraview::from_preset(&json, Some(n), 10.0, 20.0)
                .unwrap_or_else(|e| panic!("{n}: {e}"));
            assert_eq!(tf.points.first().map(|p| p.value), Some(10.0), "{n}");
            assert_eq!(tf.points.last().map(|p| p.value), Some(20.0), "{n}");
        }
    }

    #[test]
    fn bad_file_names_the_file() {
        let dir = tempfile::tempdir().expect("dir");
        let p = dir.path().join("bad.json");
        std::fs::write(
            &p,
            r#"{"name": "x", "points": [{"value": 1, "rgba": [2, 0, 0, 0]}]}"#,
        )
        .expect("write");
        let err = TransferFunction::load(&p)
            .expect_err("colour out of range")
            .to_string();
        assert!(err.contains("bad.json") && err.contains("[0, 1]"), "{err}");
    }
}
