//! `flexblock render`: ray cast a store or a volume on the GPU from bricks
//! streamed through a bounded device pool, in as many passes as the pool
//! needs; write an EXR with metadata and a PNG preview beside it, and with
//! `--frames` measure steady-state frames over an orbit.

use crate::input::InputArgs;
use crate::prep::size_parser as bytes_parser;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use flexblock_engine::{
    BrickOptions, BrickRenderer, ColourOpacity, Device, DeviceOptions, Frame, FrameStats, Gradient,
    Rendered,
};
use flexblock_partition::store::StoreBricks;
use flexblock_partition::{BrickSource, VolumeBricks};
use flexblock_raytrace::{
    Camera, Filter, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Options of `flexblock render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub input: InputArgs,

    /// Render a store written by `flexblock prep` (bricks are read from it
    /// as needed; a VOLUME that is a store directory works too).
    #[arg(long, value_name = "STORE", conflicts_with = "input")]
    pub store: Option<PathBuf>,

    /// Device memory for the brick pool, e.g. 512M or 2G (default: half
    /// the device-local heap, capped by one allocation). Smaller pools
    /// render in more passes.
    #[arg(long, value_name = "SIZE", value_parser = bytes_parser)]
    pub device_memory: Option<u64>,

    /// Host memory budget: a VOLUME larger than this is refused (prep it
    /// into a store); a quarter of it buffers bricks read ahead and staged.
    #[arg(long, value_name = "SIZE", default_value = "2G", value_parser = bytes_parser)]
    pub memory: u64,

    /// Brick side for a VOLUME bricked in memory (a store keeps its own).
    #[arg(long, value_name = "N", default_value_t = 32)]
    pub brick: u32,

    /// Render N frames in one process, the camera orbiting by --orbit-deg
    /// between frames; one JSON line per frame with --json. The EXR holds
    /// the last frame.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub frames: u32,

    /// Orbit step between frames, in degrees of azimuth.
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 5.0,
        allow_negative_numbers = true
    )]
    pub orbit_deg: f32,

    /// With --frames: run odd frames back to front, so each frame begins
    /// with the bricks the previous one ended with (pool hits when the
    /// pool is smaller than the view). Back-to-front frames cannot stop
    /// rays early: use --ert 1 for frames that agree.
    #[arg(long)]
    pub alternate: bool,

    /// Sample all space: no skipping of transparent tiles and blocks (for
    /// measuring what skipping saves; the image is the same).
    #[arg(long)]
    pub no_skip: bool,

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

    /// Level of detail. N: every sample from pyramid level N of a store
    /// (`prep` writes the levels; `info STORE` lists them): 2^N-times
    /// coarser voxels, samples 2^N times farther apart with opacity
    /// corrected for the step, about 8^N times less data; 0 is full
    /// resolution, exact and multipass (the default for `render`).
    /// `auto`: each sample at the level its pixel footprint wants, one
    /// pass per frame from the bricks resident, the rays requesting what
    /// they miss and reading a coarser level meanwhile; `render` repeats
    /// a still view until it converges (`--max-frames`). The default for
    /// `view`.
    #[arg(long, value_name = "N|auto", value_parser = lod_parser)]
    pub lod: Option<LodArg>,

    /// With --lod auto: levels added to every sample's wanted level
    /// (1: twice as coarse, -1: twice as fine; fractions shift where each
    /// level starts). The bias rises by whole levels on its own while
    /// the wanted bricks do not fit --device-memory.
    #[arg(long, value_name = "LEVELS", default_value_t = 0.0, allow_negative_numbers = true, value_parser = bias_parser)]
    pub lod_bias: f32,

    /// With --lod auto: bytes of bricks streamed to the GPU per frame at
    /// most, e.g. 64M (the first frame's coarsest level excepted).
    #[arg(long, value_name = "SIZE", default_value = "64M", value_parser = bytes_parser)]
    pub stream_bytes: u64,

    /// With --lod auto and one still frame (--frames 1): frames rendered
    /// at most until the view converges (every sample at its wanted
    /// level); the image written is the last.
    #[arg(long, value_name = "N", default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_frames: u32,

    /// Keep only the samples inside this box, in voxel coordinates of full
    /// resolution (voxel i's centre at i): X0:X1,Y0:Y1,Z0:Z1. Exact in
    /// every ray caster (each ray's sample interval is cut before any
    /// sample is taken; tiles outside are neither sampled nor uploaded,
    /// and --lod auto requests nothing outside).
    #[arg(long, value_name = "X0:X1,Y0:Y1,Z0:Z1", value_parser = clip_box_parser, allow_hyphen_values = true)]
    pub clip_box: Option<[[f32; 2]; 3]>,

    /// Keep only the samples x with NX*x + NY*y + NZ*z <= D, x in voxel
    /// coordinates of full resolution: NX,NY,NZ,D.
    #[arg(long, value_name = "NX,NY,NZ,D", value_parser = clip_plane_parser, allow_hyphen_values = true)]
    pub clip_plane: Option<[f32; 4]>,

    /// Transfer function: a preset (default, ramp, opaque, transparent)
    /// spread over --tf-range, or a JSON file
    /// {"name": .., "points": [{"value": v, "rgba": [r, g, b, a]}, ..]}
    /// with values in data units and opacity per voxel of length, or a
    /// ParaView colormap preset (FILE.json, or FILE.json#NAME for one of
    /// several), rescaled onto --tf-range (default: the data range) as
    /// ParaView does; without opacity Points the opacity ramps 0 → 1.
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

    /// Shading normals (with --shading): `precomputed` per voxel on the GPU
    /// after upload (8 texel reads per sample, 8 more bytes per voxel of
    /// device memory, a compute pass per uploaded brick); central
    /// differences of the `exact` trilinear field (48 texel reads); or of
    /// hardware-`filtered` samples (6 reads). `auto`: precomputed when the
    /// pool holds every brick with data, else exact. Precomputed vs exact:
    /// RMSE 1e-4 on ch2 (benches/knobs).
    #[arg(long, value_enum, default_value_t = GradientArg::Auto)]
    pub gradient: GradientArg,

    /// Classify through a per-frame table of N entries (2..65536) with the
    /// opacity correction baked in, or `exact` for the exact transfer
    /// function. 4096 entries: RMSE 1e-6 against exact on ch2.
    #[arg(long, value_name = "N|exact", default_value = "4096", value_parser = table_parser)]
    pub tf_table: TableArg,

    /// The exact path: exact gradients and the exact transfer function
    /// (same as --gradient exact --tf-table exact; with --filter exact, the
    /// default, the image equals the single-texture oracle).
    #[arg(long)]
    pub exact: bool,

    /// Colour volumes (rgb8, rgba8): colour from the data, opacity from the
    /// transfer function over the luminance, or from the alpha channel
    /// (opacity per voxel of length).
    #[arg(long, value_enum, default_value_t = ColourOpacityArg::Luminance)]
    pub colour_opacity: ColourOpacityArg,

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

    /// Where brick uploads are submitted (also FLEXBLOCK_UPLOAD_QUEUE):
    /// `auto`, a transfer-only queue where the device has one (copies
    /// overlap ray casting on a discrete GPU), else inline; `inline`, in the
    /// compute queue's submissions before each pass; `separate`, the upload
    /// lane even without a transfer-only queue (on the compute queue, with
    /// its own timeline and semaphores: the discrete-GPU protocol, checkable
    /// on any device). `--json` says which ran (`upload_lane`)
    #[arg(long, value_name = "auto|inline|separate")]
    pub upload_queue: Option<flexblock_engine::UploadQueue>,

    /// Render with N render nodes (docs/algorithms.md §13): the store is
    /// partitioned by --method, each node renders the cells it is given
    /// with its own pool (--device-memory and --memory are split evenly),
    /// and the node images are composited on the GPU in visibility order.
    /// On one device the nodes run one after another: the parallel frame
    /// time printed is computed from their measured GPU times.
    #[arg(long, value_name = "N")]
    pub nodes: Option<usize>,

    /// With --nodes (at --lod N): each render node draws its cells in its
    /// own colour, the transfer function's opacity kept — a picture of the
    /// partition, composited as any frame is.
    #[arg(long)]
    pub node_colours: bool,

    /// Partitioner for --nodes: kd (N a power of two), slab-kd, grid,
    /// grid-3d, walls (moving walls; needs a store), or auto: each of them,
    /// scored by the cost profile over this render's views, the fastest
    /// predicted (needs --profile or STORE/cost-profile.json).
    #[arg(long, value_name = "METHOD", default_value = "slab-kd")]
    pub method: String,

    /// Cost profile for --method auto (default: STORE/cost-profile.json,
    /// written by `flexblock partition --calibrate`).
    #[arg(long, value_name = "FILE.json")]
    pub profile: Option<PathBuf>,

    /// With --method walls: exactly one cell per node.
    #[arg(long)]
    pub one_cell_per_node: bool,

    /// Render the nodes of a partition file written by `flexblock
    /// partition` (a flex-block tree) instead of partitioning with --method.
    #[arg(long, value_name = "FILE.json")]
    pub partition: Option<PathBuf>,

    /// How node images are combined on the GPU: `chain` folds them front to
    /// back (one step per image), `tree` pairwise (⌈log2 n⌉ levels).
    #[arg(long, value_enum, default_value_t = CompositeArg::Chain)]
    pub composite: CompositeArg,

    /// Under `mpirun` (a binary built with `--features mpi`): how the
    /// ranks — one render node each — combine their node images into the
    /// frame on rank 0: `direct` (direct send over bands of rows), `swap`
    /// (binary swap with ordered blend) or `radix` (radix-k). Several,
    /// comma-separated, exchange the same frame by each and write
    /// OUTPUT-direct.exr, OUTPUT-swap.exr, … (they agree to rounding).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "swap")]
    pub exchange: Vec<ExchangeArg>,

    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExchangeArg {
    Direct,
    Swap,
    Radix,
}

impl From<ExchangeArg> for flexblock_cluster::Exchange {
    fn from(e: ExchangeArg) -> Self {
        match e {
            ExchangeArg::Direct => Self::Direct,
            ExchangeArg::Swap => Self::Swap,
            ExchangeArg::Radix => Self::Radix,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum CompositeArg {
    Chain,
    Tree,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ProjectionArg {
    Perspective,
    Orthographic,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ColourOpacityArg {
    Luminance,
    Alpha,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum GradientArg {
    Auto,
    Exact,
    Filtered,
    Precomputed,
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

/// `--lod`: one pyramid level, or each sample's own.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LodArg {
    Level(u32),
    Auto,
}

fn lod_parser(s: &str) -> Result<LodArg, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(LodArg::Auto);
    }
    s.parse::<u32>()
        .ok()
        .filter(|&n| n < 32)
        .map(LodArg::Level)
        .ok_or_else(|| "expected `auto` or a pyramid level from 0 to 31".into())
}

fn bias_parser(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(b) if b.is_finite() && b.abs() <= 32.0 => Ok(b),
        _ => Err("expected a number of levels from -32 to 32, e.g. 0.5 or -1".into()),
    }
}

impl RenderArgs {
    /// The pyramid level every sample reads (`--lod N`; `auto` and the
    /// default: 0, where level-of-detail frames start).
    pub fn level(&self) -> u32 {
        match self.lod {
            Some(LodArg::Level(n)) => n,
            _ => 0,
        }
    }

    /// `--lod auto`.
    pub fn lod_auto(&self) -> bool {
        self.lod == Some(LodArg::Auto)
    }
}

/// `--tf-table`: entries of the table, or `None` for the exact TF.
#[derive(Clone, Copy, Debug)]
pub struct TableArg(pub Option<u32>);

fn table_parser(s: &str) -> Result<TableArg, String> {
    if s.eq_ignore_ascii_case("exact") {
        return Ok(TableArg(None));
    }
    match s.parse::<u32>() {
        Ok(n) if (2..=65536).contains(&n) => Ok(TableArg(Some(n))),
        _ => Err("expected a number of entries from 2 to 65536, or `exact`".into()),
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

/// `--clip-box X0:X1,Y0:Y1,Z0:Z1`.
fn clip_box_parser(s: &str) -> Result<[[f32; 2]; 3], String> {
    let axes: Vec<&str> = s.split(',').collect();
    if axes.len() != 3 {
        return Err(
            "expected X0:X1,Y0:Y1,Z0:Z1 (voxel coordinates), e.g. 10:90,0:128,20:60".into(),
        );
    }
    let mut out = [[0.0f32; 2]; 3];
    for (a, r) in axes.iter().enumerate() {
        let (lo, hi) = range_parser(r).map_err(|e| format!("axis {}: {e}", ["x", "y", "z"][a]))?;
        out[a] = [lo, hi];
    }
    Ok(out)
}

/// `--clip-plane NX,NY,NZ,D`.
fn clip_plane_parser(s: &str) -> Result<[f32; 4], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| "expected four numbers NX,NY,NZ,D")?;
    match v.as_slice() {
        [nx, ny, nz, d]
            if v.iter().all(|c| c.is_finite()) && (nx, ny, nz) != (&0.0, &0.0, &0.0) =>
        {
            Ok([*nx, *ny, *nz, *d])
        }
        _ => Err("expected four finite numbers NX,NY,NZ,D with a non-zero normal".into()),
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

/// What `render` reads: the bricks of the level rendered, the
/// full-resolution dimensions, and the full-resolution value range (the
/// default range of the transfer-function presets, the same at every
/// level).
type Source = (Arc<dyn BrickSource>, [u32; 3], Option<(f32, f32)>);

/// The brick source for the arguments — a store (at level `--lod`), or
/// the input volume bricked in memory when its claimed size fits
/// `--memory`.
fn brick_source(args: &RenderArgs) -> Result<Source> {
    if let Some(dir) = store_dir(args) {
        let s = StoreBricks::open_level(&dir, args.level())
            .with_context(|| format!("opening store {}", dir.display()))?;
        let full = s.manifest().dims;
        let range = match args.level() {
            0 => s.ranges().value_range(),
            _ => StoreBricks::open(&dir)
                .with_context(|| format!("opening store {}", dir.display()))?
                .ranges()
                .value_range(),
        };
        return Ok((Arc::new(s), full, range));
    }
    if args.level() > 0 {
        bail!(
            "--lod {} renders a pyramid level of a store; prepare one first (`flexblock prep {} --out STORE`) and render it with --store STORE",
            args.level(),
            args.input.describe()
        );
    }
    let mut src = args.input.open()?;
    let d = src.dims();
    let claimed =
        d.iter().map(|&v| u64::from(v)).product::<u64>() * src.voxel_type().bytes() as u64;
    if claimed > args.memory {
        bail!(
            "{}: {}x{}x{} {} voxels are {:.2} GiB, more than --memory {:.2} GiB; \
             prepare a store first (`flexblock prep {} --out STORE`) and render it with --store STORE, \
             or raise --memory",
            args.input.describe(),
            d[0],
            d[1],
            d[2],
            src.voxel_type(),
            claimed as f64 / (1u64 << 30) as f64,
            args.memory as f64 / (1u64 << 30) as f64,
            args.input.describe()
        );
    }
    let volume = flexblock_partition::Volume::load(src.as_mut())
        .with_context(|| format!("reading {}", args.input.describe()))?;
    let full = volume.dims;
    let bricks = VolumeBricks::new(&volume, args.brick, args.input.describe())?;
    let range = bricks.ranges().value_range();
    Ok((Arc::new(bricks), full, range))
}

/// The store the arguments render: `--store`, or a VOLUME that is a
/// store directory.
pub(crate) fn store_dir(args: &RenderArgs) -> Option<PathBuf> {
    args.store.clone().or_else(|| {
        args.input
            .input
            .clone()
            .filter(|p| p.is_dir() && p.join("manifest.json").is_file())
    })
}

/// What every render sets up before its first frame.
pub(crate) struct Setup {
    pub output: PathBuf,
    pub source: Arc<dyn BrickSource>,
    /// The grid of the level rendered (`--lod`).
    pub geometry: VolumeGeometry,
    /// The full-resolution grid, which places the camera (so every level
    /// renders the same view).
    pub view_geometry: VolumeGeometry,
    /// The full-resolution value range (the presets' default range).
    pub value_range: Option<(f32, f32)>,
    pub tf: TransferFunction,
    pub settings: RaycastSettings,
    pub device: Device,
    pub brick_options: BrickOptions,
}

impl Setup {
    /// Frame `i` of the arguments' orbit.
    pub(crate) fn frame(&self, args: &RenderArgs, i: u32) -> Frame<'_> {
        Frame {
            camera: camera(args, &self.view_geometry, i as f32 * args.orbit_deg),
            tf: &self.tf,
            settings: self.settings,
            width: args.size.0,
            height: args.size.1,
        }
    }

    /// Writes `rendered` (with the source named in its metadata) to the
    /// EXR and the PNG beside it; returns the PNG's path.
    pub(crate) fn save(&self, args: &RenderArgs, rendered: &mut Rendered) -> Result<PathBuf> {
        let auto = rendered.image.metadata.get("lod") == Some("auto");
        let meta = rendered
            .image
            .metadata
            .set("volume", self.source.describe());
        if auto {
            meta.set("level", "auto");
        } else {
            meta.set("level", args.level());
        }
        rendered
            .image
            .save(&self.output, args.background.to_array())
            .with_context(|| format!("writing {}", self.output.display()))
    }
}

/// Checks the arguments, opens the source and the device.
pub(crate) fn setup(args: &RenderArgs) -> Result<Setup> {
    setup_with(args, Device::new)
}

/// Like `setup`, with the device made by `open` from the options the
/// arguments and environment give (the viewer's has a window surface).
pub(crate) fn setup_with(
    args: &RenderArgs,
    open: impl FnOnce(&DeviceOptions) -> flexblock_engine::Result<Device>,
) -> Result<Setup> {
    let output = checked_output(&args.output)?;
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let (source, full, range) = brick_source(args)?;
    let (view_geometry, geometry) = geometries(args.level(), source.layout(), full);
    let tf = transfer_function(args, range)?;
    let min_spacing = view_geometry.min_spacing();
    let mut settings = RaycastSettings::for_spacing(min_spacing);
    // Level N samples 2^N times farther apart; opacity is corrected
    // against the full-resolution reference step.
    settings.step = args.step * min_spacing * (1u64 << args.level()) as f32;
    settings.ert_threshold = args.ert;
    settings.shading = args.shading.then(Phong::default);
    settings.filter = match args.filter {
        FilterArg::Exact => Filter::Exact,
        FilterArg::Hardware => Filter::Hardware,
    };
    settings.validate().context("--step / --ert")?;
    settings.clip =
        flexblock_raytrace::Clip::from_voxels(&view_geometry, args.clip_box, args.clip_plane)
            .context("--clip-box / --clip-plane")?;

    let device = open(&device_options(args))?;
    let brick_options = BrickOptions {
        device_memory: args.device_memory,
        host_memory: args.memory / 4,
        skipping: !args.no_skip,
        readers: 2,
        gradient: match (args.exact, args.gradient) {
            (true, _) | (_, GradientArg::Exact) => Gradient::Exact,
            (_, GradientArg::Filtered) => Gradient::Filtered,
            (_, GradientArg::Precomputed) => Gradient::Precomputed,
            (_, GradientArg::Auto) => Gradient::Auto,
        },
        tf_table: args.tf_table.0.filter(|_| !args.exact),
        alternate: args.alternate,
        colour_opacity: match args.colour_opacity {
            ColourOpacityArg::Luminance => ColourOpacity::Luminance,
            ColourOpacityArg::Alpha => ColourOpacity::Alpha,
        },
        upload_cap: None,
    };
    Ok(Setup {
        output,
        source,
        geometry,
        view_geometry,
        value_range: range,
        tf,
        settings,
        device,
        brick_options,
    })
}

/// The full-resolution grid (`full` voxels) and the grid of level
/// `level` (the source's `layout`), both placed as level 0 is: centred.
fn geometries(
    level: u32,
    layout: &flexblock_partition::BrickLayout,
    full: [u32; 3],
) -> (VolumeGeometry, VolumeGeometry) {
    let f = (1u64 << level) as f32;
    let base = VolumeGeometry::centered(full, layout.spacing.map(|s| s / f));
    (base, base.coarser(level, layout.dims))
}

/// Runs `flexblock render`.
pub fn run(args: &RenderArgs) -> Result<()> {
    let setup = setup(args)?;
    if args.lod_auto() {
        if let Some(levels) = crate::render_lod::levels(args, &setup)? {
            if args.node_colours {
                bail!("--node-colours is for --lod N (the bricked node renderer); --lod auto's nodes share one level-of-detail pass");
            }
            return crate::render_lod::run(args, &setup, levels);
        }
    }
    if args.nodes.is_some() || args.partition.is_some() {
        return crate::render_nodes::run(args, setup);
    }
    if args.node_colours {
        bail!("--node-colours tints render nodes' cells: give --nodes N (or --partition FILE)");
    }
    let layout = *setup.source.layout();
    let device = &setup.device;
    let mut renderer = BrickRenderer::new(
        device,
        Arc::clone(&setup.source),
        setup.geometry,
        setup.brick_options,
    )?;
    // Frame i + 1 is planned and submitted before frame i is read back, so
    // the host's work on one frame overlaps the GPU's on the other.
    let frames: Vec<Frame<'_>> = (0..args.frames).map(|i| setup.frame(args, i)).collect();
    let mut last = None;
    let result = renderer.render_pipelined(device, &frames, |j, rendered, stats| {
        report_frame(args, j as u32, &frames[j], &stats, device);
        last = Some((rendered, stats, frames[j].camera));
        Ok(())
    });
    if let Err(e) = result {
        let _ = renderer.destroy(device);
        return Err(e.into());
    }
    renderer.destroy(device)?;
    let Some((mut rendered, stats, camera)) = last else {
        bail!("no frame rendered");
    };
    let png = setup.save(args, &mut rendered)?;
    let (output, source, tf, settings) = (&setup.output, &setup.source, &setup.tf, setup.settings);
    let msgs = device.validation_messages();
    if !msgs.is_empty() {
        log::warn!("{} validation message(s) during rendering", msgs.len());
    }
    if args.json {
        let summary = serde_json::json!({
            "output": output,
            "png": png,
            "width": args.size.0,
            "height": args.size.1,
            "dims": layout.dims,
            "voxel": layout.voxel.name(),
            "source": source.describe(),
            "device": device.info().name,
            "validation": device.info().validation,
            "validation_messages": msgs.len(),
            "camera": camera.describe(),
            "step": settings.step,
            "transfer_function": tf.name,
            "effects": settings.effects(),
            "samples": stats.samples,
            "gpu_ms": stats.gpu_ms,
            "passes": stats.passes,
            "last_frame": stats,
        });
        crate::emit(&serde_json::to_string(&summary)?);
    } else {
        eprintln!(
            "wrote {} and {} ({}x{}, {} passes, {} samples, GPU {} ms, on {})",
            output.display(),
            png.display(),
            args.size.0,
            args.size.1,
            stats.passes,
            stats.samples,
            stats.gpu_ms.map_or("n/a".into(), |m| format!("{m:.2}")),
            device.info().name
        );
    }
    Ok(())
}

/// One line per frame: JSON on stdout with `--json`, else a short summary
/// on stderr when there are several frames.
pub(crate) fn report_frame(
    args: &RenderArgs,
    i: u32,
    frame: &Frame<'_>,
    s: &FrameStats,
    device: &Device,
) {
    if args.json {
        let line = serde_json::json!({
            "frame": i,
            "level": args.level(),
            "camera": frame.camera.describe(),
            "stats": s,
            "validation_messages": device.validation_messages().len(),
        });
        crate::emit(&line.to_string());
    } else if args.frames > 1 {
        eprintln!(
            "frame {i:>3}: {:>8.2} ms (latency {:.2} ms), GPU {:>8.2} ms, {} passes, {} uploaded ({:.1} MiB), {} hits, {} skipped / {} constant / {} bricked tiles",
            s.interval_ms,
            s.frame_ms,
            s.gpu_ms.unwrap_or(0.0),
            s.passes,
            s.uploaded,
            s.bytes_uploaded as f64 / (1u64 << 20) as f64,
            s.resident_hits,
            s.tiles_skipped,
            s.tiles_constant,
            s.tiles_bricked
        );
    }
}

/// One line per `--lod auto` frame: JSON on stdout with `--json`, else a
/// short summary on stderr.
pub(crate) fn report_lod_frame(
    args: &RenderArgs,
    i: u32,
    frame: &Frame<'_>,
    s: &flexblock_engine::LodStats,
    device: &Device,
) {
    if args.json {
        let line = serde_json::json!({
            "frame": i,
            "level": "auto",
            "camera": frame.camera.describe(),
            "stats": s,
            "validation_messages": device.validation_messages().len(),
        });
        crate::emit(&line.to_string());
    } else {
        let mib = s.lod_bytes_uploaded as f64 / (1u64 << 20) as f64;
        eprintln!(
            "frame {i:>3}: {:>8.2} ms, GPU {:>8.2} ms, levels {:?}, {} requests, {mib:.1} MiB uploaded, {} resident{}{}",
            s.interval_ms,
            s.gpu_ms.unwrap_or(0.0),
            s.levels_sampled,
            s.lod_requests,
            s.resident,
            if s.converged { ", converged" } else { "" },
            if s.lod_budget_limited { ", pool full: bias raised" } else { "" },
        );
    }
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

/// The transfer function: a file, or a preset over --tf-range or the value
/// range the brick metadata records (no scan of the data).
pub(crate) fn transfer_function(
    args: &RenderArgs,
    range: Option<(f32, f32)>,
) -> Result<TransferFunction> {
    let (lo, hi) = preset_range(args, range);
    if TransferFunction::is_file_spec(&args.tf) || Path::new(&args.tf).is_file() {
        return Ok(TransferFunction::load_in(Path::new(&args.tf), || {
            Ok((lo, hi))
        })?);
    }
    Ok(TransferFunction::preset(&args.tf, lo, hi)?)
}

/// The device options: the environment's, `--device` overriding
/// `FLEXBLOCK_DEVICE`.
pub(crate) fn device_options(args: &RenderArgs) -> DeviceOptions {
    let mut options = DeviceOptions::from_env();
    if args.device.is_some() {
        options.device.clone_from(&args.device);
    }
    if let Some(q) = args.upload_queue {
        options.upload_queue = q;
    }
    options
}

/// The data range presets span: `--tf-range`, else the source's value
/// range, else 0..1.
pub(crate) fn preset_range(args: &RenderArgs, range: Option<(f32, f32)>) -> (f32, f32) {
    match args.tf_range {
        Some(r) => r,
        None => range.filter(|(lo, hi)| lo < hi).unwrap_or((0.0, 1.0)),
    }
}

/// The camera of frame `i`, orbited by `extra_deg` of azimuth.
pub(crate) fn camera(args: &RenderArgs, geometry: &VolumeGeometry, extra_deg: f32) -> Camera {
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
            args.azimuth + extra_deg,
            args.elevation,
            projection,
        ),
    }
}
