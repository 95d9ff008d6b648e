//! `flexblock view`: a window on the same frame path as `render`. Each
//! frame is a `BrickRenderer` frame (bricks streamed through the same
//! bounded pool, residency kept across frames) left on the GPU; it is
//! encoded with the PNG writer's formula into the swapchain image on the
//! GPU, with no readback (lavapipe cannot store to sRGB swapchain formats,
//! so the encoding writes 8-bit texels that a copy keeps). The CPU
//! tracer's frames go up through staging buffers. Frames in flight each
//! have their own staging and acquire semaphore; see `engine::present`.
//!
//! While the camera moves the window shows coarse frames and refines once
//! input is quiet (`refine`); `--script` drives it for tests and demos.

mod camera;
mod controls;
mod display;
mod events;
mod panel;
mod refine;
mod script;
mod slices;
mod tf_editor;
mod trace;
mod widgets;

use crate::render::{self, RenderArgs, Setup};
use anyhow::{bail, Context, Result};
use camera::OrbitCamera;
use clap::Args;
use controls::{TfChoice, ViewSettings};
use display::Shown;
use flexblock_engine::present::{Presented, Swapchain};
use flexblock_engine::trace::GpuWalker;
use flexblock_engine::{
    BrickOptions, BrickRenderer, Device, Frame, FrameStats, LodRenderer, LodStats, PresentEncoder,
};
use flexblock_partition::BrickSource;
use flexblock_raytrace::{Phong, RaycastSettings, TransferFunction, VolumeGeometry};
use refine::{Next, Quality, Refinement};
use script::Step;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use trace::{Look, TraceStats, TraceView};
use winit::application::ApplicationHandler;
use winit::dpi::PhysicalSize;
use winit::event::WindowEvent;
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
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
    /// present, without the panel), shot-ui:PATH.png (with it),
    /// resize:WxH, drag:DX:DY, pan:DX:DY, zoom:NOTCHES, key:K,
    /// hold:SECONDS (keep the window open), panel:on|off, tf:FILE.json,
    /// tf-point:V:R:G:B:A (set or add a control point), tf-save:FILE.json,
    /// clip-box:X0:X1:Y0:Y1:Z0:Z1, clip-plane:NX:NY:NZ:D (voxels of full
    /// resolution), slice:X:Y:Z (the slice views' crosshair),
    /// shot-slices:PREFIX (PREFIX-axial.png, -coronal.png, -sagittal.png),
    /// ui-click:X:Y, ui-drag:X0:Y0:X1:Y1 (pointer events into the panel;
    /// --json gives its layout), quit. E.g. --script shot:out/a.png,drag:100:0,shot:out/b.png,quit
    #[arg(long, value_name = "STEPS")]
    pub script: Option<String>,

    /// Under --lod N: new bricks streamed per frame when the pool holds
    /// the view (the rest arrive over the next frames, front first, so the
    /// window never waits for all of them); 0 streams everything each
    /// frame needs. Default 8. Under --lod auto (the default) the stream is
    /// bounded in bytes instead: --stream-bytes.
    #[arg(long, value_name = "N")]
    pub stream_per_frame: Option<usize>,

    /// Ray trace a scene file (as `flexblock trace`) instead of ray casting
    /// a volume; `t` on a volume ray traces it as a scene.
    #[arg(long, value_name = "SCENE.toml")]
    pub scene: Option<PathBuf>,

    /// The ray tracer the window uses: cpu, gpu (`trace --gpu`'s, on the
    /// window's device) or auto (the faster on the first traced frame,
    /// both traced once; the title names the one in use).
    #[arg(long, value_enum, default_value = "auto")]
    pub tracer: trace::TracerChoice,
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
            other if v.panel_takes(&other) => {
                // The panel changed: show the settled image again with it.
                v.window.request_redraw();
                Ok(())
            }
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
                    // A step that changes nothing (a screenshot to EXR, a
                    // refused key) wakes nothing: look at the next one soon.
                    Ok(false) if !self.script.is_empty() => {
                        el.set_control_flow(ControlFlow::WaitUntil(
                            Instant::now() + std::time::Duration::from_millis(10),
                        ));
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

/// The ray caster: `render`'s setup, less the device.
struct Cast {
    source: Arc<dyn BrickSource>,
    geometry: VolumeGeometry,
    /// The full-resolution grid (the clip's voxel coordinates).
    view_geometry: VolumeGeometry,
    given_tf: TransferFunction,
    settings: RaycastSettings,
    brick_options: BrickOptions,
    renderer: Option<CastRenderer>,
    preset_range: (f32, f32),
    /// The pyramid level `--lod N` renders (0 otherwise).
    level: usize,
}

/// What draws the window's ray-cast frames.
enum CastRenderer {
    /// One pyramid level, in as many passes as the pool needs (`--lod N`).
    Bricks(Box<BrickRenderer>),
    /// Each sample at the level it wants, one pass, bricks requested by
    /// the rays and streamed under `--stream-bytes` (`--lod auto`).
    Lod(Box<LodRenderer>),
}

impl CastRenderer {
    fn destroy(self, device: &Device) -> Result<()> {
        match self {
            CastRenderer::Bricks(r) => r.destroy(device)?,
            CastRenderer::Lod(r) => r.destroy(device)?,
        }
        Ok(())
    }
}

/// The ray caster `view` opens: `--lod auto` (the default) where the
/// store has levels, else one level.
fn cast_renderer(
    view: &ViewArgs,
    setup: &Setup,
    brick_options: &mut BrickOptions,
) -> Result<CastRenderer> {
    let args = &view.render;
    let auto = !matches!(args.lod, Some(render::LodArg::Level(_)));
    if auto {
        if let Some(levels) = crate::render_lod::levels(args, setup)? {
            if view.stream_per_frame.is_some() {
                bail!(
                    "--stream-per-frame counts bricks under --lod N; under --lod auto (the viewer's default) the stream is bounded in bytes: use --stream-bytes SIZE"
                );
            }
            let options = flexblock_engine::LodOptions {
                // Frames upload what the readers hold and never wait on
                // the disk: moving the camera stays smooth.
                wait_for_reads: false,
                ..crate::render_lod::options(args, setup)
            };
            return Ok(CastRenderer::Lod(Box::new(LodRenderer::new(
                &setup.device,
                levels,
                setup.geometry,
                options,
            )?)));
        }
    }
    let cap = view.stream_per_frame.unwrap_or(8);
    brick_options.upload_cap = (cap > 0).then_some(cap);
    Ok(CastRenderer::Bricks(Box::new(BrickRenderer::new(
        &setup.device,
        Arc::clone(&setup.source),
        setup.geometry,
        *brick_options,
    )?)))
}

/// Which integrator draws the window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    Cast,
    Trace,
}

