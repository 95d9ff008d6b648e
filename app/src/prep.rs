//! `flexblock prep`: segment, crop and store a volume out of core.

use crate::input::InputArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use flexblock_partition::formats::open_source_with;
use flexblock_partition::grow::{Channel, Connectivity, EmptySlices, GrowParams};
use flexblock_partition::prep::{prep, LabelSet, PrepParams, Progress, Segmentation};
use flexblock_partition::store::Store;
use flexblock_partition::{RawLayout, VoxelType};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Options of `flexblock prep`.
#[derive(Args, Debug)]
pub struct PrepArgs {
    #[command(flatten)]
    pub input: InputArgs,

    /// Store directory to write (created; a previous store there is replaced).
    #[arg(long, value_name = "STORE")]
    pub out: PathBuf,

    /// Region growing: inclusive range of qualifying values, in data units
    /// (luminance for rgb). Use with --seed. `flexblock info` helps pick it.
    #[arg(long, value_name = "LO:HI", allow_hyphen_values = true, value_parser = range_parser)]
    pub threshold: Option<(f64, f64)>,

    /// Region growing: a seed voxel (repeat for several regions).
    #[arg(long, value_name = "X,Y,Z", value_parser = seed_parser)]
    pub seed: Vec<[u32; 3]>,

    /// Segment by a mask volume instead (same dimensions; raw masks take
    /// the input's --dims and are u8 unless --mask-voxel says otherwise).
    #[arg(long, value_name = "MASK", conflicts_with_all = ["threshold", "seed"])]
    pub mask: Option<PathBuf>,

    /// Keep every non-zero voxel (the input is its own mask, labels
    /// 1-4294967295): for volumes that are already segmented, such as the
    /// built-in demo volume.
    #[arg(long, conflicts_with_all = ["threshold", "seed", "mask"])]
    pub nonzero: bool,

    /// Labels of the mask to keep, e.g. 3,7-9.
    #[arg(long, value_name = "SET", default_value = "1-4294967295")]
    pub labels: String,

    /// Voxel type of a raw mask.
    #[arg(long, value_name = "TYPE", default_value = "u8")]
    pub mask_voxel: VoxelType,

    /// For rgb/rgba volumes: the value thresholding sees, `luminance` or one
    /// channel `r`, `g`, `b`, `a` (every channel is kept in the store).
    #[arg(long, value_name = "CHANNEL", default_value = "luminance", value_parser = channel_parser)]
    pub channel: Channel,

    /// Neighbourhood for region growing: 6 (faces) or 26 (faces, edges, corners).
    #[arg(long, value_name = "6|26", default_value_t = 6, value_parser = connectivity_parser)]
    pub connectivity: u32,

    /// Slices per region-growing slab (lowered to fit --memory).
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub slab: u32,

    /// Let all-empty slices be skipped for continuity (bridges missing or
    /// damaged slices); by default they separate regions.
    #[arg(long)]
    pub bridge_empty: bool,

    /// Memory budget, e.g. 512M or 2G (K, M, G: powers of 1024).
    #[arg(long, value_name = "SIZE", default_value = "1G", value_parser = size_parser)]
    pub memory: u64,

    /// Directory for temporary files (removed on success, error and Ctrl-C).
    #[arg(long, value_name = "DIR")]
    pub temp_dir: Option<PathBuf>,

    /// Base brick (device brick) side in voxels. 32 (the default) renders
    /// ~35% faster than 64 at the same image (`flexblock bench`: finer
    /// empty-space skipping); 16 costs more per brick than it skips.
    #[arg(long, value_name = "N", default_value_t = 32)]
    pub brick: u32,

    /// Pyramid levels to write above full resolution, each half the
    /// resolution of the one below (`render --lod N` renders level N).
    /// Default: up to the first level that fits in one brick; 0 writes
    /// full resolution only.
    #[arg(long, value_name = "N")]
    pub levels: Option<u32>,

    /// Shortest slab of slab-projection slices (cuts at splits/merges only
    /// after this many slices).
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub slab_min: u32,

    /// Longest slab of slab-projection slices.
    #[arg(long, value_name = "N", default_value_t = 64)]
    pub slab_max: u32,

