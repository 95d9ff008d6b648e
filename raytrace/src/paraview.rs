//! ParaView colormap presets (the JSON ParaView exports and ships:
//! `[{"Name", "ColorSpace", "RGBPoints": [x, r, g, b, …], "Points":
//! [x, opacity, midpoint, sharpness, …]}]`) as transfer functions.
//!
//! - ParaView rescales a preset to the data range it colours; so do we: the
//!   preset's range (its first to last `RGBPoints` value) maps linearly onto
//!   the data range `[lo, hi]` (`--tf-range`, or the volume's range).
//! - Colours are display (sRGB) values in ParaView; flexblock composites in
//!   linear RGB and encodes sRGB on output, so they are linearized, and a
//!   map looks as it does in ParaView.
//! - Between points ParaView interpolates display values (`ColorSpace`
//!   `RGB`) or in CIELAB (`Lab`; here also `Diverging`, whose Msh path Lab
//!   approximates, and `HSV`); flexblock interpolates linear values, so
//!   each segment is resampled at 16 points interpolated as ParaView does.
//! - Without `Points` the opacity is a ramp from 0 to 1 over the range
//!   (ParaView's default for volumes). Each opacity segment honours its
//!   midpoint and sharpness (resampled when not plain linear).
//! - More than [`MAX_CONTROL_POINTS`] points after merging colour and
//!   opacity are resampled evenly at that many.
//! - Categorical presets (`IndexedColors`) are refused.
//!
//! A file may hold several presets: `file.json#Name` picks one by name;
//! without a name the file's only preset is taken (several: an error
//! listing them).

use crate::transfer::{ControlPoint, TransferFunction, MAX_CONTROL_POINTS};
use crate::{Error, Result};
use serde_json::Value;

/// True when `json` is a ParaView preset file (an object or array of
/// objects with `RGBPoints`), not flexblock's own format.
pub fn is_preset(json: &Value) -> bool {
    match json {
        Value::Array(v) => v.iter().any(|p| p.get("RGBPoints").is_some()),
        Value::Object(_) => json.get("RGBPoints").is_some(),
        _ => false,
    }
}

/// The names of the presets in `json` (a preset file), in file order.
pub fn names(json: &Value) -> Vec<String> {
    let presets: Vec<&Value> = match json {
        Value::Array(v) => v.iter().collect(),
        other => vec![other],
    };
    presets
        .iter()
        .filter_map(|p| p.get("Name").and_then(Value::as_str).map(str::to_string))
        .collect()
}

