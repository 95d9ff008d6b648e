//! The panel's transfer-function editor: the histogram (log counts) with
//! the function over it, its control points dragged, added, selected and
//! deleted; the selected point's value, opacity and colour; the value
//! range; presets and ParaView colormaps; loading and saving the JSON that
//! `render --tf` reads. Edits come back as a new function (the viewer
//! renders it at once); files are read and written by the viewer, as the
//! script's `tf:` and `tf-save:` steps do.

use egui::{Color32, Pos2, Rect, Stroke, Vec2};
use flexblock_raytrace::{ControlPoint, TransferFunction, MAX_CONTROL_POINTS};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// The ParaView colormaps the panel offers (`assets/colormaps`).
const COLORMAPS: &str = include_str!("../../../assets/colormaps/paraview.json");

/// flexblock's own presets, spread over the preset range.
const PRESETS: [&str; 4] = ["default", "ramp", "opaque", "transparent"];

/// Where the editor drew, in points (the panel scales to pixels): the
/// plot `[x, y, w, h]`, its value range, each control point, and each
/// named widget's rectangle (`delete`, `load`, `save`, `preset:NAME`,
/// `colormap:NAME`), so a script can aim `ui-click` at them.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Layout {
    pub plot: [f32; 4],
    pub range: [f32; 2],
    pub points: Vec<[f32; 2]>,
    pub selected: Option<usize>,
    pub widgets: BTreeMap<String, [f32; 4]>,
}

impl Layout {
    /// The same, scaled by `k` (points to pixels).
    pub fn scaled(&self, k: f32) -> Self {
        Self {
            plot: self.plot.map(|v| v * k),
            range: self.range,
            points: self.points.iter().map(|p| p.map(|v| v * k)).collect(),
            selected: self.selected,
            widgets: self
                .widgets
                .iter()
                .map(|(n, r)| (n.clone(), r.map(|v| v * k)))
                .collect(),
        }
    }
}

/// A file the editor asks the viewer to read or write.
#[derive(Clone, Debug, PartialEq)]
pub enum FileAction {
    Load(PathBuf),
    Save(PathBuf),
}

/// What the editor changed this frame.
#[derive(Debug, Default)]
pub struct EditorOut {
    pub tf: Option<TransferFunction>,
    pub file: Option<FileAction>,
    pub layout: Layout,
}

/// The editor's state between frames.
#[derive(Debug)]
pub struct TfEditor {
    /// The point the value, opacity, colour and delete controls act on.
    selected: Option<usize>,
    /// The file `load` and `save` use.
    path: String,
    colormaps: serde_json::Value,
}

impl Default for TfEditor {
    fn default() -> Self {
        Self {
            selected: None,
            path: "tf.json".into(),
            colormaps: serde_json::from_str(COLORMAPS).unwrap_or(serde_json::Value::Null),
        }
    }
}

/// The data the editor draws over.
pub struct Over<'a> {
    /// Log counts over a value range (the store's histogram), if any.
    pub histogram: Option<&'a (Vec<f32>, (f32, f32))>,
    /// The range presets and colormaps are spread over.
    pub preset_range: (f32, f32),
}

impl TfEditor {
    /// Draws the editor for `tf`; returns what changed.
    pub fn ui(&mut self, ui: &mut egui::Ui, over: &Over<'_>, tf: &TransferFunction) -> EditorOut {
        let mut widgets = BTreeMap::new();
        let mut points = tf.points.clone();
        let (mut changed, plot) = self.plot(ui, over.histogram, tf, &mut points);
        self.selected = self.selected.filter(|&i| i < points.len());
        changed |= self.point_controls(ui, &mut points, &mut widgets);
        changed |= range_controls(ui, &mut points);
        let mut replaced = None;
        ui.horizontal_wrapped(|ui| {
            ui.label("presets:");
            for name in PRESETS {
                let r = ui.small_button(name);
                widgets.insert(format!("preset:{name}"), rect_of(r.rect));
                if r.clicked() {
                    let (lo, hi) = over.preset_range;
                    replaced = TransferFunction::preset(name, lo, hi).ok();
                }
            }
        });
        ui.horizontal_wrapped(|ui| {
            ui.label("colormaps:");
            for name in flexblock_raytrace::paraview::names(&self.colormaps) {
                let r = ui.small_button(&name);
                widgets.insert(format!("colormap:{name}"), rect_of(r.rect));
                if r.clicked() {
                    let (lo, hi) = over.preset_range;
                    if let Ok(map) = flexblock_raytrace::paraview::from_preset(
                        &self.colormaps,
                        Some(&name),
                        lo,
                        hi,
                    ) {
                        replaced = recolour(&points, &map).ok();
                    }
                }
            }
        });
        let mut file = None;
        ui.horizontal(|ui| {
            ui.add(egui::TextEdit::singleline(&mut self.path).desired_width(120.0));
            let load = ui.button("load");
            let save = ui.button("save");
            widgets.insert("load".into(), rect_of(load.rect));
            widgets.insert("save".into(), rect_of(save.rect));
            if load.clicked() {
                file = Some(FileAction::Load(PathBuf::from(&self.path)));
            }
            if save.clicked() {
                file = Some(FileAction::Save(PathBuf::from(&self.path)));
            }
        });
        let tf = match replaced {
            Some(t) => {
                self.selected = None;
                Some(t)
            }
            None => changed
                .then(|| TransferFunction::new("edited", points).ok())
                .flatten(),
        };
        EditorOut {
            tf,
            file,
            layout: Layout {
                selected: self.selected,
                widgets,
                ..plot
            },
        }
    }

