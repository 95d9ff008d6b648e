//! `flexblock view`: a window on the same frame path as `render`. Each
//! frame is a `BrickRenderer` frame (bricks streamed through the same
//! bounded pool, residency kept across frames); its image is encoded with
//! the PNG writer's formula and copied into a swapchain image (lavapipe
//! cannot store to sRGB swapchain formats). Frames in flight each have
//! their own staging buffer and acquire semaphore; see `engine::present`.
//!
//! While the camera moves the window shows coarse frames and refines once
//! input is quiet (`refine`); `--script` drives it for tests and demos.

mod camera;
mod controls;
mod refine;
mod script;

use crate::render::{self, RenderArgs, Setup};
use anyhow::{bail, Context, Result};
use camera::{Gesture, OrbitCamera};
use clap::Args;
use controls::{Action, Effect, TfChoice, ViewSettings};
use flexblock_engine::present::{self, Presented, Swapchain, TexelOrder, FRAMES_IN_FLIGHT};
use flexblock_engine::{BrickRenderer, Buffer, BufferDesc, Device, Frame, FrameStats};
use flexblock_raytrace::{Image, Phong, TransferFunction};
use refine::{Next, Quality, Refinement};
use script::Step;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use winit::application::ApplicationHandler;
use winit::dpi::PhysicalSize;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::raw_window_handle::{HasDisplayHandle, HasWindowHandle};
use winit::window::{Window, WindowId};

/// Options of `flexblock view`: those of `render` (input, camera, quality
/// knobs, `--size` for the window), plus a script.
#[derive(Args, Debug)]
pub struct ViewArgs {
    #[command(flatten)]
    pub render: RenderArgs,

    /// Steps to run, each once the window has settled (streaming and
    /// refinement done): shot:PATH.png (the swapchain image, copied before
    /// present), resize:WxH, drag:DX:DY, pan:DX:DY, zoom:NOTCHES, key:K,
    /// hold:SECONDS (keep the window open), quit. E.g. --script shot:out/a.png,drag:100:0,shot:out/b.png,quit
    #[arg(long, value_name = "STEPS")]
    pub script: Option<String>,

    /// New bricks streamed per frame when the pool holds the view (the
    /// rest arrive over the next frames, front first, so the window never
    /// waits for all of them); 0 streams everything each frame needs.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub stream_per_frame: usize,
}

/// Runs `flexblock view`.
pub fn run(args: &ViewArgs) -> Result<()> {
    if args.render.nodes.is_some() || args.render.partition.is_some() {
        bail!(
            "the viewer renders with one node; --nodes and --partition are for `flexblock render`"
        );
    }
    let script = match &args.script {
        Some(s) => script::parse(s)?,
        None => Vec::new(),
    };
    let event_loop = EventLoop::new()
        .context("cannot open a window (no display? run under xvfb-run, or set DISPLAY)")?;
    let mut app = App {
        args,
        script: script.into(),
        viewer: None,
        error: None,
    };
    event_loop.run_app(&mut app)?;
    if let Some(e) = app.error {
        return Err(e);
    }
    Ok(())
}

struct App<'a> {
    args: &'a ViewArgs,
    script: VecDeque<Step>,
    viewer: Option<Viewer>,
    error: Option<anyhow::Error>,
}

impl App<'_> {
    fn fail(&mut self, el: &ActiveEventLoop, e: anyhow::Error) {
        if self.error.is_none() {
            self.error = Some(e);
        }
        self.close();
        el.exit();
    }

    fn close(&mut self) {
        if let Some(v) = self.viewer.take() {
            if let Err(e) = v.close(self.args.render.json) {
                self.error.get_or_insert(e);
            }
        }
    }
}

