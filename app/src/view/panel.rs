//! The viewer's panel (egui): a window over the volume with the frame's
//! figures and the quality knobs' values, and the volume's histogram with
//! the transfer function over it. It is drawn on the GPU into the
//! swapchain image after the volume (`flexblock_engine::overlay`), so a
//! screenshot (`shot:`, `p`) has no panel and `shot-ui:` has it. `F1`
//! shows and hides it; input over it goes to it, not to the camera.

use super::slices::SliceViews;
use super::tf_editor::{FileAction, Layout, Over, TfEditor};
use anyhow::{Context, Result};
use egui::Pos2;
use flexblock_engine::overlay::Overlay;
use flexblock_engine::Device;
use flexblock_raytrace::TransferFunction;
use winit::event::WindowEvent;
use winit::window::Window;

/// The panel's width, in points.
const PANEL_WIDTH: f32 = 330.0;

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
    /// Where the last frame drew the editor, in window pixels.
    pub layout: Option<Layout>,
    editor: TfEditor,
    /// The slice images' textures.
    textures: Option<[egui::TextureHandle; 3]>,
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
    /// The editor's `load` or `save` was pressed.
    pub file: Option<FileAction>,
    /// A click in a slice moved the crosshair.
    pub crosshair: bool,
}

/// What the panel shows and edits this frame.
pub struct Inputs<'a> {
    /// The transfer function in use.
    pub tf: &'a TransferFunction,
    pub clip: super::controls::ClipVoxels,
    /// Voxel counts of full resolution (the clip's and slices' grid).
    pub dims: [u32; 3],
    /// The range presets and colormaps are spread over.
    pub preset_range: (f32, f32),
    /// The slice views, when shown.
    pub slices: Option<&'a mut SliceViews>,
    /// The crosshair's place in the 3D view, in points.
    pub crosshair_px: Option<(f32, f32)>,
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
            editor: TfEditor::default(),
            textures: None,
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
    /// when hidden. What the controls changed comes back as edits.
    pub fn run(
        &mut self,
        device: &Device,
        window: &Window,
        status: &Status,
        inputs: Inputs<'_>,
    ) -> Result<Option<(Drawn, Edits)>> {
        if !self.visible {
            return Ok(None);
        }
        if let Some(batch) = self.pending.pop_front() {
            self.state.egui_input_mut().events.extend(batch);
        }
        let input = self.state.take_egui_input(window);
        if let Some(s) = inputs.slices.as_deref() {
            self.slice_textures(s);
        }
        let over = Over {
            histogram: self.histogram.as_ref(),
            preset_range: inputs.preset_range,
        };
        let editor = &mut self.editor;
        let textures = &self.textures;
        let (tf, clip, dims) = (inputs.tf, inputs.clip, inputs.dims);
        let mut edited = None;
        let mut file = None;
        let mut layout = None;
        let mut new_clip = clip;
        let mut slices = inputs.slices;
        let mut crosshair_moved = false;
        let mut slice_rects = Vec::new();
        let out = self.ctx.run_ui(input, |ui| {
            // One width whatever the values shown, and never pushed back
            // onto the screen: the panel does not move under the pointer.
            egui::Window::new("flexblock")
                .default_pos(Pos2::new(8.0, 8.0))
                .min_width(PANEL_WIDTH)
                .max_width(PANEL_WIDTH)
                .constrain(false)
                .resizable(false)
                .show(ui.ctx(), |ui| {
                    // The editor first: its place does not move with the
                    // figures' text.
                    ui.label(format!(
                        "transfer function: {} (drag a point, click to add)",
                        tf.name
                    ));
                    let out = editor.ui(ui, &over, tf);
                    edited = out.tf;
                    file = out.file;
                    layout = Some(out.layout);
                    ui.separator();
                    super::widgets::clip_controls(ui, &mut new_clip, dims);
                    ui.separator();
                    if let (Some(s), Some(t)) = (slices.as_deref_mut(), textures.as_ref()) {
                        ui.separator();
                        let (moved, rects) = super::widgets::slice_row(ui, s, t);
                        crosshair_moved = moved;
                        slice_rects = rects;
                    }
                    ui.separator();
                    for line in &status.lines {
                        ui.label(line);
                    }
                });
            if let Some(at) = inputs.crosshair_px {
                super::widgets::crosshair_3d(ui.ctx(), at);
            }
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
        self.layout = layout.map(|mut l: Layout| {
            for (name, r) in slice_rects {
                l.widgets.insert(name, r);
            }
            l.scaled(pixels_per_point)
        });
        let primitives = self
            .ctx
            .tessellate(std::mem::take(&mut out.shapes), pixels_per_point);
        let edits = Edits {
            tf: edited,
            clip: (new_clip != clip).then_some(new_clip),
            file,
            crosshair: crosshair_moved,
        };
        Ok(Some((
            Drawn {
                primitives,
                pixels_per_point,
            },
            edits,
        )))
    }

    /// Uploads the slice images when they were made again.
    fn slice_textures(&mut self, s: &SliceViews) {
        let Some(images) = s
            .images
            .as_ref()
            .filter(|_| s.fresh || self.textures.is_none())
        else {
            return;
        };
        let made: [egui::ColorImage; 3] = std::array::from_fn(|a| {
            let im = &images[a];
            egui::ColorImage::from_rgb(
                [im.width as usize, im.height as usize],
                &im.to_rgb8([0.0; 3]),
            )
        });
        let opts = egui::TextureOptions::NEAREST;
        match self.textures.as_mut() {
            Some(t) => {
                for (h, im) in t.iter_mut().zip(made) {
                    h.set(im, opts);
                }
            }
            None => {
                let [a, b, c] = made;
                self.textures = Some([
                    self.ctx.load_texture("slice axial", a, opts),
                    self.ctx.load_texture("slice coronal", b, opts),
                    self.ctx.load_texture("slice sagittal", c, opts),
                ]);
            }
        }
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
