//! Ray tracing in the window: the queue tracer `flexblock trace` runs, on
//! the CPU or on the GPU (`trace --gpu`'s walker on the window's device;
//! `view --tracer cpu|gpu|auto`, auto picking the faster of a first frame
//! traced by both), over a scene file, or over a scene made of the volume
//! being ray cast (same source, transfer function, shading, step and clip;
//! no lights or objects), so that `t` switches between the two integrators
//! on the same data.

use crate::render::RenderArgs;
use anyhow::{Context, Result};
use flexblock_engine::trace::{trace_frame, GpuWalker, WalkOptions};
use flexblock_engine::Device;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::{QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use flexblock_raytrace::{Camera, Image};
use std::path::{Path, PathBuf};

/// Cells per axis the window traces with (as `flexblock trace`'s default).
pub const CELLS: u32 = 2;

/// Which tracer draws the window (`view --tracer`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum TracerChoice {
    Cpu,
    Gpu,
    /// The faster of the two on the first traced frame.
    #[default]
    Auto,
}

/// The tracer a frame was traced with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Tracer {
    #[default]
    Cpu,
    Gpu,
}

impl Tracer {
    pub fn name(self) -> &'static str {
        match self {
            Tracer::Cpu => "CPU",
            Tracer::Gpu => "GPU",
        }
    }
}

/// What one traced frame did.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct TraceStats {
    pub tracer: Tracer,
    pub frame_ms: f64,
    pub rays: u64,
    pub shadow_rays: u64,
    pub reflection_rays: u64,
    pub refraction_rays: u64,
    pub fetches: u64,
}

impl TraceStats {
    /// A frame's figures: its tracer, time since `start`, rays by kind and
    /// fetches.
    fn of(
        tracer: Tracer,
        start: std::time::Instant,
        c: &flexblock_raytrace::tracer::RayCounts,
        fetches: u64,
    ) -> Self {
        Self {
            tracer,
            frame_ms: start.elapsed().as_secs_f64() * 1e3,
            rays: c.total(),
            shadow_rays: c.shadow,
            reflection_rays: c.reflection,
            refraction_rays: c.refraction,
            fetches,
        }
    }
}

/// How the ray-traced volume looks: what the viewer's keys have chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct Look {
    /// A preset name or a transfer-function file, spread over `tf_range`.
    pub tf: String,
    pub tf_range: (f32, f32),
    pub shading: bool,
    /// Early termination: rays stop once their throughput is below 1 − ert.
    pub ert: f32,
    /// Sample step, world units.
    pub step: f32,
    /// What of the volume is kept (voxel coordinates, as the ray caster's).
    pub clip: super::controls::ClipVoxels,
}

/// A world to trace and how.
#[derive(Debug)]
pub struct TraceView {
    world: World,
    grid: CellGrid,
    /// What is traced, for the title.
    pub name: String,
}

/// A TOML basic string.
fn quoted(s: &str) -> String {
    let mut q = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => q.push_str("\\\""),
            '\\' => q.push_str("\\\\"),
            c if c.is_control() => q.push_str(&format!("\\u{:04x}", c as u32)),
            c => q.push(c),
        }
    }
    q.push('"');
    q
}