    /// Also write the mask (u8, 1 = region) as NRRD (.nrrd) or raw.
    #[arg(long, value_name = "PATH")]
    pub export_mask: Option<PathBuf>,

    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

fn range_parser(s: &str) -> Result<(f64, f64), String> {
    let (lo, hi) = s.split_once(':').ok_or("expected LO:HI, e.g. 40:255")?;
    let lo: f64 = lo.trim().parse().map_err(|_| "LO must be a number")?;
    let hi: f64 = hi.trim().parse().map_err(|_| "HI must be a number")?;
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return Err("expected finite LO ≤ HI".into());
    }
    Ok((lo, hi))
}

fn channel_parser(s: &str) -> Result<Channel, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "luminance" | "l" => Ok(Channel::Luminance),
        "r" | "red" => Ok(Channel::Index(0)),
        "g" | "green" => Ok(Channel::Index(1)),
        "b" | "blue" => Ok(Channel::Index(2)),
        "a" | "alpha" => Ok(Channel::Index(3)),
        _ => Err("expected luminance, r, g, b or a".into()),
    }
}

fn connectivity_parser(s: &str) -> Result<u32, String> {
    match s.trim() {
        "6" => Ok(6),
        "26" => Ok(26),
        _ => Err("expected 6 or 26".into()),
    }
}

fn seed_parser(s: &str) -> Result<[u32; 3], String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|_| "expected voxel indices X,Y,Z")?;
    match v.as_slice() {
        [x, y, z] => Ok([*x, *y, *z]),
        _ => Err("expected three voxel indices X,Y,Z".into()),
    }
}

/// Parses `512M`, `2G`, `1048576`.
pub fn size_parser(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, mul) = match t.char_indices().last() {
        Some((i, 'k' | 'K')) => (&t[..i], 1u64 << 10),
        Some((i, 'm' | 'M')) => (&t[..i], 1 << 20),
        Some((i, 'g' | 'G')) => (&t[..i], 1 << 30),
        _ => (t, 1),
    };
    let n: f64 = num
        .trim()
        .parse()
        .map_err(|_| "expected a size like 512M or 2G")?;
    if !(n.is_finite() && n > 0.0) {
        return Err("the size must be positive".into());
    }
    Ok((n * mul as f64) as u64)
}

