//! The viewer's panel (egui): a window over the volume with the frame's
//! figures and the quality knobs' values, and the volume's histogram with
//! the transfer function over it. It is drawn on the GPU into the
//! swapchain image after the volume (`flexblock_engine::overlay`), so a
//! screenshot (`shot:`, `p`) has no panel and `shot-ui:` has it. `F1`
//! shows and hides it; input over it goes to it, not to the camera.

use anyhow::{Context, Result};
use egui::{Color32, Pos2, Rect, Stroke, Vec2};
use flexblock_engine::overlay::Overlay;
use flexblock_engine::Device;
use flexblock_raytrace::TransferFunction;
use winit::event::WindowEvent;
use winit::window::Window;

/// What the panel shows of a frame.
#[derive(Clone, Debug, Default)]
pub struct Status {
    /// One line per figure ("frame 12.3 ms", …).
    pub lines: Vec<String>,
}

/// The panel: egui's context and input state, its GPU renderer, and what
/// it draws with.
pub struct Panel {
    ctx: egui::Context,
    state: egui_winit::State,
    overlay: Overlay,
    pub visible: bool,
    /// Log counts of the volume's values over `range` (the store's
    /// histogram), when there is one.
    histogram: Option<(Vec<f32>, (f32, f32))>,
    /// Textures egui let go of, freed after the next present.
    to_free: Vec<egui::TextureId>,
    /// Synthetic input (the script's), one batch per frame: a drag needs
    /// its press, its motion and its release in frames of their own.
    pending: std::collections::VecDeque<Vec<egui::Event>>,
    /// egui asked for another frame soon (an animation runs).
    animating: bool,
    /// Where the last frame drew the editor, in window pixels: the plot's
    /// rectangle `[x, y, w, h]`, its value range, and each control point.
    pub layout: Option<Layout>,
}

/// The transfer-function editor's place on the window (for `--json`, so
/// a script can aim `ui-drag` at a control point).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Layout {
    pub plot: [f32; 4],
    pub range: [f32; 2],
    pub points: Vec<[f32; 2]>,
}

impl std::fmt::Debug for Panel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Panel")
            .field("visible", &self.visible)
            .finish_non_exhaustive()
    }
}

/// What the panel's controls changed this frame.
#[derive(Debug, Default)]
pub struct Edits {
    /// A control point was dragged: the edited function.
    pub tf: Option<TransferFunction>,
    /// The clip box was switched or moved.
    pub clip: Option<super::controls::ClipVoxels>,
}

/// One frame of the panel, tessellated: what the present draws.
pub struct Drawn {
    pub primitives: Vec<egui::ClippedPrimitive>,
    pub pixels_per_point: f32,
}

impl Panel {
    /// A panel for `window`, drawing into swapchain images of `format`;
    /// `histogram` is the volume's (counts per bin over a value range).
    pub fn new(
        device: &Device,
        window: &Window,
        format: flexblock_engine::ash::vk::Format,
        histogram: Option<(Vec<u64>, (f32, f32))>,
    ) -> Result<Self> {
        let ctx = egui::Context::default();
        let state = egui_winit::State::new(
            ctx.clone(),
            egui::ViewportId::ROOT,
            window,
            Some(window.scale_factor() as f32),
            None,
            Some(device.info().max_image_dimension_2d as usize),
        );
        let overlay = Overlay::new(device, format).context("the viewer's panel")?;
        let histogram = histogram.map(|(counts, range)| {
            let logs = counts.iter().map(|&c| ((c as f32) + 1.0).ln()).collect();
            (logs, range)
        });
        Ok(Self {
            ctx,
            state,
            overlay,
            visible: true,
            histogram,
            to_free: Vec::new(),
            pending: std::collections::VecDeque::new(),
            animating: false,
            layout: None,
        })
    }

    /// Gives `event` to the panel; true when the panel took it (pointer
    /// over it, typing into it): the camera must not see it.
    pub fn on_event(&mut self, window: &Window, event: &WindowEvent) -> bool {
        if !self.visible {
            return false;
        }
        let r = self.state.on_window_event(window, event);
        r.consumed
    }