    /// The plot: points dragged (value across, opacity up; a point stays
    /// between its neighbours) or clicked to select; a click off the points
    /// adds one there, coloured as the function is, and selects it.
    fn plot(
        &mut self,
        ui: &mut egui::Ui,
        histogram: Option<&(Vec<f32>, (f32, f32))>,
        tf: &TransferFunction,
        points: &mut Vec<ControlPoint>,
    ) -> (bool, Layout) {
        let (rect, plot) = ui.allocate_exact_size(Vec2::new(314.0, 120.0), egui::Sense::click());
        let (lo, hi) = match histogram {
            Some((_, r)) => *r,
            None => (
                tf.points.first().map_or(0.0, |p| p.value),
                tf.points.last().map_or(1.0, |p| p.value),
            ),
        };
        let span = if hi > lo { hi - lo } else { 1.0 };
        let x_of = |v: f32| rect.left() + (v - lo) / span * rect.width();
        let y_of = |a: f32| rect.bottom() - a.clamp(0.0, 1.0) * rect.height();
        let mut moved = false;
        for i in 0..points.len() {
            let at = Pos2::new(x_of(points[i].value), y_of(points[i].rgba[3]));
            let r = ui.interact(
                Rect::from_center_size(at, Vec2::splat(14.0)),
                ui.id().with(("tf point", i)),
                egui::Sense::click_and_drag(),
            );
            if r.clicked() || r.drag_started() {
                self.selected = Some(i);
            }
            if r.dragged() {
                let d = r.drag_delta();
                if d != Vec2::ZERO {
                    let v = points[i].value + d.x / rect.width() * span;
                    points[i].value = v.clamp(below(points, i), above(points, i));
                    points[i].rgba[3] = (points[i].rgba[3] - d.y / rect.height()).clamp(0.0, 1.0);
                    moved = true;
                }
            }
        }
        if plot.clicked() && !moved {
            if let Some(at) = plot.interact_pointer_pos() {
                let near = points
                    .iter()
                    .any(|p| Pos2::new(x_of(p.value), y_of(p.rgba[3])).distance(at) < 7.0);
                if !near && points.len() < MAX_CONTROL_POINTS {
                    let value = lo + (at.x - rect.left()) / rect.width() * span;
                    let alpha = ((rect.bottom() - at.y) / rect.height()).clamp(0.0, 1.0);
                    let [r, g, b, _] = tf.eval(value);
                    let i = points.partition_point(|p| p.value <= value);
                    points.insert(
                        i,
                        ControlPoint {
                            value,
                            rgba: [r, g, b, alpha],
                        },
                    );
                    self.selected = Some(i);
                    moved = true;
                }
            }
        }
        let at: Vec<Pos2> = points
            .iter()
            .map(|p| Pos2::new(x_of(p.value), y_of(p.rgba[3])))
            .collect();
        draw_plot(ui, rect, histogram, points, &at, self.selected);
        let layout = Layout {
            plot: rect_of(rect),
            range: [lo, hi],
            points: at.iter().map(|p| [p.x, p.y]).collect(),
            ..Layout::default()
        };
        (moved, layout)
    }