/// What a frame did, for the title and the JSON lines.
enum Stats {
    Cast(Box<FrameStats>),
    Lod(Box<LodStats>),
    Trace(TraceStats),
}

impl Stats {
    /// Bricks still to stream (ray tracing streams nothing; a
    /// level-of-detail frame that has not converged still wants some).
    fn deferred(&self) -> usize {
        match self {
            Stats::Cast(s) => s.tiles_deferred,
            Stats::Lod(s) if s.converged => 0,
            Stats::Lod(s) => (s.lod_requests as usize).max(1),
            Stats::Trace(_) => 0,
        }
    }

    fn title(&self) -> String {
        match self {
            Stats::Cast(s) => {
                let streaming = match s.tiles_deferred {
                    0 => String::new(),
                    n => format!(", {n} bricks to come"),
                };
                format!(
                    "ray cast {:.1} ms, {} passes, {} uploads{streaming}, {} samples, \
                     pool {:.0} MiB of device memory ({} slots)",
                    s.frame_ms,
                    s.passes,
                    s.uploaded,
                    s.samples,
                    s.pool_bytes as f64 / f64::from(1u32 << 20),
                    s.pool_slots
                )
            }
            Stats::Lod(s) => {
                let total = s.levels_sampled.iter().sum::<u64>().max(1) as f64;
                let mix: Vec<String> = s
                    .levels_sampled
                    .iter()
                    .enumerate()
                    .filter(|(_, &n)| n > 0)
                    .map(|(l, &n)| format!("L{l} {:.0}%", 100.0 * n as f64 / total))
                    .collect();
                let wanted = match s.converged {
                    true => "all resident".to_string(),
                    false => format!(
                        "{:.1} MiB still wanted",
                        s.lod_bytes_wanted as f64 / f64::from(1u32 << 20)
                    ),
                };
                let mib = |b: u64| b as f64 / f64::from(1u32 << 20);
                format!(
                    "ray cast (lod auto) {:.1} ms, {}, {wanted}, bias {}, {} samples, \
                     {} of {} bricks resident, {:.0} MiB of device memory ({:.0} MiB pool)",
                    s.frame_ms,
                    mix.join(" "),
                    s.lod_bias,
                    s.samples,
                    s.resident,
                    s.pool_slots,
                    mib(s.device_bytes),
                    mib(s.pool_bytes)
                )
            }
            Stats::Trace(s) => format!(
                "ray traced ({}) {:.1} ms, {} rays ({} shadow, {} reflection, {} refraction), {} fetches",
                s.tracer.name(),
                s.frame_ms,
                s.rays,
                s.shadow_rays,
                s.reflection_rays,
                s.refraction_rays,
                s.fetches
            ),
        }
    }

