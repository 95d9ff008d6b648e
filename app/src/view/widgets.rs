//! The panel's other controls: the clip box and plane, the slice views'
//! window, and the crosshair drawn over the 3D view. Each edits the
//! viewer's state in place; the panel reports what changed.

use super::controls::ClipVoxels;
use super::slices::{SliceViews, AXES};
use egui::{Color32, Pos2, Rect, Sense, Stroke, Vec2};

/// The clip box (switched on and off, each axis's range in voxels of full
/// resolution) and the clip plane (on and off, its normal and offset:
/// keeps `n·u ≤ d`).
pub fn clip_controls(ui: &mut egui::Ui, clip: &mut ClipVoxels, dims: [u32; 3]) {
    let mut on = clip.keep_box.is_some();
    ui.checkbox(&mut on, "clip box (voxels)");
    let full = dims.map(|d| [0.0, d.saturating_sub(1) as f32]);
    match (on, clip.keep_box.as_mut()) {
        (false, _) => clip.keep_box = None,
        (true, None) => clip.keep_box = Some(full),
        (true, Some(b)) => {
            for (a, name) in ["x", "y", "z"].iter().enumerate() {
                let top = full[a][1].max(1.0);
                ui.horizontal(|ui| {
                    ui.label(*name);
                    ui.add(egui::Slider::new(&mut b[a][0], 0.0..=top).max_decimals(1));
                    ui.add(egui::Slider::new(&mut b[a][1], 0.0..=top).max_decimals(1));
                });
                if b[a][1] <= b[a][0] {
                    b[a][1] = (b[a][0] + 1.0).min(top + 1.0);
                }
            }
        }
    }
    let mut on = clip.plane.is_some();
    ui.checkbox(&mut on, "clip plane n·u ≤ d");
    let centre = dims.map(|d| d.saturating_sub(1) as f32 / 2.0);
    match (on, clip.plane.as_mut()) {
        (false, _) => clip.plane = None,
        // A plane through the centre, keeping x below it.
        (true, None) => clip.plane = Some([1.0, 0.0, 0.0, centre[0]]),
        (true, Some(p)) => {
            ui.horizontal(|ui| {
                ui.label("n");
                for c in p.iter_mut().take(3) {
                    ui.add(egui::DragValue::new(c).speed(0.01).range(-1.0..=1.0));
                }
            });
            if p[..3] == [0.0; 3] {
                p[0] = 1.0;
            }
            // d over the volume's extent along n.
            let reach: f32 = (0..3).map(|a| p[a].abs() * dims[a] as f32).sum();
            let mid: f32 = (0..3).map(|a| p[a] * centre[a]).sum();
            ui.add(
                egui::Slider::new(&mut p[3], mid - reach..=mid + reach)
                    .text("d")
                    .max_decimals(1),
            );
        }
    }
}

/// The slice views in a row, each with the crosshair over it; a click
/// moves the crosshair there. Returns whether it moved and each image's
/// rectangle (`slice:axial`, …, in points).
pub fn slice_row(
    ui: &mut egui::Ui,
    s: &mut SliceViews,
    textures: &[egui::TextureHandle; 3],
) -> (bool, Vec<(String, [f32; 4])>) {
    let mut moved = false;
    let mut rects = Vec::new();
    ui.label(format!(
        "slices (level {}) at {:.0} {:.0} {:.0}: axial, coronal, sagittal",
        s.level, s.crosshair[0], s.crosshair[1], s.crosshair[2]
    ));
    ui.horizontal(|ui| {
        for (axis, name) in AXES.iter().enumerate() {
            let size = textures[axis].size_vec2();
            let k = 100.0 / size.x.max(size.y).max(1.0);
            let image = egui::Image::new((textures[axis].id(), size * k)).sense(Sense::click());
            let r = ui.add(image).on_hover_text(*name);
            rects.push((
                format!("slice:{name}"),
                [r.rect.left(), r.rect.top(), r.rect.width(), r.rect.height()],
            ));
            if r.clicked() {
                if let Some(p) = r.interact_pointer_pos() {
                    let uv = (p - r.rect.min) / r.rect.size();
                    s.clicked(axis, (uv.x, uv.y));
                    moved = true;
                }
            }
            let (u, v) = s.crosshair_on(axis);
            let at = r.rect.min + Vec2::new(u, v) * r.rect.size();
            let paint = ui.painter_at(r.rect);
            let line = Stroke::new(1.0, Color32::YELLOW);
            let (l, rt, t, b) = (r.rect.left(), r.rect.right(), r.rect.top(), r.rect.bottom());
            paint.line_segment([Pos2::new(l, at.y), Pos2::new(rt, at.y)], line);
            paint.line_segment([Pos2::new(at.x, t), Pos2::new(at.x, b)], line);
        }
    });
    (moved, rects)
}

/// The crosshair's point drawn over the 3D view at `at` (points).
pub fn crosshair_3d(ctx: &egui::Context, at: (f32, f32)) {
    let paint = ctx.layer_painter(egui::LayerId::background());
    let c = Pos2::new(at.0, at.1);
    let line = Stroke::new(1.5, Color32::YELLOW);
    for d in [Vec2::new(8.0, 0.0), Vec2::new(0.0, 8.0)] {
        paint.line_segment([c - d, c - 0.3 * d], line);
        paint.line_segment([c + 0.3 * d, c + d], line);
    }
    paint.rect_stroke(
        Rect::from_center_size(c, Vec2::splat(3.0)),
        0.0,
        line,
        egui::StrokeKind::Middle,
    );
}