impl ApplicationHandler for App<'_> {
    fn resumed(&mut self, el: &ActiveEventLoop) {
        if self.viewer.is_some() {
            return;
        }
        match Viewer::open(el, self.args) {
            Ok(v) => self.viewer = Some(v),
            Err(e) => self.fail(el, e),
        }
    }

    fn window_event(&mut self, el: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let Some(v) = self.viewer.as_mut() else {
            return;
        };
        let result = match event {
            WindowEvent::CloseRequested => {
                self.close();
                el.exit();
                return;
            }
            WindowEvent::RedrawRequested => v.redraw(&self.args.render),
            other => v.input(&self.args.render, other).map(|quit| {
                if quit {
                    self.script.clear();
                    self.script.push_back(Step::Quit);
                }
            }),
        };
        if let Err(e) = result {
            self.fail(el, e);
        }
    }

    fn about_to_wait(&mut self, el: &ActiveEventLoop) {
        let Some(v) = self.viewer.as_mut() else {
            return;
        };
        match v.refine.next(Instant::now()) {
            Next::Draw(_) => {
                v.window.request_redraw();
                el.set_control_flow(ControlFlow::Wait);
            }
            Next::WaitUntil(t) => el.set_control_flow(ControlFlow::WaitUntil(t)),
            Next::Idle => {
                match v.hold_until.filter(|&t| t > Instant::now()) {
                    Some(t) => el.set_control_flow(ControlFlow::WaitUntil(t)),
                    None => el.set_control_flow(ControlFlow::Wait),
                }
                if !v.ready_for_script() {
                    return;
                }
                let Some(step) = self.script.pop_front() else {
                    return;
                };
                match v.step(&self.args.render, step) {
                    Ok(true) => {
                        self.close();
                        el.exit();
                    }
                    Ok(false) => {}
                    Err(e) => self.fail(el, e),
                }
            }
        }
    }

    fn exiting(&mut self, _el: &ActiveEventLoop) {
        self.close();
    }
}

/// Mouse state between events.
#[derive(Debug, Default)]
struct Mouse {
    at: Option<(f64, f64)>,
    left: bool,
    right: bool,
    shift: bool,
}

/// The window and everything it renders with.
struct Viewer {
    setup: Setup,
    renderer: Option<BrickRenderer>,
    swapchain: Option<Swapchain>,
    /// Per frame in flight: sRGB texels for the swapchain image.
    staging: [Option<Buffer>; FRAMES_IN_FLIGHT],
    camera: OrbitCamera,
    settings: ViewSettings,
    /// The settings of the last frame that rendered.
    good: ViewSettings,
    given_tf: TransferFunction,
    preset_range: (f32, f32),
    refine: Refinement,
    mouse: Mouse,
    /// A screenshot to take on the next settled frame.
    shot: Option<PathBuf>,
    /// A size asked for by the script, not yet reached.
    awaiting: Option<(u32, u32)>,
    /// The script waits until then (`hold`).
    hold_until: Option<Instant>,
    last_full: Option<Image>,
    frames: u64,
    exr_shots: u32,
    started: Instant,
    /// Dropped last: the device's surface belongs to it.
    window: Arc<Window>,
}

impl Viewer {
    fn open(el: &ActiveEventLoop, view: &ViewArgs) -> Result<Self> {
        let args = &view.render;
        let attrs = Window::default_attributes()
            .with_title("flexblock")
            .with_inner_size(PhysicalSize::new(args.size.0, args.size.1));
        let window = Arc::new(el.create_window(attrs).context("creating the window")?);
        let display = window
            .display_handle()
            .context("window display handle")?
            .as_raw();
        let handle = window.window_handle().context("window handle")?.as_raw();
        let mut setup = render::setup_with(args, |o| Device::for_window(o, display, handle))?;
        setup.brick_options.upload_cap =
            (view.stream_per_frame > 0).then_some(view.stream_per_frame);
        let renderer = BrickRenderer::new(
            &setup.device,
            Arc::clone(&setup.source),
            setup.geometry,
            setup.brick_options,
        )?;
        let swapchain = Swapchain::new(&setup.device)?;
        let geometry = setup.geometry;
        let orbit = args.eye.is_none().then(|| {
            (
                args.azimuth,
                args.elevation,
                args.distance * geometry.diagonal(),
            )
        });
        let camera = OrbitCamera::new(
            render::camera(args, &geometry, 0.0),
            orbit,
            geometry.diagonal(),
        );
        let settings = ViewSettings {
            tf: TfChoice::Given,
            step_voxels: args.step,
            ert: args.ert,
            ert_on: args.ert,
            shading: args.shading,
            filter: setup.settings.filter,
            gradient: setup.brick_options.gradient,
        };
        let preset_range = render::preset_range(args, setup.source.ranges().value_range());
        eprintln!("{}", controls::HELP);
        Ok(Self {
            given_tf: setup.tf.clone(),
            setup,
            renderer: Some(renderer),
            swapchain: Some(swapchain),
            staging: Default::default(),
            camera,
            good: settings.clone(),
            settings,
            preset_range,
            refine: Refinement::default(),
            mouse: Mouse::default(),
            shot: None,
            awaiting: None,
            hold_until: None,
            last_full: None,
            frames: 0,
            exr_shots: 0,
            started: Instant::now(),
            window,
        })
    }

