//! What the window does with input: mouse gestures onto the camera, keys
//! onto the settings (through `controls`), and `--script` steps.

use super::camera::Gesture;
use super::controls::{self, Action, Effect};
use super::script::Step;
use super::{Mode, Viewer};
use crate::render::RenderArgs;
use anyhow::{Context, Result};
use flexblock_engine::BrickRenderer;
use std::sync::Arc;
use std::time::Instant;
use winit::dpi::PhysicalSize;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::keyboard::{Key, NamedKey};

impl Viewer {
    /// Handles an input event; true when the user asked to quit.
    pub(super) fn input(&mut self, args: &RenderArgs, event: WindowEvent) -> Result<bool> {
        match event {
            WindowEvent::Resized(_) => {
                if let Some(s) = self.swapchain.as_mut() {
                    s.invalidate();
                }
                self.changed();
            }
            WindowEvent::ModifiersChanged(m) => self.mouse.shift = m.state().shift_key(),
            WindowEvent::MouseInput { state, button, .. } => {
                let down = state == ElementState::Pressed;
                match button {
                    MouseButton::Left => self.mouse.left = down,
                    MouseButton::Right => self.mouse.right = down,
                    _ => {}
                }
            }
            WindowEvent::CursorMoved { position, .. } => {
                let now = (position.x, position.y);
                if let Some(at) = self.mouse.at {
                    let (dx, dy) = ((now.0 - at.0) as f32, (now.1 - at.1) as f32);
                    let g = if self.mouse.right || (self.mouse.left && self.mouse.shift) {
                        Some(Gesture::Pan { dx, dy })
                    } else if self.mouse.left {
                        Some(Gesture::Orbit { dx, dy })
                    } else {
                        None
                    };
                    if let Some(g) = g {
                        self.gesture(g);
                    }
                }
                self.mouse.at = Some(now);
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let notches = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y,
                    MouseScrollDelta::PixelDelta(p) => (p.y / 40.0) as f32,
                };
                self.gesture(Gesture::Zoom { notches });
            }
            WindowEvent::KeyboardInput { event, .. } if event.state == ElementState::Pressed => {
                let name = match &event.logical_key {
                    Key::Character(c) => c.to_string(),
                    Key::Named(NamedKey::Escape) => "Escape".to_string(),
                    _ => return Ok(false),
                };
                if let Some(a) = controls::action_for(&name) {
                    return self.act(args, a);
                }
            }
            _ => {}
        }
        Ok(false)
    }

    pub(super) fn gesture(&mut self, g: Gesture) {
        let h = self.window_size().1;
        self.camera.apply(g, h);
        self.changed();
    }

    /// Runs a key's action; true to quit.
    pub(super) fn act(&mut self, args: &RenderArgs, a: Action) -> Result<bool> {
        match self.settings.apply(a) {
            Effect::Redraw => self.changed(),
            Effect::Rebuild => {
                self.rebuild()?;
                self.changed();
            }
            Effect::ToggleMode => match (self.mode, self.cast.is_some()) {
                (_, false) => log::warn!("a scene file is only ray traced"),
                (Mode::Cast, true) => {
                    self.mode = Mode::Trace;
                    self.changed();
                }
                (Mode::Trace, true) => {
                    self.mode = Mode::Cast;
                    self.changed();
                }
            },
            Effect::Screenshot => self.save_exr(args)?,
            Effect::ResetCamera => {
                self.camera.reset();
                self.changed();
            }
            Effect::Help => eprintln!("{}", controls::HELP),
            Effect::Quit => return Ok(true),
            Effect::Refused(why) => log::warn!("{why}"),
        }
        Ok(false)
    }

    /// A new ray caster for the gradient mode in the settings.
    pub(super) fn rebuild(&mut self) -> Result<()> {
        let Some(cast) = self.cast.as_mut() else {
            return Ok(());
        };
        if matches!(cast.renderer, Some(super::CastRenderer::Lod(_))) {
            log::warn!("the gradient key is for --lod N; --lod auto takes --gradient exact or filtered when the viewer starts");
            return Ok(());
        }
        if let Some(old) = cast.renderer.take() {
            old.destroy(&self.device)?;
        }
        let mut options = cast.brick_options;
        options.gradient = self.settings.gradient;
        cast.renderer = Some(super::CastRenderer::Bricks(Box::new(BrickRenderer::new(
            &self.device,
            Arc::clone(&cast.source),
            cast.geometry,
            options,
        )?)));
        Ok(())
    }

    pub(super) fn save_exr(&mut self, args: &RenderArgs) -> Result<()> {
        let Some(shown) = &self.last_full else {
            log::warn!("no full-quality frame yet to save");
            return Ok(());
        };
        // Copied back on request (the present path never reads it back).
        let image = shown.to_host(&self.device)?;
        self.exr_shots += 1;
        let stem = args
            .output
            .file_stem()
            .map_or("render".into(), |s| s.to_string_lossy());
        let path = args
            .output
            .with_file_name(format!("{stem}-view-{}.exr", self.exr_shots));
        let png = image
            .save(&path, args.background.to_array())
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} and {}", path.display(), png.display());
        Ok(())
    }

    /// Writes the transfer function in use as `render --tf` reads it (the
    /// script's `tf-save:`, the panel's `save`).
    pub(super) fn save_tf(&self, p: &std::path::Path) -> Result<()> {
        let Some(cast) = self.cast.as_ref() else {
            anyhow::bail!("tf-save:{}: the window ray traces a scene", p.display());
        };
        let tf = self.tf(cast)?;
        std::fs::write(p, serde_json::to_string_pretty(&tf)?)
            .with_context(|| format!("writing {}", p.display()))?;
        eprintln!("wrote {} (the transfer function in use)", p.display());
        Ok(())
    }

    /// Uses the transfer function of `p` as `render --tf` reads it (a
    /// ParaView preset spread over the preset range); the script's `tf:`,
    /// the panel's `load`.
    pub(super) fn load_tf(&mut self, p: &std::path::Path) -> Result<()> {
        let Some(cast) = self.cast.as_ref() else {
            anyhow::bail!("tf:{}: the window ray traces a scene", p.display());
        };
        let range = cast.preset_range;
        let tf = flexblock_raytrace::TransferFunction::load_in(p, || Ok(range))
            .with_context(|| format!("loading the transfer function {}", p.display()))?;
        self.settings.tf = controls::TfChoice::Edited(Box::new(tf));
        self.changed();
        Ok(())
    }

    /// Runs a script step; true to quit.
    pub(super) fn step(&mut self, args: &RenderArgs, step: Step) -> Result<bool> {
        match step {
            Step::Shot(p) => {
                // Present the settled view once more, copied before present.
                self.shot = Some(p);
                self.window.request_redraw();
            }
            Step::Resize(w, h) => {
                self.awaiting = Some((w, h));
                if let Some(now) = self.window.request_inner_size(PhysicalSize::new(w, h)) {
                    if (now.width, now.height) == (w, h) {
                        self.changed();
                    }
                }
            }
            Step::Gesture(g) => self.gesture(g),
            Step::Key(k) => {
                if let Some(a) = controls::action_for(&k) {
                    return self.act(args, a);
                }
            }
            Step::Hold(d) => self.hold_until = Some(Instant::now() + d),
            Step::Panel(on) => {
                if let Some(p) = self.panel.as_mut() {
                    p.visible = on;
                }
                self.window.request_redraw();
            }
            Step::ClipBox(b) => {
                self.settings.clip.keep_box = Some(b);
                self.changed();
            }
            Step::ClipPlane(p) => {
                self.settings.clip.plane = Some(p);
                self.changed();
            }
            Step::TfSave(p) => self.save_tf(&p)?,
            Step::Tf(p) => self.load_tf(&p)?,
            Step::TfPoint([value, r, g, b, a]) => {
                let Some(cast) = self.cast.as_ref() else {
                    anyhow::bail!("tf-point: the window ray traces a scene");
                };
                let point = flexblock_raytrace::ControlPoint {
                    value,
                    rgba: [r, g, b, a],
                };
                let tf = super::tf_editor::with_point(&self.tf(cast)?, point)?;
                self.settings.tf = controls::TfChoice::Edited(Box::new(tf));
                self.changed();
            }
            Step::Slice(c) => {
                if let Some(s) = self.slices.as_mut() {
                    s.set_crosshair(c);
                }
                self.window.request_redraw();
            }
            Step::ShotSlices(p) => {
                // Made again here: the panel may be hidden, and the
                // crosshair moved since the last present.
                let Some(cast) = self.cast.as_ref() else {
                    anyhow::bail!("shot-slices:{}: the window ray traces a scene", p.display());
                };
                let tf = self.tf(cast)?;
                self.update_slices(&tf)?;
                if let Some(s) = self.slices.as_ref() {
                    s.save(&p)?;
                }
            }
            Step::ShotUi(p) => {
                if self.panel.as_ref().is_none_or(|p| !p.visible) {
                    anyhow::bail!("shot-ui:{}: no panel is shown (panel:on, or a device that draws into the window)", p.display());
                }
                self.shot_ui = Some(p);
                self.window.request_redraw();
            }
            Step::UiClick(x, y) => {
                if let Some(p) = self.panel.as_mut() {
                    p.pointer(&self.window, (x, y), None);
                    p.pointer(&self.window, (x, y), Some(true));
                    p.pointer(&self.window, (x, y), Some(false));
                }
                self.window.request_redraw();
            }
            Step::UiDrag(x0, y0, x1, y1) => {
                if let Some(p) = self.panel.as_mut() {
                    p.pointer(&self.window, (x0, y0), None);
                    p.pointer(&self.window, (x0, y0), Some(true));
                    // In steps, as a hand moves: egui starts a drag after
                    // a few points of motion.
                    for k in 1..=4 {
                        let f = k as f32 / 4.0;
                        p.pointer(&self.window, (x0 + f * (x1 - x0), y0 + f * (y1 - y0)), None);
                    }
                    p.pointer(&self.window, (x1, y1), Some(false));
                }
                self.window.request_redraw();
            }
            Step::Quit => return Ok(true),
        }
        Ok(false)
    }
}