/// The preset named `name` (or the only one) of `json`, mapped onto the
/// data range `[lo, hi]`.
pub fn from_preset(json: &Value, name: Option<&str>, lo: f32, hi: f32) -> Result<TransferFunction> {
    let bad = |reason: String| Error::invalid("ParaView preset", reason);
    let presets: Vec<&Value> = match json {
        Value::Array(v) => v.iter().collect(),
        other => vec![other],
    };
    let named = |p: &&Value| {
        p.get("Name")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string()
    };
    let preset = match name {
        Some(n) => *presets.iter().find(|p| named(p) == n).ok_or_else(|| {
            bad(format!(
                "no preset named `{n}` (the file has: {})",
                presets.iter().map(named).collect::<Vec<_>>().join(", ")
            ))
        })?,
        None if presets.len() == 1 => presets[0],
        None => {
            return Err(bad(format!(
                "the file holds {} presets; pick one with FILE.json#NAME ({})",
                presets.len(),
                presets
                    .iter()
                    .map(named)
                    .take(12)
                    .collect::<Vec<_>>()
                    .join(", ")
            )))
        }
    };
    let title = named(&preset);
    let bad = |reason: String| Error::invalid("ParaView preset", format!("`{title}`: {reason}"));
    if preset.get("IndexedColors").is_some() && preset.get("RGBPoints").is_none() {
        return Err(bad(
            "categorical (IndexedColors) presets are not supported".into()
        ));
    }
    let numbers = |field: &str| -> Result<Option<Vec<f32>>> {
        let Some(v) = preset.get(field) else {
            return Ok(None);
        };
        let arr = v
            .as_array()
            .ok_or_else(|| bad(format!("{field} must be an array of numbers")))?;
        let out: Option<Vec<f32>> = arr.iter().map(|x| x.as_f64().map(|f| f as f32)).collect();
        let out = out.ok_or_else(|| bad(format!("{field} must hold numbers only")))?;
        if out.is_empty() || out.len() % 4 != 0 || out.iter().any(|x| !x.is_finite()) {
            return Err(bad(format!(
                "{field} must hold groups of 4 finite numbers, has {}",
                out.len()
            )));
        }
        Ok(Some(out))
    };
    let rgb = numbers("RGBPoints")?.ok_or_else(|| bad("no RGBPoints".into()))?;
    let rgb: Vec<[f32; 4]> = rgb
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    if rgb.windows(2).any(|w| w[1][0] < w[0][0]) {
        return Err(bad("RGBPoints values must be sorted ascending".into()));
    }
    if rgb
        .iter()
        .any(|p| p[1..].iter().any(|c| !(0.0..=1.0).contains(c)))
    {
        return Err(bad("RGBPoints colours must lie in [0, 1]".into()));
    }
    let (x0, x1) = (rgb[0][0], rgb[rgb.len() - 1][0]);
    let opacity: Vec<[f32; 4]> = match numbers("Points")? {
        Some(p) => p
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect(),
        None => vec![[x0, 0.0, 0.5, 0.0], [x1, 1.0, 0.5, 0.0]],
    };
    if opacity.windows(2).any(|w| w[1][0] < w[0][0]) {
        return Err(bad("Points values must be sorted ascending".into()));
    }
    if opacity.iter().any(|p| !(0.0..=1.0).contains(&p[1])) {
        return Err(bad("Points opacities must lie in [0, 1]".into()));
    }
    let space = preset
        .get("ColorSpace")
        .and_then(Value::as_str)
        .unwrap_or("RGB");
    let lab = !matches!(space, "RGB" | "rgb");
    // Preset positions where the function may bend, then (ParaView's
    // curves) 16 samples per segment where interpolation is not linear.
    let mut xs: Vec<f32> = rgb.iter().map(|p| p[0]).collect();
    xs.extend(opacity.iter().map(|p| p[0]));
    for w in rgb.windows(2) {
        xs.extend((1..16).map(|k| w[0][0] + (w[1][0] - w[0][0]) * k as f32 / 16.0));
    }
    for w in opacity.windows(2) {
        let (mid, sharp) = (w[0][2], w[0][3]);
        if sharp > 0.0 || (mid - 0.5).abs() > 1e-6 {
            xs.push(w[0][0] + (w[1][0] - w[0][0]) * mid.clamp(0.0, 1.0));
            xs.extend((1..16).map(|k| w[0][0] + (w[1][0] - w[0][0]) * k as f32 / 16.0));
        }
    }
    xs.retain(|&x| x >= x0 && x <= x1);
    xs.sort_by(f32::total_cmp);
    xs.dedup();
    if xs.len() > MAX_CONTROL_POINTS {
        xs = (0..MAX_CONTROL_POINTS)
            .map(|k| x0 + (x1 - x0) * k as f32 / (MAX_CONTROL_POINTS - 1) as f32)
            .collect();
    }
    let span = if x1 > x0 { x1 - x0 } else { 1.0 };
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo, lo + 1.0) };
    let points = xs
        .iter()
        .map(|&x| {
            let c = colour_at(&rgb, x, lab);
            ControlPoint {
                value: lo + (x - x0) / span * (hi - lo),
                rgba: [
                    srgb_to_linear(c[0]),
                    srgb_to_linear(c[1]),
                    srgb_to_linear(c[2]),
                    opacity_at(&opacity, x),
                ],
            }
        })
        .collect();
    TransferFunction::new(
        if title.is_empty() {
            "paraview".into()
        } else {
            title.clone()
        },
        points,
    )
}