    fn frame_ms(&self) -> f64 {
        match self {
            Stats::Cast(s) => s.frame_ms,
            Stats::Lod(s) => s.frame_ms,
            Stats::Trace(s) => s.frame_ms,
        }
    }

    fn json(&self) -> serde_json::Value {
        match self {
            Stats::Cast(s) => serde_json::json!(s),
            Stats::Lod(s) => serde_json::json!(s),
            Stats::Trace(s) => serde_json::json!(s),
        }
    }
}

/// The value histogram of the store the arguments render (the manifest's),
/// for the panel.
fn store_histogram(args: &RenderArgs) -> Option<(Vec<u64>, (f32, f32))> {
    let dir = render::store_dir(args)?;
    let s = flexblock_partition::store::StoreBricks::open(&dir).ok()?;
    let h = s.manifest().histogram.clone()?;
    Some((h.bins, (h.min, h.max)))
}

/// The window and everything it renders with.
struct Viewer {
    device: Device,
    cast: Option<Cast>,
    trace: Option<TraceView>,
    /// The look the traced volume scene was built with (`None`: a scene
    /// file, whose look is its own).
    traced_look: Option<Look>,
    mode: Mode,
    swapchain: Option<Swapchain>,
    staging: display::Staging,
    camera: OrbitCamera,
    settings: ViewSettings,
    /// The settings of the last frame that rendered.
    good: ViewSettings,
    refine: Refinement,
    mouse: Mouse,
    /// A screenshot to take when the settled image is next presented.
    shot: Option<PathBuf>,
    /// A size asked for by the script, not yet reached.
    awaiting: Option<(u32, u32)>,
    /// The script waits until then (`hold`).
    hold_until: Option<Instant>,
    last_full: Option<Shown>,
    encoder: PresentEncoder,
    /// The panel (made at the first present, once the swapchain's format
    /// is known; `None` where the device cannot draw into its images).
    panel: Option<panel::Panel>,
    /// The panel was tried (made or found impossible).
    panel_tried: bool,
    /// A screenshot with the panel to take at the next present.
    shot_ui: Option<PathBuf>,
    /// The store's value histogram (the panel's).
    histogram: Option<(Vec<u64>, (f32, f32))>,
    /// The linked slice views (ray casting only).
    slices: Option<slices::SliceViews>,
    /// The panel layout last written to `--json`.
    emitted_layout: Option<tf_editor::Layout>,
    /// `--tracer`, the tracer it settled on, and the GPU tracer's walker.
    tracer_choice: trace::TracerChoice,
    tracer: Option<trace::Tracer>,
    walker: Option<GpuWalker>,
    /// The last frame's figures, for the panel.
    last_title: String,
    /// Host time of the last present (encoding, the panel, the submit).
    present_ms: f64,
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
        let (device, cast, trace, camera) = match &view.scene {
            Some(scene) => {
                let device = Device::for_window(&render::device_options(args), display, handle)?;
                let trace = TraceView::load(scene)?;
                let camera = OrbitCamera::new(trace.camera(), None, trace.diagonal());
                (device, None, Some(trace), camera)
            }
            None => {
                let setup = render::setup_with(args, |o| Device::for_window(o, display, handle))?;
                let mut brick_options = setup.brick_options;
                let renderer = cast_renderer(view, &setup, &mut brick_options)?;
                let Setup {
                    source,
                    geometry,
                    view_geometry,
                    value_range,
                    tf,
                    settings,
                    device,
                    ..
                } = setup;
                let orbit = args.eye.is_none().then(|| {
                    (
                        args.azimuth,
                        args.elevation,
                        args.distance * view_geometry.diagonal(),
                    )
                });
                // Placed by the full-resolution grid, as `render` places it
                // at every `--lod`.
                let camera = OrbitCamera::new(
                    render::camera(args, &view_geometry, 0.0),
                    orbit,
                    view_geometry.diagonal(),
                );
                let preset_range = render::preset_range(args, value_range);
                let cast = Cast {
                    source,
                    geometry,
                    view_geometry,
                    given_tf: tf,
                    settings,
                    brick_options,
                    renderer: Some(renderer),
                    preset_range,
                    level: match args.lod {
                        Some(render::LodArg::Level(n)) => n as usize,
                        _ => 0,
                    },
                };
                (device, Some(cast), None, camera)
            }
        };
        let swapchain = Swapchain::new(&device)?;
        let slices = cast
            .as_ref()
            .map(|c| slices::SliceViews::new(c.view_geometry.dims));
        // The store's histogram (an older store may have none), or one
        // computed now for a volume file (held in memory already).
        let histogram = match (render::store_dir(args), &cast) {
            (Some(_), _) => store_histogram(args),
            (None, Some(c)) => slices::histogram(c.source.as_ref(), 256).unwrap_or_else(|e| {
                log::warn!("no histogram: {e:#}");
                None
            }),
            (None, None) => None,
        };
        let settings = ViewSettings {
            tf: TfChoice::Given,
            step_voxels: args.step,
            ert: args.ert,
            ert_on: args.ert,
            shading: args.shading,
            filter: cast
                .as_ref()
                .map_or(flexblock_raytrace::Filter::Exact, |c| c.settings.filter),
            gradient: cast.as_ref().map_or(flexblock_engine::Gradient::Auto, |c| {
                c.brick_options.gradient
            }),
            clip: controls::ClipVoxels {
                keep_box: args.clip_box,
                plane: args.clip_plane,
            },
        };
        eprintln!("{}", controls::HELP);
        let encoder = PresentEncoder::new(&device)?;
        Ok(Self {
            device,
            mode: if cast.is_some() {
                Mode::Cast
            } else {
                Mode::Trace
            },
            cast,
            trace,
            traced_look: None,
            swapchain: Some(swapchain),
            staging: display::Staging::default(),
            camera,
            good: settings.clone(),
            settings,
            refine: Refinement::default(),
            mouse: Mouse::default(),
            shot: None,
            awaiting: None,
            hold_until: None,
            last_full: None,
            encoder,
            panel: None,
            panel_tried: false,
            shot_ui: None,
            histogram,
            slices,
            emitted_layout: None,
            tracer_choice: view.tracer,
            tracer: None,
            walker: None,
            last_title: String::new(),
            present_ms: 0.0,
            frames: 0,
            exr_shots: 0,
            started: Instant::now(),
            window,
        })
    }

    /// Gives `event` to the panel first; true when it took it (`F1`
    /// toggles it whatever the pointer is over).
    fn panel_takes(&mut self, event: &WindowEvent) -> bool {
        let Some(p) = self.panel.as_mut() else {
            return false;
        };
        if let WindowEvent::KeyboardInput { event: k, .. } = event {
            if k.state == winit::event::ElementState::Pressed
                && k.logical_key == winit::keyboard::Key::Named(winit::keyboard::NamedKey::F1)
            {
                p.visible = !p.visible;
                return true;
            }
        }
        p.on_event(&self.window, event)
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
            && self.shot_ui.is_none()
            && self.panel.as_ref().is_none_or(|p| !p.busy())
            && self.awaiting.is_none_or(|s| s == self.window_size())
            && self.hold_until.is_none_or(|t| Instant::now() >= t)
    }

    fn changed(&mut self) {
        self.refine.changed(Instant::now());
        self.window.request_redraw();
    }

    fn redraw(&mut self, args: &RenderArgs) -> Result<()> {
        let window = self.window_size();
        if window.0 == 0 || window.1 == 0 {
            // Minimised: no swapchain, nothing to draw until it has an area.
            return Ok(());
        }
        let counted = self.device.counters();
        let Next::Draw(q) = self.refine.next(Instant::now()) else {
            // Settled (an exposure, or a screenshot): present the settled
            // image again, nothing is rendered.
            return self.represent(args);
        };
        let (image, stats) = match self.render(args, q, window) {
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
        let shot = (q == Quality::Full).then(|| self.shot.take()).flatten();
        let shown_at = Instant::now();
        let presented = self.show(args, &image, shot.as_deref());
        self.present_ms = shown_at.elapsed().as_secs_f64() * 1e3;
        let presented = match presented {
            Ok(p) => p,
            Err(e) => {
                image.release(&self.device);
                return Err(e);
            }
        };
        if presented == Presented::Skipped {
            // Out of date or minimised: keep the screenshot for the next try.
            self.shot = shot.or(self.shot.take());
            image.release(&self.device);
            return Ok(());
        }
        self.frames += 1;
        self.refine.presented(q, stats.deferred() == 0);
        if q == Quality::Full {
            if let Some(old) = self.last_full.replace(image) {
                old.release(&self.device);
            }
        } else {
            image.release(&self.device);
        }
        let host = self.device.counters().since(&counted);
        self.report(args, q, window, &stats, &host);
        Ok(())
    }

    fn show(
        &mut self,
        args: &RenderArgs,
        image: &Shown,
        shot: Option<&std::path::Path>,
    ) -> Result<Presented> {
        let status = self.status();
        let tf = match &self.cast {
            Some(c) => self.tf(c)?,
            None => TransferFunction::preset("default", 0.0, 1.0)?,
        };
        let shown = self.panel.as_ref().is_some_and(|p| p.visible) && self.mode == Mode::Cast;
        if shown {
            if let Err(e) = self.update_slices(&tf) {
                log::warn!("the slice views: {e:#}");
            }
        }
        let crosshair_px = if shown { self.crosshair_px() } else { None };
        let Some(swapchain) = self.swapchain.as_mut() else {
            bail!("no swapchain");
        };
        let window = self.window.inner_size();
        let size = (window.width, window.height);
        if !self.panel_tried && swapchain.ensure(&self.device, size)? {
            self.panel_tried = true;
            if swapchain.renders() {
                let format = swapchain.format().format;
                let histogram = self.histogram.take();
                if args.json {
                    // What the panel's histogram shows (the store's).
                    let line = serde_json::json!({
                        "event": "panel",
                        "histogram": histogram.as_ref().map(|(bins, (min, max))| {
                            serde_json::json!({"min": min, "max": max, "bins": bins})
                        }),
                    });
                    crate::emit(&line.to_string());
                }
                match panel::Panel::new(&self.device, &self.window, format, histogram) {
                    Ok(p) => self.panel = Some(p),
                    Err(e) => log::warn!("no panel: {e:#}"),
                }
            } else {
                log::info!("the swapchain's images cannot be drawn into: no panel");
            }
        }
        let device = &self.device;
        let (dims, preset_range) = self.cast.as_ref().map_or(([1; 3], (0.0, 1.0)), |c| {
            (c.view_geometry.dims, c.preset_range)
        });
        let inputs = panel::Inputs {
            tf: &tf,
            clip: self.settings.clip,
            dims,
            preset_range,
            slices: self.slices.as_mut().filter(|_| shown),
            crosshair_px,
        };
        let (drawn, edits) = match self.panel.as_mut() {
            Some(p) => match p.run(device, &self.window, &status, inputs)? {
                Some((d, e)) => (Some(d), e),
                None => (None, panel::Edits::default()),
            },
            None => (None, panel::Edits::default()),
        };
        if let Some(s) = self.slices.as_mut() {
            s.fresh = false;
        }
        if args.json {
            // The panel's layout whenever it changes (a selection, a
            // resize), so a script can aim at what a click revealed.
            let now = self.panel.as_ref().and_then(|p| p.layout.clone());
            if now.is_some() && now != self.emitted_layout {
                let line = serde_json::json!({"event": "layout", "panel": now});
                crate::emit(&line.to_string());
                self.emitted_layout = now;
            }
        }
        let shot_ui = self.shot_ui.clone();
        let panel = &mut self.panel;
        let mut draw = |cmd, view, extent| match (panel.as_mut(), drawn.as_ref()) {
            (Some(p), Some(d)) => p.record(device, cmd, (view, extent), d),
            _ => Ok(()),
        };
        let overlay = drawn.is_some().then_some((
            &mut draw as flexblock_engine::present::OverlayDraw<'_>,
            shot_ui.as_deref(),
        ));
        let presenter = display::Presenter {
            device,
            swapchain,
            staging: &mut self.staging,
            encoder: &mut self.encoder,
            panel: overlay,
        };
        let presented = display::show(presenter, size, image, args.background.to_array(), shot)?;
        if presented != Presented::Skipped && drawn.is_some() {
            self.shot_ui = None;
        }
        if let Some(p) = self.panel.as_mut() {
            p.presented(&self.device)?;
        }
        let edited = edits.tf.is_some() || edits.clip.is_some();
        if let Some(tf) = edits.tf {
            self.settings.tf = TfChoice::Edited(Box::new(tf));
        }
        if let Some(c) = edits.clip {
            self.settings.clip = c;
        }
        // A file the panel could not read or write is said, and the window
        // stays open.
        let file = match edits.file {
            Some(tf_editor::FileAction::Load(p)) => self.load_tf(&p),
            Some(tf_editor::FileAction::Save(p)) => self.save_tf(&p),
            None => Ok(()),
        };
        if let Err(e) = file {
            log::warn!("{e:#}");
        }
        if edits.crosshair {
            // New slices and the crosshair's new place: shown again.
            self.window.request_redraw();
        }
        if edited {
            // An edit re-renders at once (refining as any change does).
            self.changed();
        } else if self.panel.as_ref().is_some_and(panel::Panel::busy) {
            // Synthetic input waits for frames of its own.
            self.window.request_redraw();
        }
        Ok(presented)
    }

    /// Makes the slice images again where the crosshair, the level the 3D
    /// view has resident, or the transfer function changed.
    fn update_slices(&mut self, tf: &TransferFunction) -> Result<()> {
        let (Some(cast), Some(s)) = (self.cast.as_ref(), self.slices.as_mut()) else {
            return Ok(());
        };
        let src = match cast.renderer.as_ref() {
            Some(CastRenderer::Lod(r)) => {
                let levels = r.sources();
                let resident: std::collections::HashSet<(usize, usize)> =
                    r.resident().into_iter().collect();
                let finest = slices::smallest_useful(levels, 512);
                let l = slices::resident_level(
                    levels,
                    &resident,
                    s.crosshair,
                    (finest, r.pinned_level()),
                );
                slices::SliceSource {
                    bricks: Arc::clone(&levels[l]),
                    level: l,
                }
            }
            Some(CastRenderer::Bricks(_)) => slices::SliceSource {
                bricks: Arc::clone(&cast.source),
                level: cast.level,
            },
            None => return Ok(()),
        };
        s.update(&src, tf)?;
        Ok(())
    }

    /// Where the crosshair's point is in the window, in points.
    fn crosshair_px(&self) -> Option<(f32, f32)> {
        let (cast, s) = (self.cast.as_ref()?, self.slices.as_ref()?);
        let g = &cast.view_geometry;
        let p = g.origin + glam::Vec3::from(s.crosshair) * g.spacing;
        let (w, h) = self.window_size();
        let (x, y) = self
            .camera
            .camera()
            .rays(w.max(1), h.max(1))
            .ok()?
            .project(p)?;
        let k = self.window.scale_factor() as f32;
        Some((x / k, y / k))
    }

    /// The panel's lines: the mode, the last frame's figures, the knobs.
    fn status(&self) -> panel::Status {
        let mut lines = vec![self.last_title.clone()];
        lines.push(self.settings.describe());
        panel::Status { lines }
    }

    /// Presents the last full-quality image again (taking a pending
    /// screenshot of it).
    fn represent(&mut self, args: &RenderArgs) -> Result<()> {
        let Some(image) = self.last_full.take() else {
            return Ok(());
        };
        let shot = self.shot.take();
        let presented = self.show(args, &image, shot.as_deref());
        self.last_full = Some(image);
        if presented? == Presented::Skipped {
            self.shot = shot;
            self.window.request_redraw();
        }
        Ok(())
    }

    fn render(
        &mut self,
        args: &RenderArgs,
        q: Quality,
        window: (u32, u32),
    ) -> Result<(Shown, Stats)> {
        let size = q.size(window);
        match self.mode {
            Mode::Cast => self.cast(q, size),
            Mode::Trace => self.trace(args, size),
        }
    }

    /// The transfer function the settings choose.
    fn tf(&self, cast: &Cast) -> Result<TransferFunction> {
        Ok(match &self.settings.tf {
            TfChoice::Given => cast.given_tf.clone(),
            TfChoice::Edited(tf) => (**tf).clone(),
            TfChoice::Preset(p) => {
                TransferFunction::preset(p, cast.preset_range.0, cast.preset_range.1)?
            }
        })
    }

    fn cast(&mut self, q: Quality, (w, h): (u32, u32)) -> Result<(Shown, Stats)> {
        let Some(cast) = self.cast.as_ref() else {
            bail!("nothing to ray cast");
        };
        let tf = self.tf(cast)?;
        let mut settings = cast.settings;
        settings.step = self.settings.step_voxels * cast.geometry.min_spacing();
        if q == Quality::Coarse {
            settings.step *= refine::COARSE_STEP;
        }
        settings.ert_threshold = self.settings.ert;
        settings.shading = self.settings.shading.then(Phong::default);
        settings.filter = self.settings.filter;
        let c = self.settings.clip;
        settings.clip =
            flexblock_raytrace::Clip::from_voxels(&cast.view_geometry, c.keep_box, c.plane)?;
        let frame = Frame {
            camera: self.camera.camera(),
            tf: &tf,
            settings,
            width: w,
            height: h,
        };
        let Some(r) = self.cast.as_mut().and_then(|c| c.renderer.as_mut()) else {
            bail!("no renderer");
        };
        // Left on the GPU: the present path encodes it there.
        match r {
            CastRenderer::Bricks(r) => {
                let out = r.render_on_gpu(&self.device, &frame)?;
                Ok((Shown::Gpu(out.image), Stats::Cast(Box::new(out.stats))))
            }
            CastRenderer::Lod(r) => {
                let (image, stats) = r.render_on_gpu(&self.device, &frame)?;
                Ok((Shown::Gpu(image), Stats::Lod(Box::new(stats))))
            }
        }
    }

    fn trace(&mut self, args: &RenderArgs, size: (u32, u32)) -> Result<(Shown, Stats)> {
        // A volume's scene follows the keys: rebuilt when its look changed.
        if let Some(cast) = &self.cast {
            let look = Look {
                tf: match &self.settings.tf {
                    TfChoice::Given => args.tf.clone(),
                    TfChoice::Preset(p) => p.to_string(),
                    TfChoice::Edited(tf) => {
                        // The tracer reads a file, as `--tf` gives it.
                        let path = std::env::temp_dir()
                            .join(format!("flexblock-view-tf-{}.json", std::process::id()));
                        std::fs::write(&path, serde_json::to_string(&**tf)?)
                            .with_context(|| format!("writing {}", path.display()))?;
                        path.display().to_string()
                    }
                },
                tf_range: cast.preset_range,
                shading: self.settings.shading,
                ert: self.settings.ert,
                step: self.settings.step_voxels * cast.geometry.min_spacing(),
                clip: self.settings.clip,
            };
            if self.trace.is_none() || self.traced_look.as_ref() != Some(&look) {
                self.trace = Some(TraceView::of_volume(args, &look, &self.camera.camera())?);
                self.traced_look = Some(look);
            }
        }
        let camera = self.camera.camera();
        let window = self.window_size();
        let Some(t) = self.trace.as_mut() else {
            bail!("nothing to ray trace");
        };
        let use_gpu = match (self.tracer_choice, self.tracer) {
            (trace::TracerChoice::Cpu, _) => false,
            (trace::TracerChoice::Gpu, _) => true,
            (trace::TracerChoice::Auto, Some(t)) => t == trace::Tracer::Gpu,
            (trace::TracerChoice::Auto, None) if size != window => false,
            (trace::TracerChoice::Auto, None) => {
                // Both, on a full-quality frame: the faster draws from now
                // on. The GPU's first frame builds its pipelines and cells'
                // bricks, so its second is the one timed.
                let (cpu_image, cpu) = t.render(&camera, size, None)?;
                let walker = match &self.walker {
                    Some(w) => Ok(w),
                    None => GpuWalker::new(&self.device).map(|w| &*self.walker.insert(w)),
                };
                let gpu = walker.map_err(anyhow::Error::from).and_then(|w| {
                    t.render(&camera, size, Some((w, &self.device)))?;
                    t.render(&camera, size, Some((w, &self.device)))
                });
                let (image, stats) = match gpu {
                    Ok((gi, g)) if g.frame_ms < cpu.frame_ms => (gi, g),
                    Ok((_, g)) => {
                        log::info!(
                            "tracer auto: CPU {:.1} ms, GPU {:.1} ms",
                            cpu.frame_ms,
                            g.frame_ms
                        );
                        (cpu_image, cpu)
                    }
                    Err(e) => {
                        log::warn!(
                            "tracer auto: the GPU tracer cannot trace this ({e:#}); the CPU traces"
                        );
                        (cpu_image, cpu)
                    }
                };
                log::info!("tracer auto: the {} tracer draws", stats.tracer.name());
                self.tracer = Some(stats.tracer);
                return Ok((Shown::Host(image), Stats::Trace(stats)));
            }
        };
        if use_gpu && self.walker.is_none() {
            self.walker = Some(GpuWalker::new(&self.device).context("the GPU tracer")?);
        }
        let gpu = self
            .walker
            .as_ref()
            .filter(|_| use_gpu)
            .map(|w| (w, &self.device));
        let (image, stats) = t.render(&camera, size, gpu)?;
        Ok((Shown::Host(image), Stats::Trace(stats)))
    }

    /// The frame's line (`--json`) or title; `host` is the whole frame's
    /// round trips, render and present.
    fn report(
        &mut self,
        args: &RenderArgs,
        q: Quality,
        window: (u32, u32),
        s: &Stats,
        host: &flexblock_engine::HostCounters,
    ) {
        let settled = self.refine.settled();
        let state = match (q, settled) {
            (Quality::Coarse, _) => "coarse",
            (Quality::Full, true) => "settled",
            (Quality::Full, false) if s.deferred() > 0 => "streaming",
            (Quality::Full, false) => "full",
        };
        let what = match (&self.trace, self.mode) {
            (Some(t), Mode::Trace) => format!(" | {}", t.name),
            _ => String::new(),
        };
        let title = format!(
            "flexblock: {}, {state} | {}{what}",
            s.title(),
            self.settings.describe()
        );
        self.window.set_title(&title);
        self.last_title = format!("{}, {state}", s.title());
        if args.json {
            let line = serde_json::json!({
                "event": if settled { "settled" } else { "frame" },
                "frame": self.frames,
                "mode": match self.mode { Mode::Cast => "cast", Mode::Trace => "trace" },
                "quality": state,
                "window": [window.0, window.1],
                "camera": self.camera.camera().describe(),
                "stats": s.json(),
                "submissions": host.submissions,
                "host_waits": host.host_waits,
                "host_wait_reasons": host.host_wait_reasons,
                "host_blocked_ms": host.host_blocked_ms,
                "image_readback_bytes": host.image_readback_bytes,
                "validation_messages": self.device.validation_messages().len(),
                "panel": self.panel.as_ref().filter(|p| p.visible).and_then(|p| p.layout.clone()),
                "present_ms": self.present_ms,
            });
            crate::emit(&line.to_string());
        } else if settled {
            eprintln!(
                "settled: frame {} at {}x{}, {:.1} ms",
                self.frames,
                window.0,
                window.1,
                s.frame_ms()
            );
        }
    }

    /// Releases the GPU side (before the window) and prints the summary.
    fn close(mut self, json: bool) -> Result<()> {
        let device = &self.device;
        device.wait_idle()?;
        if let Some(r) = self.cast.as_mut().and_then(|c| c.renderer.take()) {
            r.destroy(device)?;
        }
        if let Some(s) = self.last_full.take() {
            s.release(device);
        }
        self.encoder.destroy(device);
        self.staging.destroy(device);
        if let Some(w) = self.walker.take() {
            w.destroy(device);
        }
        if let Some(p) = self.panel.take() {
            p.destroy(device);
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
