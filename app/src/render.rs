//! `flexblock render`: load a volume, ray cast it on the GPU, write an EXR
//! with metadata and a PNG preview beside it.

use crate::input::InputArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use flexblock_engine::{Device, DeviceOptions, Frame, GpuVolume, Renderer};
use flexblock_raytrace::{
    Camera, Filter, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use glam::Vec3;
use std::path::{Path, PathBuf};

/// Options of `flexblock render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub input: InputArgs,

    /// Output EXR (RGBA32F, premultiplied, with metadata); a PNG preview is
    /// written beside it with the same stem. Missing directories are created.
    #[arg(short, long, value_name = "PATH.exr", default_value = "out/render.exr")]
    pub output: PathBuf,

    /// Image size in pixels.
    #[arg(long, value_name = "WxH", default_value = "512x512", value_parser = size_parser)]
    pub size: (u32, u32),

    /// Camera projection.
    #[arg(long, value_enum, default_value_t = ProjectionArg::Perspective)]
    pub projection: ProjectionArg,

    /// Orbit camera: angle about the volume's y axis, from +z, in degrees.
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 30.0,
        allow_negative_numbers = true
    )]
    pub azimuth: f32,

    /// Orbit camera: angle above the x-z plane, in degrees (|el| < 90).
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 20.0,
        allow_negative_numbers = true
    )]
    pub elevation: f32,

    /// Orbit camera: distance from the volume centre, in box diagonals.
    #[arg(long, value_name = "DIAGONALS", default_value_t = 1.3)]
    pub distance: f32,

    /// Vertical field of view (perspective), in degrees.
    #[arg(long, value_name = "DEG", default_value_t = 40.0)]
    pub fov: f32,

    /// Place the eye explicitly (world units; the volume is centred on the
    /// origin). Overrides the orbit; use with --target.
    #[arg(long, value_name = "X,Y,Z", value_parser = vec3_parser, allow_hyphen_values = true)]
    pub eye: Option<Vec3>,

    /// Point the camera looks at (default: the volume centre).
    #[arg(long, value_name = "X,Y,Z", value_parser = vec3_parser, allow_hyphen_values = true)]
    pub target: Option<Vec3>,

    /// Distance between samples along a ray, in voxels of the smallest
    /// spacing. Smaller is more accurate and slower (see benches/).
    #[arg(long, value_name = "VOXELS", default_value_t = 0.5)]
    pub step: f32,

    /// Transfer function: a preset (default, ramp, opaque, transparent)
    /// spread over --tf-range, or a JSON file
    /// {"name": .., "points": [{"value": v, "rgba": [r, g, b, a]}, ..]}
    /// with values in data units and opacity per voxel of length.
    #[arg(long, value_name = "PRESET|FILE.json", default_value = "default")]
    pub tf: String,

    /// Data range a preset transfer function spans (default: the volume's
    /// value range).
    #[arg(long, value_name = "LO:HI", value_parser = range_parser, allow_hyphen_values = true)]
    pub tf_range: Option<(f32, f32)>,

    /// Phong shading with gradient normals (headlight, two-sided).
    #[arg(long)]
    pub shading: bool,

    /// Reconstruction: exact trilinear (8 fetches, float weights) or the
    /// texture unit's filter (faster on GPUs, fixed-point weights).
    #[arg(long, value_enum, default_value_t = FilterArg::Exact)]
    pub filter: FilterArg,

    /// Early ray termination once opacity reaches this (1 disables).
    #[arg(long, value_name = "ALPHA", default_value_t = 0.99)]
    pub ert: f32,

    /// Background colour of the PNG preview (the EXR keeps alpha).
    #[arg(long, value_name = "R,G,B", default_value = "0,0,0", value_parser = vec3_parser)]
    pub background: Vec3,

    /// Use the first Vulkan device whose name contains this (also
    /// FLEXBLOCK_DEVICE). Default: discrete > integrated > CPU.
    #[arg(long, value_name = "NAME")]
    pub device: Option<String>,

    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ProjectionArg {
    Perspective,
    Orthographic,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FilterArg {
    Exact,
    Hardware,
}

/// Parses `WIDTHxHEIGHT` (each 1..=16384), for `--size` options.
pub(crate) fn size_parser(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or("expected WIDTHxHEIGHT, e.g. 512x512")?;
    let parse = |v: &str| {
        v.trim()
            .parse::<u32>()
            .ok()
            .filter(|&n| (1..=16384).contains(&n))
    };
    match (parse(w), parse(h)) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err("width and height must be whole numbers from 1 to 16384".into()),
    }
}

fn vec3_parser(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| "expected three numbers X,Y,Z")?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(*x, *y, *z)),
        _ => Err("expected three finite numbers X,Y,Z".into()),
    }
}

fn range_parser(s: &str) -> Result<(f32, f32), String> {
    let (lo, hi) = s.split_once(':').ok_or("expected LO:HI, e.g. 0:255")?;
    let lo: f32 = lo.trim().parse().map_err(|_| "LO must be a number")?;
    let hi: f32 = hi.trim().parse().map_err(|_| "HI must be a number")?;
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err("expected finite LO < HI".into());
    }
    Ok((lo, hi))
}