    /// The selected point's value, opacity and colour, and its deletion
    /// (a function keeps at least one point). The row is there, disabled,
    /// with no point selected: the panel's layout does not move when one is.
    fn point_controls(
        &mut self,
        ui: &mut egui::Ui,
        points: &mut Vec<ControlPoint>,
        widgets: &mut BTreeMap<String, [f32; 4]>,
    ) -> bool {
        let mut changed = false;
        let span = (points.last().map_or(1.0, |p| p.value) - points[0].value)
            .abs()
            .max(1.0);
        let chosen = self.selected;
        let i = chosen.unwrap_or(0);
        let mut p = points[i];
        ui.horizontal(|ui| {
            ui.add_enabled_ui(chosen.is_some(), |ui| {
                ui.label(match chosen {
                    Some(i) => format!("point {i}"),
                    None => "point -".into(),
                });
                changed |= ui
                    .add(
                        egui::DragValue::new(&mut p.value)
                            .speed(span / 400.0)
                            .max_decimals(2)
                            .prefix("value "),
                    )
                    .changed();
                changed |= ui
                    .add(
                        egui::DragValue::new(&mut p.rgba[3])
                            .speed(0.005)
                            .range(0.0..=1.0)
                            .max_decimals(3)
                            .prefix("opacity "),
                    )
                    .changed();
                let mut rgb = [p.rgba[0], p.rgba[1], p.rgba[2]];
                if ui.color_edit_button_rgb(&mut rgb).changed() {
                    p.rgba[..3].copy_from_slice(&rgb.map(|c| c.clamp(0.0, 1.0)));
                    changed = true;
                }
                let delete = ui.add_enabled(points.len() > 1, egui::Button::new("delete"));
                widgets.insert("delete".into(), rect_of(delete.rect));
                if delete.clicked() {
                    points.remove(i);
                    self.selected = None;
                    changed = true;
                    return;
                }
                if changed {
                    p.value = p.value.clamp(below(points, i), above(points, i));
                    points[i] = p;
                }
            });
        });
        changed && chosen.is_some()
    }
}

/// The value range the points span, edited: the points are mapped
/// linearly from the old range onto the new one (their shape kept).
fn range_controls(ui: &mut egui::Ui, points: &mut [ControlPoint]) -> bool {
    let (lo, hi) = (points[0].value, points[points.len() - 1].value);
    let (mut a, mut b) = (lo, hi);
    let speed = ((hi - lo).abs() / 400.0).max(1e-3);
    let mut changed = false;
    ui.horizontal(|ui| {
        ui.label("value range");
        changed |= ui.add(egui::DragValue::new(&mut a).speed(speed)).changed();
        changed |= ui.add(egui::DragValue::new(&mut b).speed(speed)).changed();
    });
    if !(changed && a.is_finite() && b.is_finite()) || (hi > lo && b <= a) {
        return false;
    }
    rescale(points, (lo, hi), (a, b));
    true
}

/// Maps the points' values from `[lo, hi]` onto `[a, b]` (a shift when the
/// points all sit at one value).
fn rescale(points: &mut [ControlPoint], (lo, hi): (f32, f32), (a, b): (f32, f32)) {
    for p in points.iter_mut() {
        p.value = if hi > lo {
            a + (p.value - lo) / (hi - lo) * (b - a)
        } else {
            p.value + (a - lo)
        };
    }
    // Rounding must not unsort them.
    for i in 1..points.len() {
        points[i].value = points[i].value.max(points[i - 1].value);
    }
}

/// The function with `map`'s colours and `points`' opacities, exactly: both
/// are piecewise linear, so every point of either, coloured by `map` and
/// given the opacity the points have there, reproduces both (a step in the
/// points keeps each side's opacity). Resampled evenly when that would
/// exceed the GPU's point count.
pub fn recolour(
    points: &[ControlPoint],
    map: &TransferFunction,
) -> anyhow::Result<TransferFunction> {
    let old = TransferFunction::new("old", points.to_vec())?;
    let colour = |v: f32, a: f32| {
        let [r, g, b, _] = map.eval(v);
        ControlPoint {
            value: v,
            rgba: [r, g, b, a],
        }
    };
    let mut out: Vec<ControlPoint> = points.iter().map(|p| colour(p.value, p.rgba[3])).collect();
    for m in &map.points {
        if !points.iter().any(|p| p.value == m.value) {
            out.push(colour(m.value, old.eval(m.value)[3]));
        }
    }
    out.sort_by(|a, b| a.value.total_cmp(&b.value));
    if out.len() > MAX_CONTROL_POINTS {
        let (lo, hi) = (out[0].value, out[out.len() - 1].value);
        let both = TransferFunction::new("both", out)?;
        let n = MAX_CONTROL_POINTS - 1;
        out = (0..=n)
            .map(|k| {
                let v = lo + (hi - lo) * k as f32 / n as f32;
                colour(v, both.eval(v)[3])
            })
            .collect();
    }
    Ok(TransferFunction::new(map.name.clone(), out)?)
}

/// Inserts or replaces (at an equal value) the point `p`: the script's
/// `tf-point:V:R:G:B:A`.
pub fn with_point(tf: &TransferFunction, p: ControlPoint) -> anyhow::Result<TransferFunction> {
    let mut points = tf.points.clone();
    match points.iter().position(|q| q.value == p.value) {
        Some(i) => points[i] = p,
        None => {
            let i = points.partition_point(|q| q.value <= p.value);
            points.insert(i, p);
        }
    }
    Ok(TransferFunction::new("edited", points)?)
}