    fn window_size(&self) -> (u32, u32) {
        let s = self.window.inner_size();
        (s.width, s.height)
    }

    /// Settled, at the size the script asked for, no screenshot pending,
    /// not holding.
    fn ready_for_script(&self) -> bool {
        self.refine.settled()
            && self.shot.is_none()
            && self.awaiting.is_none_or(|s| s == self.window_size())
            && self.hold_until.is_none_or(|t| Instant::now() >= t)
    }

    fn changed(&mut self) {
        self.refine.changed(Instant::now());
        self.window.request_redraw();
    }

    /// Handles an input event; true when the user asked to quit.
    fn input(&mut self, args: &RenderArgs, event: WindowEvent) -> Result<bool> {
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

    fn gesture(&mut self, g: Gesture) {
        let h = self.window_size().1;
        self.camera.apply(g, h);
        self.changed();
    }

    /// Runs a key's action; true to quit.
    fn act(&mut self, args: &RenderArgs, a: Action) -> Result<bool> {
        match self.settings.apply(a) {
            Effect::Redraw => self.changed(),
            Effect::Rebuild => {
                self.rebuild()?;
                self.changed();
            }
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

    /// A new renderer for the gradient mode in the settings.
    fn rebuild(&mut self) -> Result<()> {
        let device = &self.setup.device;
        if let Some(old) = self.renderer.take() {
            old.destroy(device)?;
        }
        let mut options = self.setup.brick_options;
        options.gradient = self.settings.gradient;
        self.renderer = Some(BrickRenderer::new(
            device,
            Arc::clone(&self.setup.source),
            self.setup.geometry,
            options,
        )?);
        Ok(())
    }

    fn save_exr(&mut self, args: &RenderArgs) -> Result<()> {
        let Some(image) = &self.last_full else {
            log::warn!("no full-quality frame yet to save");
            return Ok(());
        };
        self.exr_shots += 1;
        let path = args.output.with_file_name(format!(
            "{}-view-{}.exr",
            args.output
                .file_stem()
                .map_or("render".into(), |s| s.to_string_lossy()),
            self.exr_shots
        ));
        let png = image
            .save(&path, args.background.to_array())
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} and {}", path.display(), png.display());
        Ok(())
    }

    /// Runs a script step; true to quit.
    fn step(&mut self, args: &RenderArgs, step: Step) -> Result<bool> {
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
            Step::Quit => return Ok(true),
        }
        Ok(false)
    }

    /// The transfer function the settings choose.
    fn tf(&self) -> Result<TransferFunction> {
        Ok(match self.settings.tf {
            TfChoice::Given => self.given_tf.clone(),
            TfChoice::Preset(p) => {
                TransferFunction::preset(p, self.preset_range.0, self.preset_range.1)?
            }
        })
    }

    fn redraw(&mut self, args: &RenderArgs) -> Result<()> {
        let window = self.window_size();
        if window.0 == 0 || window.1 == 0 {
            // Minimised: no swapchain, nothing to draw until it has an area.
            return Ok(());
        }
        let Next::Draw(q) = self.refine.next(Instant::now()) else {
            // Settled (an exposure, or a screenshot): present the settled
            // image again, nothing is rendered.
            return self.represent(args);
        };
        let (image, stats) = match self.render(q, window) {
            Ok(r) => r,
            Err(e) if self.settings != self.good => {
                log::warn!("{e:#}; going back to the previous settings");
                self.settings = self.good.clone();
                self.changed();
                return Ok(());
            }
            Err(e) => return Err(e),
        };
        self.good = self.settings.clone();
        let texels = image.to_rgb8(args.background.to_array());
        let shot = (q == Quality::Full).then(|| self.shot.take()).flatten();
        let presented = self.present(&image, &texels, shot.as_ref())?;
        let Presented::Shown(_) = presented else {
            // Out of date or minimised: keep the screenshot for the next try.
            self.shot = shot.or(self.shot.take());
            return Ok(());
        };
        self.frames += 1;
        self.refine.presented(q, stats.tiles_deferred == 0);
        if q == Quality::Full {
            self.last_full = Some(image);
        }
        self.report(args, q, window, &stats);
        Ok(())
    }

    /// Presents the last full-quality image again (taking a pending
    /// screenshot of it).
    fn represent(&mut self, args: &RenderArgs) -> Result<()> {
        let Some(image) = self.last_full.take() else {
            return Ok(());
        };
        let texels = image.to_rgb8(args.background.to_array());
        let shot = self.shot.take();
        let presented = self.present(&image, &texels, shot.as_ref());
        self.last_full = Some(image);
        if presented? == Presented::Skipped {
            self.shot = shot;
            self.window.request_redraw();
        }
        Ok(())
    }

    fn render(&mut self, q: Quality, window: (u32, u32)) -> Result<(Image, FrameStats)> {
        let tf = self.tf()?;
        let (w, h) = q.size(window);
        let mut settings = self.setup.settings;
        let min_spacing = self.setup.geometry.min_spacing();
        settings.step = self.settings.step_voxels * min_spacing;
        if q == Quality::Coarse {
            settings.step *= refine::COARSE_STEP;
        }
        settings.ert_threshold = self.settings.ert;
        settings.shading = self.settings.shading.then(Phong::default);
        settings.filter = self.settings.filter;
        let frame = Frame {
            camera: self.camera.camera(),
            tf: &tf,
            settings,
            width: w,
            height: h,
        };
        let Some(r) = self.renderer.as_mut() else {
            bail!("no renderer");
        };
        let (rendered, stats) = r.render(&self.setup.device, &frame)?;
        Ok((rendered.image, stats))
    }

    /// Copies `texels` (RGB of `image`'s size) into a swapchain image,
    /// scaled to it by nearest pixel, and presents it; with `shot`, also
    /// copies the image back before present and writes it as PNG.
    fn present(&mut self, image: &Image, rgb: &[u8], shot: Option<&PathBuf>) -> Result<Presented> {
        let device = &self.setup.device;
        let Some(swapchain) = self.swapchain.as_mut() else {
            bail!("no swapchain");
        };
        let staging = &mut self.staging;
        let window = self.window.inner_size();
        let readback: std::cell::RefCell<Option<(Buffer, u32, u32, TexelOrder)>> =
            Default::default();
        let read = |cmd, t: &present::Target| -> flexblock_engine::Result<()> {
            let size = u64::from(t.extent.width) * u64::from(t.extent.height) * 4;
            let buf = device.create_buffer("screenshot", BufferDesc::readback(size))?;
            present::read_texels(device, cmd, t, &buf);
            *readback.borrow_mut() = Some((buf, t.extent.width, t.extent.height, t.order));
            Ok(())
        };
        let presented = swapchain.frame(
            device,
            (window.width, window.height),
            |cmd, t| {
                let size = u64::from(t.extent.width) * u64::from(t.extent.height) * 4;
                let slot = &mut staging[t.slot];
                if slot.as_ref().is_none_or(|b| b.desc.size != size) {
                    if let Some(old) = slot.take() {
                        device.release_buffer_after(old, device.last_submission());
                    }
                    *slot =
                        Some(device.create_buffer("swapchain texels", BufferDesc::staging(size))?);
                }
                let Some(buf) = slot.as_mut() else {
                    return Err(flexblock_engine::Error::Unsupported("no staging".into()));
                };
                let Some(bytes) = buf.allocation.mapped_slice_mut() else {
                    return Err(flexblock_engine::Error::Unsupported(
                        "staging buffer is not mapped".into(),
                    ));
                };
                fill_texels(bytes, (image.width, image.height), rgb, t);
                present::copy_texels(device, cmd, buf, t);
                Ok(())
            },
            shot.is_some().then_some(&read as &dyn Fn(_, &_) -> _),
        )?;
        if let (Presented::Shown(sub), Some(path), Some((buf, w, h, order))) =
            (presented, shot, readback.into_inner())
        {
            device.wait(sub)?;
            let result = write_shot(&buf, w, h, order, path);
            device.destroy_buffer(buf);
            result?;
        }
        Ok(presented)
    }

    fn report(&self, args: &RenderArgs, q: Quality, window: (u32, u32), s: &FrameStats) {
        let settled = self.refine.settled();
        let state = match (q, settled) {
            (Quality::Coarse, _) => "coarse",
            (Quality::Full, true) => "settled",
            (Quality::Full, false) if s.tiles_deferred > 0 => "streaming",
            (Quality::Full, false) => "full",
        };
        let streaming = match s.tiles_deferred {
            0 => String::new(),
            n => format!(", {n} bricks to come"),
        };
        self.window.set_title(&format!(
            "flexblock: {:.1} ms, {} passes, {} uploads{streaming}, {} samples, {state} | {}",
            s.frame_ms,
            s.passes,
            s.uploaded,
            s.samples,
            self.settings.describe()
        ));
        if args.json {
            let line = serde_json::json!({
                "event": if settled { "settled" } else { "frame" },
                "frame": self.frames,
                "quality": state,
                "window": [window.0, window.1],
                "camera": self.camera.camera().describe(),
                "stats": s,
                "validation_messages": self.setup.device.validation_messages().len(),
            });
            crate::emit(&line.to_string());
        } else if settled {
            eprintln!(
                "settled: frame {} at {}x{}, {:.1} ms, {} passes, {} uploaded",
                self.frames, window.0, window.1, s.frame_ms, s.passes, s.uploaded
            );
        }
    }

    /// Releases the GPU side (before the window) and prints the summary.
    fn close(mut self, json: bool) -> Result<()> {
        let device = &self.setup.device;
        device.wait_idle()?;
        if let Some(r) = self.renderer.take() {
            r.destroy(device)?;
        }
        for b in self.staging.iter_mut().filter_map(Option::take) {
            device.destroy_buffer(b);
        }
        if let Some(s) = self.swapchain.take() {
            s.destroy(device)?;
        }
        let msgs = device.validation_messages();
        if json {
            let line = serde_json::json!({
                "event": "closed",
                "frames": self.frames,
                "seconds": self.started.elapsed().as_secs_f64(),
                "validation": device.info().validation,
                "validation_messages": msgs.len(),
            });
            crate::emit(&line.to_string());
        }
        for m in &msgs {
            log::warn!("validation: {m}");
        }
        Ok(())
    }
}

/// Fills a swapchain staging buffer from `rgb` (an image of `src` pixels),
/// scaled by nearest pixel to the target's extent, in its texel order.
fn fill_texels(bytes: &mut [u8], src: (u32, u32), rgb: &[u8], t: &present::Target) {
    let (tw, th) = (t.extent.width as usize, t.extent.height as usize);
    let (sw, sh) = (src.0 as usize, src.1 as usize);
    for y in 0..th {
        let sy = (y * sh / th).min(sh - 1);
        for x in 0..tw {
            let sx = (x * sw / tw).min(sw - 1);
            let s = &rgb[(sy * sw + sx) * 3..][..3];
            let d = &mut bytes[(y * tw + x) * 4..][..4];
            match t.order {
                TexelOrder::Rgba => d.copy_from_slice(&[s[0], s[1], s[2], 255]),
                TexelOrder::Bgra => d.copy_from_slice(&[s[2], s[1], s[0], 255]),
            }
        }
    }
}

fn write_shot(buf: &Buffer, w: u32, h: u32, order: TexelOrder, path: &PathBuf) -> Result<()> {
    let Some(bytes) = buf.allocation.mapped_slice() else {
        bail!("screenshot buffer is not mapped");
    };
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    for p in bytes[..(w * h * 4) as usize].chunks_exact(4) {
        match order {
            TexelOrder::Rgba => rgb.extend_from_slice(&p[..3]),
            TexelOrder::Bgra => rgb.extend_from_slice(&[p[2], p[1], p[0]]),
        }
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    image::save_buffer_with_format(
        path,
        &rgb,
        w,
        h,
        image::ColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "wrote {} ({w}x{h}, the swapchain image before present)",
        path.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexblock_engine::ash::vk;

    #[test]
    fn texels_scale_by_nearest_pixel_in_the_swapchain_order() {
        // A 2×1 image (red, blue) onto a 4×2 BGRA target.
        let rgb = [255, 0, 0, 0, 0, 255];
        let t = present::Target {
            image: vk::Image::null(),
            extent: vk::Extent2D {
                width: 4,
                height: 2,
            },
            order: TexelOrder::Bgra,
            slot: 0,
        };
        let mut out = vec![0u8; 4 * 2 * 4];
        fill_texels(&mut out, (2, 1), &rgb, &t);
        let px = |i: usize| &out[i * 4..i * 4 + 4];
        assert_eq!(px(0), [0, 0, 255, 255]);
        assert_eq!(px(1), [0, 0, 255, 255]);
        assert_eq!(px(2), [255, 0, 0, 255]);
        assert_eq!(px(7), [255, 0, 0, 255]);
        let t = present::Target {
            order: TexelOrder::Rgba,
            ..t
        };
        fill_texels(&mut out, (2, 1), &rgb, &t);
        assert_eq!(&out[..4], [255, 0, 0, 255]);
    }
}