/// Colour of the preset at `x`, in display values.
fn colour_at(rgb: &[[f32; 4]], x: f32, lab: bool) -> [f32; 3] {
    let i = rgb.partition_point(|p| p[0] <= x);
    if i == 0 {
        return [rgb[0][1], rgb[0][2], rgb[0][3]];
    }
    if i == rgb.len() {
        let p = rgb[rgb.len() - 1];
        return [p[1], p[2], p[3]];
    }
    let (a, b) = (rgb[i - 1], rgb[i]);
    let t = if b[0] > a[0] {
        (x - a[0]) / (b[0] - a[0])
    } else {
        1.0
    };
    let (ca, cb) = ([a[1], a[2], a[3]], [b[1], b[2], b[3]]);
    if !lab {
        return std::array::from_fn(|k| ca[k] + t * (cb[k] - ca[k]));
    }
    let (la, lb) = (srgb_to_lab(ca), srgb_to_lab(cb));
    lab_to_srgb(std::array::from_fn(|k| la[k] + t * (lb[k] - la[k])))
}

/// Opacity of the preset at `x`: ParaView's piecewise function, with each
/// segment's midpoint and sharpness.
fn opacity_at(pts: &[[f32; 4]], x: f32) -> f32 {
    let i = pts.partition_point(|p| p[0] <= x);
    if i == 0 {
        return pts[0][1];
    }
    if i == pts.len() {
        return pts[pts.len() - 1][1];
    }
    let (a, b) = (pts[i - 1], pts[i]);
    if b[0] <= a[0] {
        return b[1];
    }
    let (mid, sharp) = (a[2].clamp(1e-5, 1.0 - 1e-5), a[3].clamp(0.0, 1.0));
    let mut s = (x - a[0]) / (b[0] - a[0]);
    // The midpoint is where the value is halfway.
    s = if s < mid {
        0.5 * s / mid
    } else {
        0.5 + 0.5 * (s - mid) / (1.0 - mid)
    };
    if sharp > 0.99 {
        return if s < 0.5 { a[1] } else { b[1] };
    }
    if sharp < 0.01 {
        return a[1] + s * (b[1] - a[1]);
    }
    // A Hermite curve whose end slopes flatten as sharpness rises.
    let (ss, sss) = (s * s, s * s * s);
    let h1 = 2.0 * sss - 3.0 * ss + 1.0;
    let h2 = -2.0 * sss + 3.0 * ss;
    let h3 = sss - 2.0 * ss + s;
    let h4 = sss - ss;
    let slope = (b[1] - a[1]) * (1.0 - sharp);
    let v = h1 * a[1] + h2 * b[1] + (h3 + h4) * slope;
    v.clamp(a[1].min(b[1]), a[1].max(b[1]))
}