/// Runs `flexblock render`.
pub fn run(args: &RenderArgs) -> Result<()> {
    let output = checked_output(&args.output)?;
    let volume = args.input.load_volume()?;
    let geometry = VolumeGeometry::centered(volume.dims, volume.spacing);
    let tf = transfer_function(args, &volume)?;
    let camera = camera(args, &geometry);
    let min_spacing = geometry.min_spacing();
    let mut settings = RaycastSettings::for_spacing(min_spacing);
    settings.step = args.step * min_spacing;
    settings.ert_threshold = args.ert;
    settings.shading = args.shading.then(Phong::default);
    settings.filter = match args.filter {
        FilterArg::Exact => Filter::Exact,
        FilterArg::Hardware => Filter::Hardware,
    };
    settings.validate().context("--step / --ert")?;

    let mut options = DeviceOptions::from_env();
    if args.device.is_some() {
        options.device.clone_from(&args.device);
    }
    let device = Device::new(&options)?;
    let mut renderer = Renderer::new(&device)?;
    let gpu_volume = GpuVolume::upload(&device, &volume, geometry)?;
    let frame = Frame {
        camera,
        tf: &tf,
        settings,
        width: args.size.0,
        height: args.size.1,
    };
    let result = renderer.render(&device, &gpu_volume, &frame);
    gpu_volume.release(&device);
    renderer.destroy(&device)?;
    let mut rendered = result?;
    rendered.image.metadata.set("volume", args.input.describe());
    let bg = args.background.to_array();
    let png = rendered
        .image
        .save(&output, bg)
        .with_context(|| format!("writing {}", output.display()))?;
    let msgs = device.validation_messages();
    if !msgs.is_empty() {
        log::warn!("{} validation message(s) during the frame", msgs.len());
    }

    let samples_per_s = rendered
        .gpu_ms
        .filter(|&ms| ms > 0.0)
        .map(|ms| rendered.samples as f64 / (ms * 1e-3));
    if args.json {
        let summary = serde_json::json!({
            "output": output,
            "png": png,
            "width": args.size.0,
            "height": args.size.1,
            "dims": volume.dims,
            "voxel": volume.data.voxel_type().name(),
            "gpu_ms": rendered.gpu_ms,
            "wall_ms": rendered.wall_ms,
            "samples": rendered.samples,
            "samples_per_second": samples_per_s,
            "device": device.info().name,
            "validation": device.info().validation,
            "validation_messages": msgs.len(),
            "camera": frame.camera.describe(),
            "step": settings.step,
            "transfer_function": tf.name,
            "effects": settings.effects(),
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        eprintln!(
            "wrote {} and {} ({}x{}, {} samples, GPU {} ms, {:.1} M samples/s, on {})",
            output.display(),
            png.display(),
            args.size.0,
            args.size.1,
            rendered.samples,
            rendered.gpu_ms.map_or("n/a".into(), |m| format!("{m:.2}")),
            samples_per_s.unwrap_or(0.0) / 1e6,
            device.info().name
        );
    }
    Ok(())
}

/// Checks the output path before any work: `.exr` extension, a directory
/// that exists (created if missing) and accepts a new file.
fn checked_output(path: &Path) -> Result<PathBuf> {
    if path
        .extension()
        .is_none_or(|e| !e.eq_ignore_ascii_case("exr"))
    {
        bail!(
            "{}: the output must be an .exr file (the PNG goes beside it)",
            path.display()
        );
    }
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| {
        format!(
            "{}: cannot create directory {}",
            path.display(),
            dir.display()
        )
    })?;
    let probe = dir.join(format!(".flexblock-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"").with_context(|| {
        format!(
            "{}: directory {} is not writable",
            path.display(),
            dir.display()
        )
    })?;
    let _ = std::fs::remove_file(&probe);
    if path.is_dir() {
        bail!("{}: is a directory", path.display());
    }
    Ok(path.to_path_buf())
}

fn transfer_function(
    args: &RenderArgs,
    volume: &flexblock_partition::Volume,
) -> Result<TransferFunction> {
    if args.tf.ends_with(".json") || Path::new(&args.tf).is_file() {
        return Ok(TransferFunction::load(Path::new(&args.tf))?);
    }
    let (lo, hi) = match args.tf_range {
        Some(r) => r,
        None => volume.value_range().unwrap_or((0.0, 1.0)),
    };
    Ok(TransferFunction::preset(&args.tf, lo, hi)?)
}

fn camera(args: &RenderArgs, geometry: &VolumeGeometry) -> Camera {
    let diag = geometry.diagonal();
    let projection = match args.projection {
        ProjectionArg::Perspective => Projection::Perspective { fovy_deg: args.fov },
        ProjectionArg::Orthographic => Projection::Orthographic {
            height: diag * 1.05,
        },
    };
    let target = args.target.unwrap_or(geometry.center());
    match args.eye {
        Some(eye) => Camera {
            eye,
            target,
            up: Vec3::Y,
            projection,
        },
        None => Camera::orbit(
            target,
            args.distance * diag,
            args.azimuth,
            args.elevation,
            projection,
        ),
    }
}