fn absolute(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

impl TraceView {
    /// A scene file.
    pub fn load(path: &Path) -> Result<Self> {
        let world = World::load(path)?;
        Ok(Self::of(world, path.display().to_string()))
    }

    fn of(world: World, name: String) -> Self {
        let grid = CellGrid::new(world.bounds, [CELLS; 3]);
        Self { world, grid, name }
    }

    /// The scene of the volume `args` ray casts, seen the way `look` says.
    pub fn of_volume(args: &RenderArgs, look: &Look, camera: &Camera) -> Result<Self> {
        let input = &args.input;
        let mut volume = String::new();
        let source = match (&args.store, &input.input) {
            (Some(s), _) => quoted(&absolute(s).display().to_string()),
            (None, Some(p)) => {
                if let Some(l) = input.raw_layout() {
                    volume.push_str(&format!(
                        "dims = [{}, {}, {}]\nvoxel = {}\noffset = {}\nendian = {}\n",
                        l.dims[0],
                        l.dims[1],
                        l.dims[2],
                        quoted(&l.voxel.to_string()),
                        l.offset,
                        quoted(&format!("{:?}", l.endian).to_lowercase()),
                    ));
                }
                quoted(&absolute(p).display().to_string())
            }
            (None, None) => quoted(&format!("procedural:demo:{}", input.demo_size)),
        };
        let tf = if Path::new(&look.tf).is_file() || look.tf.contains(".json") {
            quoted(&absolute(Path::new(&look.tf)).display().to_string())
        } else {
            quoted(&look.tf)
        };
        if let Some(b) = look.clip.keep_box {
            volume.push_str(&format!("clip_box = {b:?}\n"));
        }
        if let Some(p) = look.clip.plane {
            volume.push_str(&format!("clip_plane = {p:?}\n"));
        }
        let [r, g, b] = args.background.to_array();
        let text = format!(
            "[image]\nwidth = 16\nheight = 16\nmax_depth = 1\nthroughput_cutoff = {cutoff}\n\
             background = [{r}, {g}, {b}]\nstep = {step}\n\n\
             [camera]\neye = [{e0}, {e1}, {e2}]\ntarget = [{t0}, {t1}, {t2}]\nfov_deg = {fov}\n\n\
             [[volumes]]\nsource = {source}\n{volume}transfer_function = {tf}\n\
             tf_range = [{lo}, {hi}]\nshading = {shading}\n",
            cutoff = (1.0 - look.ert).max(1e-6),
            step = look.step,
            e0 = camera.eye.x,
            e1 = camera.eye.y,
            e2 = camera.eye.z,
            t0 = camera.target.x,
            t1 = camera.target.y,
            t2 = camera.target.z,
            fov = args.fov,
            lo = look.tf_range.0,
            hi = look.tf_range.1,
            shading = look.shading,
        );
        let scene = SceneFile::parse(&text, "the viewer's volume scene")
            .with_context(|| format!("the scene of the viewed volume:\n{text}"))?;
        let world = World::build(&scene, Path::new("."))?;
        Ok(Self::of(world, "the volume, ray traced".into()))
    }

    /// The scene's camera.
    pub fn camera(&self) -> Camera {
        self.world.camera(0, 0.0)
    }

    /// The traced volumes' and objects' bounds diagonal.
    pub fn diagonal(&self) -> f32 {
        (self.world.bounds.hi - self.world.bounds.lo).length()
    }

    /// Traces one frame of `w × h` pixels seen by `camera`, with max-work
    /// scheduling (coarse frames are smaller; the step is the scene's), on
    /// the GPU when `gpu` gives the walker and its device, else on the CPU.
    pub fn render(
        &mut self,
        camera: &Camera,
        (w, h): (u32, u32),
        gpu: Option<(&GpuWalker, &Device)>,
    ) -> Result<(Image, TraceStats)> {
        let start = std::time::Instant::now();
        self.world.scene.image.width = w;
        self.world.scene.image.height = h;
        if let Some((walker, device)) = gpu {
            let t = trace_frame(
                walker,
                device,
                &self.world,
                &self.grid,
                camera,
                &mut MaxWork,
                WalkOptions::default(),
            )
            .context("the GPU tracer")?;
            let stats = TraceStats::of(Tracer::Gpu, start, &t.walk.created_kinds, t.walk.fetches);
            return Ok((t.image, stats));
        }
        let options = TraceOptions {
            build_tree: false,
            ..Default::default()
        };
        let frame =
            QueueTracer::new(&self.world, self.grid, options).trace(camera, &mut MaxWork)?;
        let stats = TraceStats::of(Tracer::Cpu, start, &frame.created, frame.fetches);
        Ok((frame.image, stats))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_strings_are_escaped() {
        assert_eq!(quoted(r#"a"b\c"#), r#""a\"b\\c""#);
        assert_eq!(quoted("x\ny"), "\"x\\u000ay\"");
    }
}