/// Peak resident memory of this process (VmHWM), in bytes.
pub fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Runs `flexblock prep`.
pub fn run(args: &PrepArgs) -> Result<()> {
    let mut source = args.input.open()?;
    let dims = source.dims();
    let temp_dir = args.temp_dir.clone().unwrap_or_else(std::env::temp_dir);
    let segmentation = match (&args.mask, args.threshold) {
        _ if args.nonzero => Segmentation::Mask {
            source: args.input.open()?,
            labels: LabelSet::parse("1-4294967295")?,
        },
        (Some(mask), _) => {
            let layout = RawLayout {
                dims,
                voxel: args.mask_voxel,
                endian: args.input.endian,
                offset: 0,
                spacing: source.spacing(),
            };
            Segmentation::Mask {
                source: open_source_with(mask, Some(layout), layout.spacing)
                    .with_context(|| format!("--mask {}", mask.display()))?,
                labels: LabelSet::parse(&args.labels)?,
            }
        }
        (None, Some((lo, hi))) => {
            if args.seed.is_empty() {
                bail!("--threshold needs at least one --seed X,Y,Z");
            }
            Segmentation::Grow(GrowParams {
                channel: args.channel,
                lo,
                hi,
                seeds: args.seed.clone(),
                connectivity: if args.connectivity == 26 {
                    Connectivity::TwentySix
                } else {
                    Connectivity::Six
                },
                slab: args.slab,
                empty: if args.bridge_empty {
                    EmptySlices::Bridge
                } else {
                    EmptySlices::Break
                },
                temp_dir: temp_dir.clone(),
            })
        }
        (None, None) => bail!(
            "choose a segmentation: --threshold LO:HI --seed X,Y,Z, --mask MASK [--labels SET], or --nonzero"
        ),
    };
    if !args.brick.is_multiple_of(8) {
        // The store would partition but hold no brick records, so nothing
        // could render it and --levels would be ignored: say so now.
        log::warn!(
            "--brick {} is not a multiple of 8: the store will hold no brick records or pyramid \
             levels (partition works; render, view and --levels need a multiple of 8 from 8 to \
             1024, e.g. --brick 16 or 32)",
            args.brick
        );
    }
    let cancel = Arc::new(AtomicBool::new(false));
    {
        let c = cancel.clone();
        // A second Ctrl-C while cleaning up is ignored; the first one stops the run.
        let _ = ctrlc::set_handler(move || c.store(true, Ordering::Relaxed));
    }
    let params = PrepParams {
        out: args.out.clone(),
        segmentation,
        brick_size: args.brick,
        slab_min: args.slab_min,
        slab_max: args.slab_max,
        memory: Some(args.memory),
        temp_dir,
        export_mask: args.export_mask.clone(),
        fail_after_pieces: std::env::var("FLEXBLOCK_INJECT_STORE_FAILURE_AFTER")
            .ok()
            .and_then(|v| v.parse().ok()),
        levels: args.levels,
    };
    let bar = indicatif::ProgressBar::new(u64::from(dims[2]));
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>13} [{bar:32}] {pos}/{len} slices  {per_sec:>12}  {msg}",
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .progress_chars("=> "),
    );
    let started = std::time::Instant::now();
    let mut phase = "";
    let result = prep(
        source.as_mut(),
        params,
        Some(&cancel),
        &mut |p: Progress| {
            if p.phase != phase {
                phase = p.phase;
                bar.set_prefix(p.phase);
                bar.reset();
            }
            bar.set_position(u64::from(p.done));
            let s = started.elapsed().as_secs_f64().max(1e-9);
            bar.set_message(format!("{:.1} MB/s", p.bytes as f64 / s / 1e6));
        },
    );
    bar.finish_and_clear();
    if cancel.load(Ordering::Relaxed) {
        bail!(
            "interrupted: temporary files removed; {} is incomplete",
            args.out.display()
        );
    }
    let (report, manifest) = result?;
    let store = Store::open(&args.out)?;
    let mosaic = args.out.join("mosaic.png");
    crate::mosaic::write(&store, &mosaic)?;
    let peak = peak_rss();
    let mbs = report.input_bytes as f64 / report.seconds.max(1e-9) / 1e6;
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["store"] = serde_json::json!(args.out);
        v["mosaic"] = serde_json::json!(mosaic);
        v["mb_per_s"] = serde_json::json!(mbs);
        v["peak_rss_bytes"] = serde_json::json!(peak);
        v["pieces"] = serde_json::json!(manifest.pieces.len());
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    eprintln!("store        {}", args.out.display());
    eprintln!(
        "dimensions   {}x{}x{} {}",
        dims[0], dims[1], dims[2], report.voxel
    );
    eprintln!(
        "non-empty    {} voxels ({:.2}%)",
        report.nonempty_voxels,
        100.0 * report.nonempty_fraction
    );
    eprintln!(
        "stored       {:.1} MiB of {:.1} MiB input ({:.1}% less), {} pieces",
        mib(report.stored_bytes),
        mib(report.input_bytes),
        100.0 * report.reduction,
        manifest.pieces.len()
    );
    eprintln!(
        "slabs        {} slab-projection slices;  bricks {} of {}³",
        report.slabs, report.bricks, args.brick
    );
    if let Some(g) = &report.grow {
        eprintln!(
            "growing      slab {} slices, {} components, {} unions across slab faces, {} splits, {} merges",
            report.grow_slab.unwrap_or(0),
            g.components,
            g.face_unions,
            g.splits,
            g.merges
        );
    }
    eprintln!("time         {:.2} s, {mbs:.1} MB/s", report.seconds);
    eprintln!(
        "memory       peak {:.1} MiB (budget {:.0} MiB)",
        peak.map_or(f64::NAN, mib),
        mib(args.memory)
    );
    eprintln!("picture      {}", mosaic.display());
    Ok(())
}