/// The sRGB transfer curve, decoded.
fn srgb_to_linear(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

// CIELAB under D65, through linear sRGB and XYZ.
const WHITE: [f32; 3] = [0.950_47, 1.0, 1.088_83];

fn lab_f(t: f32) -> f32 {
    if t > 0.008_856 {
        t.cbrt()
    } else {
        7.787 * t + 16.0 / 116.0
    }
}

fn lab_f_inv(t: f32) -> f32 {
    if t > 0.206_893 {
        t * t * t
    } else {
        (t - 16.0 / 116.0) / 7.787
    }
}

fn srgb_to_lab(c: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = c.map(srgb_to_linear);
    let xyz = [
        0.412_456 * r + 0.357_576 * g + 0.180_438 * b,
        0.212_673 * r + 0.715_152 * g + 0.072_175 * b,
        0.019_334 * r + 0.119_192 * g + 0.950_304 * b,
    ];
    let f: [f32; 3] = std::array::from_fn(|k| lab_f(xyz[k] / WHITE[k]));
    [
        116.0 * f[1] - 16.0,
        500.0 * (f[0] - f[1]),
        200.0 * (f[1] - f[2]),
    ]
}

fn lab_to_srgb(lab: [f32; 3]) -> [f32; 3] {
    let fy = (lab[0] + 16.0) / 116.0;
    let f = [fy + lab[1] / 500.0, fy, fy - lab[2] / 200.0];
    let [x, y, z]: [f32; 3] = std::array::from_fn(|k| lab_f_inv(f[k]) * WHITE[k]);
    let rgb = [
        3.240_454 * x - 1.537_138 * y - 0.498_531 * z,
        -0.969_266 * x + 1.876_011 * y + 0.041_556 * z,
        0.055_643 * x - 0.204_026 * y + 1.057_225 * z,
    ];
    rgb.map(linear_to_srgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn preset(text: &str) -> Value {
        serde_json::from_str(text).expect("json")
    }

    #[test]
    fn an_rgb_preset_maps_onto_the_data_range_and_is_linearized() {
        let j = preset(
            r#"[{"Name": "bw", "ColorSpace": "RGB",
                 "RGBPoints": [-1, 0, 0, 0, 1, 1, 1, 1],
                 "Points": [-1, 0, 0.5, 0, 1, 0.8, 0.5, 0]}]"#,
        );
        assert!(is_preset(&j));
        let tf = from_preset(&j, None, 100.0, 300.0).expect("tf");
        assert_eq!(tf.name, "bw");
        assert_eq!(tf.points.len(), 17, "16 samples per segment");
        assert_eq!(tf.points[0].value, 100.0);
        assert_eq!(tf.points[16].value, 300.0);
        // Halfway: display value 0.5, linearized (0.214), and opacity 0.4.
        let mid = tf.eval(200.0);
        assert!((mid[0] - 0.214_041).abs() < 1e-5, "{mid:?}");
        assert!((mid[3] - 0.4).abs() < 1e-6, "{mid:?}");
    }

    #[test]
    fn without_points_the_opacity_ramps_and_midpoints_bend_it() {
        let j = preset(r#"{"Name": "r", "RGBPoints": [0, 1, 0, 0, 10, 0, 0, 1]}"#);
        let tf = from_preset(&j, None, 0.0, 10.0).expect("tf");
        assert!((tf.eval(5.0)[3] - 0.5).abs() < 1e-6);
        // Midpoint at 0.25 of the segment: opacity 0.5 is reached at x = 2.5.
        let j = preset(
            r#"{"Name": "m", "RGBPoints": [0, 1, 1, 1, 10, 1, 1, 1],
                "Points": [0, 0, 0.25, 0, 10, 1, 0.5, 0]}"#,
        );
        let tf = from_preset(&j, None, 0.0, 10.0).expect("tf");
        assert!((tf.eval(2.5)[3] - 0.5).abs() < 1e-6, "{:?}", tf.eval(2.5));
        assert!((tf.eval(6.25)[3] - 0.75).abs() < 1e-5);
    }

    #[test]
    fn lab_presets_are_resampled_and_round_trip_their_end_colours() {
        let j = preset(
            r#"{"Name": "cw", "ColorSpace": "Diverging",
                "RGBPoints": [0, 0.23, 0.299, 0.754, 1, 0.706, 0.016, 0.15]}"#,
        );
        let tf = from_preset(&j, None, 0.0, 1.0).expect("tf");
        assert_eq!(tf.points.len(), 17);
        let end = tf.eval(0.0);
        assert!((end[0] - srgb_to_linear(0.23)).abs() < 1e-4, "{end:?}");
        let c = [0.3, 0.6, 0.9];
        let back = lab_to_srgb(srgb_to_lab(c));
        assert!((0..3).all(|k| (back[k] - c[k]).abs() < 1e-4), "{back:?}");
    }

    #[test]
    fn bad_presets_name_the_preset_and_field() {
        let many = preset(
            r#"[{"Name": "a", "RGBPoints": [0,0,0,0]}, {"Name": "b", "RGBPoints": [0,1,1,1]}]"#,
        );
        let e = from_preset(&many, None, 0.0, 1.0)
            .expect_err("which")
            .to_string();
        assert!(e.contains("a, b") && e.contains("#NAME"), "{e}");
        assert_eq!(
            from_preset(&many, Some("b"), 0.0, 1.0).expect("b").name,
            "b"
        );
        let e = from_preset(&many, Some("c"), 0.0, 1.0)
            .expect_err("none")
            .to_string();
        assert!(e.contains("`c`"), "{e}");
        let odd = preset(r#"{"Name": "o", "RGBPoints": [0, 1, 1]}"#);
        let e = from_preset(&odd, None, 0.0, 1.0)
            .expect_err("odd")
            .to_string();
        assert!(e.contains("`o`") && e.contains("RGBPoints"), "{e}");
        let cat = preset(r#"{"Name": "k", "IndexedColors": [1, 0, 0]}"#);
        assert!(!is_preset(&cat));
        let e = from_preset(&cat, None, 0.0, 1.0)
            .expect_err("categorical")
            .to_string();
        assert!(e.contains("IndexedColors"), "{e}");
    }
}