fn below(points: &[ControlPoint], i: usize) -> f32 {
    if i > 0 {
        points[i - 1].value
    } else {
        f32::NEG_INFINITY
    }
}

fn above(points: &[ControlPoint], i: usize) -> f32 {
    points.get(i + 1).map_or(f32::INFINITY, |p| p.value)
}

fn rect_of(r: Rect) -> [f32; 4] {
    [r.left(), r.top(), r.width(), r.height()]
}

/// The histogram's bars, the opacity line and each point in its colour
/// (linear RGB, shown as sRGB), the selected one ringed.
fn draw_plot(
    ui: &egui::Ui,
    rect: Rect,
    histogram: Option<&(Vec<f32>, (f32, f32))>,
    points: &[ControlPoint],
    at: &[Pos2],
    selected: Option<usize>,
) {
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 2.0, Color32::from_gray(24));
    if let Some((logs, _)) = histogram {
        let top = logs.iter().copied().fold(0.0f32, f32::max).max(1e-6);
        let n = logs.len().max(1) as f32;
        for (i, &c) in logs.iter().enumerate() {
            let x0 = rect.left() + i as f32 / n * rect.width();
            let x1 = rect.left() + (i + 1) as f32 / n * rect.width();
            let h = c / top * rect.height();
            painter.rect_filled(
                Rect::from_min_max(
                    Pos2::new(x0, rect.bottom() - h),
                    Pos2::new(x1.max(x0 + 0.5), rect.bottom()),
                ),
                0.0,
                Color32::from_gray(90),
            );
        }
    }
    painter.add(egui::Shape::line(
        at.to_vec(),
        Stroke::new(1.5, Color32::WHITE),
    ));
    for (i, (p, cp)) in at.iter().zip(points).enumerate() {
        let [r, g, b, _] = cp.rgba.map(|c| c.clamp(0.0, 1.0));
        let fill = Color32::from(egui::Rgba::from_rgb(r, g, b));
        let ring = if selected == Some(i) {
            Stroke::new(2.0, Color32::YELLOW)
        } else {
            Stroke::new(1.0, Color32::WHITE)
        };
        painter.circle(*p, if selected == Some(i) { 5.5 } else { 4.0 }, fill, ring);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(value: f32, rgba: [f32; 4]) -> ControlPoint {
        ControlPoint { value, rgba }
    }

    #[test]
    fn a_colormap_recolours_exactly_and_keeps_the_opacity() {
        let points = vec![
            pt(0.0, [0.0; 4]),
            pt(40.0, [1.0, 0.0, 0.0, 0.3]),
            pt(40.0, [1.0, 0.0, 0.0, 0.6]),
            pt(100.0, [1.0, 1.0, 1.0, 0.9]),
        ];
        let map = TransferFunction::new(
            "map",
            vec![
                pt(0.0, [0.0, 0.0, 1.0, 0.0]),
                pt(70.0, [0.0, 1.0, 0.0, 1.0]),
                pt(100.0, [1.0, 0.0, 0.0, 1.0]),
            ],
        )
        .expect("map");
        let old = TransferFunction::new("old", points.clone()).expect("old");
        let tf = recolour(&points, &map).expect("recoloured");
        for k in 0..=1000 {
            let v = k as f32 * 0.1;
            let (got, c, a) = (tf.eval(v), map.eval(v), old.eval(v));
            for ch in 0..3 {
                assert!(
                    (got[ch] - c[ch]).abs() < 1e-5,
                    "colour at {v}: {got:?} {c:?}"
                );
            }
            assert!(
                (got[3] - a[3]).abs() < 1e-5,
                "opacity at {v}: {got:?} {a:?}"
            );
        }
    }

    #[test]
    fn points_are_replaced_inserted_and_rescaled() {
        let tf =
            TransferFunction::new("t", vec![pt(0.0, [0.0; 4]), pt(10.0, [1.0; 4])]).expect("tf");
        let t = with_point(&tf, pt(5.0, [1.0, 0.0, 0.0, 0.5])).expect("insert");
        assert_eq!(t.points.len(), 3);
        assert_eq!(t.points[1].value, 5.0);
        let t = with_point(&t, pt(10.0, [0.0, 1.0, 0.0, 0.2])).expect("replace");
        assert_eq!(t.points.len(), 3);
        assert_eq!(t.points[2].rgba, [0.0, 1.0, 0.0, 0.2]);
        let mut p = t.points.clone();
        rescale(&mut p, (0.0, 10.0), (100.0, 300.0));
        assert_eq!(
            p.iter().map(|q| q.value).collect::<Vec<_>>(),
            [100.0, 200.0, 300.0]
        );
    }
}