    /// Queues a synthetic pointer event at window pixel `(x, y)` for a
    /// frame of its own (the script's `ui-click` and `ui-drag`): `down`
    /// presses or releases the left button, `None` only moves.
    pub fn pointer(&mut self, window: &Window, (x, y): (f32, f32), down: Option<bool>) {
        let ppp = window.scale_factor() as f32;
        let pos = Pos2::new(x / ppp, y / ppp);
        let mut batch = vec![egui::Event::PointerMoved(pos)];
        if let Some(pressed) = down {
            batch.push(egui::Event::PointerButton {
                pos,
                button: egui::PointerButton::Primary,
                pressed,
                modifiers: egui::Modifiers::default(),
            });
        }
        self.pending.push_back(batch);
    }

    /// Synthetic input still to be given to a frame, or an animation
    /// (a window fading in) still running: the panel wants another frame.
    pub fn busy(&self) -> bool {
        self.visible && (!self.pending.is_empty() || self.animating)
    }

    /// Runs the panel's UI for this frame and uploads its textures; `None`
    /// when hidden. `tf` is the transfer function in use; a control point
    /// dragged this frame gives the edited function back.
    pub fn run(
        &mut self,
        device: &Device,
        window: &Window,
        status: &Status,
        (tf, clip, dims): (&TransferFunction, super::controls::ClipVoxels, [u32; 3]),
    ) -> Result<Option<(Drawn, Edits)>> {
        if !self.visible {
            return Ok(None);
        }
        if let Some(batch) = self.pending.pop_front() {
            self.state.egui_input_mut().events.extend(batch);
        }
        let input = self.state.take_egui_input(window);
        let histogram = self.histogram.as_ref();
        let mut edited = None;
        let mut layout = None;
        let mut new_clip = clip;
        let out = self.ctx.run_ui(input, |ui| {
            egui::Window::new("flexblock")
                .default_pos(Pos2::new(8.0, 8.0))
                .default_width(260.0)
                .resizable(false)
                .show(ui.ctx(), |ui| {
                    // The editor first: its place does not move with the
                    // figures' text.
                    ui.label(format!(
                        "transfer function: {} (drag a point, click to add)",
                        tf.name
                    ));
                    let (e, l) = tf_editor(ui, histogram, tf);
                    edited = e;
                    layout = Some(l);
                    ui.separator();
                    clip_controls(ui, &mut new_clip, dims);
                    ui.separator();
                    for line in &status.lines {
                        ui.label(line);
                    }
                });
        });
        let mut out = out;
        self.animating = out
            .viewport_output
            .values()
            .any(|v| v.repaint_delay < std::time::Duration::from_millis(500));
        self.state
            .handle_platform_output(window, std::mem::take(&mut out.platform_output));
        let set = self.overlay.set_textures(device, &out.textures_delta);
        self.to_free.extend(out.textures_delta.free.iter().copied());
        // Applied (or failed): either way the deltas are handled.
        out.textures_delta.clear();
        set?;
        let pixels_per_point = out.pixels_per_point;
        self.layout = layout.map(|l: Layout| Layout {
            plot: l.plot.map(|v| v * pixels_per_point),
            range: l.range,
            points: l
                .points
                .iter()
                .map(|p| p.map(|v| v * pixels_per_point))
                .collect(),
        });
        let primitives = self
            .ctx
            .tessellate(std::mem::take(&mut out.shapes), pixels_per_point);
        let edits = Edits {
            tf: edited,
            clip: (new_clip != clip).then_some(new_clip),
        };
        Ok(Some((
            Drawn {
                primitives,
                pixels_per_point,
            },
            edits,
        )))
    }

    /// Records `drawn` over the swapchain image `view`.
    pub fn record(
        &mut self,
        device: &Device,
        cmd: flexblock_engine::ash::vk::CommandBuffer,
        target: (
            flexblock_engine::ash::vk::ImageView,
            flexblock_engine::ash::vk::Extent2D,
        ),
        drawn: &Drawn,
    ) -> flexblock_engine::Result<()> {
        self.overlay.record(
            device,
            cmd,
            target,
            drawn.pixels_per_point,
            &drawn.primitives,
        )
    }

    /// After a present: frees the textures egui let go of.
    pub fn presented(&mut self, device: &Device) -> Result<()> {
        let free = std::mem::take(&mut self.to_free);
        self.overlay.free_textures(device, &free)?;
        Ok(())
    }

    /// Destroys the GPU side (the device is idle).
    pub fn destroy(self, device: &Device) {
        self.overlay.destroy(device);
    }
}

/// The histogram (log counts) with the transfer function over it: opacity
/// as a line through the control points, each point a dot in its colour
/// that can be dragged (value across, opacity up; a point stays between
/// its neighbours); a click elsewhere on the plot adds a point there.
/// Returns the edited function, if a point moved or was added, and where
/// it drew (in points).
fn tf_editor(
    ui: &mut egui::Ui,
    histogram: Option<&(Vec<f32>, (f32, f32))>,
    tf: &TransferFunction,
) -> (Option<TransferFunction>, Layout) {
    let (rect, plot) = ui.allocate_exact_size(Vec2::new(240.0, 120.0), egui::Sense::click());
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
    let mut points = tf.points.clone();
    let mut moved = false;
    for i in 0..points.len() {
        let at = Pos2::new(x_of(points[i].value), y_of(points[i].rgba[3]));
        let r = ui.interact(
            Rect::from_center_size(at, Vec2::splat(14.0)),
            ui.id().with(("tf point", i)),
            egui::Sense::drag(),
        );
        if r.dragged() {
            let d = r.drag_delta();
            if d != Vec2::ZERO {
                let below = if i > 0 {
                    points[i - 1].value
                } else {
                    f32::NEG_INFINITY
                };
                let above = points.get(i + 1).map_or(f32::INFINITY, |p| p.value);
                let v = points[i].value + d.x / rect.width() * span;
                points[i].value = v.clamp(below, above);
                points[i].rgba[3] = (points[i].rgba[3] - d.y / rect.height()).clamp(0.0, 1.0);
                moved = true;
            }
        }
    }
    // A click off the points adds one there, coloured as the function is.
    if plot.clicked() && !moved {
        if let Some(at) = plot.interact_pointer_pos() {
            let near = points
                .iter()
                .any(|p| Pos2::new(x_of(p.value), y_of(p.rgba[3])).distance(at) < 7.0);
            if !near {
                let value = lo + (at.x - rect.left()) / rect.width() * span;
                let alpha = ((rect.bottom() - at.y) / rect.height()).clamp(0.0, 1.0);
                let [r, g, b, _] = tf.eval(value);
                let i = points.partition_point(|p| p.value <= value);
                points.insert(
                    i,
                    flexblock_raytrace::ControlPoint {
                        value,
                        rgba: [r, g, b, alpha],
                    },
                );
                moved = true;
            }
        }
    }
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
    let at: Vec<Pos2> = points
        .iter()
        .map(|p| Pos2::new(x_of(p.value), y_of(p.rgba[3])))
        .collect();
    painter.add(egui::Shape::line(
        at.clone(),
        Stroke::new(1.5, Color32::WHITE),
    ));
    for (p, cp) in at.iter().zip(&points) {
        let [r, g, b, _] = cp.rgba.map(|c| (c.clamp(0.0, 1.0) * 255.0) as u8);
        painter.circle(
            *p,
            4.0,
            Color32::from_rgb(r, g, b),
            Stroke::new(1.0, Color32::WHITE),
        );
    }
    let layout = Layout {
        plot: [rect.left(), rect.top(), rect.width(), rect.height()],
        range: [lo, hi],
        points: at.iter().map(|p| [p.x, p.y]).collect(),
    };
    let edited = moved
        .then(|| TransferFunction::new("edited", points).ok())
        .flatten();
    (edited, layout)
}

/// The clip box: switched on and off, each axis's range in voxels of full
/// resolution (the plane is set by `--clip-plane` or the script).
fn clip_controls(ui: &mut egui::Ui, clip: &mut super::controls::ClipVoxels, dims: [u32; 3]) {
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
    if clip.plane.is_some() {
        ui.label("clip plane on (--clip-plane)");
    }
}
