//! `flexblock info`: what an input or a store holds, to help pick a
//! threshold; for a store, a full verification against its checksums.

use crate::input::InputArgs;
use anyhow::Result;
use clap::Args;
use flexblock_partition::grow::qualify_value;
use flexblock_partition::store::{Manifest, Store};

/// Options of `flexblock info`.
#[derive(Args, Debug)]
pub struct InfoArgs {
    /// A volume (as for every subcommand) or a store directory.
    #[command(flatten)]
    pub input: InputArgs,

    /// Histogram bins.
    #[arg(long, value_name = "N", default_value_t = 32)]
    pub bins: usize,

    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

struct Stats {
    min: f64,
    max: f64,
    counts: Vec<u64>,
    total: u64,
}

/// Value range and histogram in two streaming passes over `src` (nothing is
/// held but one slice).
fn scan(
    src: &mut dyn FnMut(u32) -> Result<Option<flexblock_partition::VoxelData>>,
    nz: u32,
    bins: usize,
) -> Result<Stats> {
    let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
    for z in 0..nz {
        if let Some(s) = src(z)? {
            for i in 0..s.voxel_count() {
                let v = qualify_value(&s, i);
                if v.is_finite() {
                    min = min.min(v);
                    max = max.max(v);
                }
            }
        }
    }
    let bins = bins.max(1);
    let mut counts = vec![0u64; bins];
    let mut total = 0;
    let width = if max > min {
        (max - min) / bins as f64
    } else {
        1.0
    };
    for z in 0..nz {
        if let Some(s) = src(z)? {
            for i in 0..s.voxel_count() {
                let v = qualify_value(&s, i);
                if v.is_finite() {
                    counts[(((v - min) / width) as usize).min(bins - 1)] += 1;
                    total += 1;
                }
            }
        }
    }
    Ok(Stats {
        min,
        max,
        counts,
        total,
    })
}

fn print_histogram(s: &Stats) {
    let peak = s.counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let width = (s.max - s.min) / s.counts.len() as f64;
    for (i, &c) in s.counts.iter().enumerate() {
        let lo = s.min + i as f64 * width;
        let bar = "#".repeat(((c as f64 / peak).sqrt() * 50.0).round() as usize);
        eprintln!("  {lo:>12.3} .. {:<12.3} {c:>12}  {bar}", lo + width);
    }
}

/// Each level of a store: dimensions, brick records and their bytes
/// (level 0 first).
fn levels(m: &Manifest) -> Vec<(u32, [u32; 3], usize, u64)> {
    let record = |dims: [u32; 3]| {
        flexblock_partition::BrickLayout::new(dims, m.voxel, m.spacing, m.brick_size)
            .map_or(0, |l| l.record_bytes() as u64)
    };
    std::iter::once((0, m.dims, m.records.len()))
        .chain(m.levels.iter().map(|l| (l.level, l.dims, l.records.len())))
        .map(|(l, d, n)| (l, d, n, n as u64 * record(d)))
        .collect()
}

fn levels_json(m: &Manifest) -> serde_json::Value {
    levels(m)
        .into_iter()
        .map(|(level, dims, records, bytes)| {
            serde_json::json!({"level": level, "dims": dims, "records": records, "bytes": bytes})
        })
        .collect()
}

fn print_levels(m: &Manifest) {
    if m.levels.is_empty() {
        eprintln!("levels       full resolution only (`flexblock pyramid` adds levels)");
        return;
    }
    for (l, d, n, bytes) in levels(m) {
        eprintln!(
            "level {l:<6} {}x{}x{}, {n} brick records, {:.1} MiB",
            d[0],
            d[1],
            d[2],
            bytes as f64 / 1048576.0
        );
    }
    if let Some(h) = &m.histogram {
        let peak = h.bins.iter().copied().max().unwrap_or(0);
        eprintln!(
            "histogram    {} bins over {} .. {} (fullest bin {peak} voxels, {} non-finite)",
            h.bins.len(),
            h.min,
            h.max,
            h.non_finite
        );
    }
}

/// Runs `flexblock info`.
pub fn run(args: &InfoArgs) -> Result<()> {
    // A directory is a store when it holds store files or a store's lock
    // (else a volume: an image stack, raw slices or a DICOM series).
    let is_store = |p: &std::path::Path| {
        p.is_dir()
            && ["manifest.json", "pieces.bin", "pieces.1.bin", ".lock"]
                .iter()
                .any(|f| p.join(f).exists())
    };
    if let Some(p) = args.input.input.as_ref().filter(|p| is_store(p)) {
        let store = Store::open(p)?;
        let m = &store.manifest;
        let nz = m.dims[2];
        let stats = scan(&mut |z| Ok(Some(store.read_slice(z)?.0)), nz, args.bins)?;
        let voxels = m.dims.iter().map(|&d| d as u64).product::<u64>();
        if args.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "store": p, "verified": true, "dims": m.dims, "voxel": m.voxel.name(), "spacing": m.spacing,
                    "source": m.source, "segmentation": m.segmentation,
                    "nonempty_voxels": m.stats.nonempty_voxels,
                    "nonempty_fraction": m.stats.nonempty_voxels as f64 / voxels as f64,
                    "input_bytes": m.stats.input_bytes, "stored_bytes": m.stats.stored_bytes,
                    "pieces": m.pieces.len(), "slabs": m.slabs.len(), "bricks": m.bricks.len(), "brick_size": m.brick_size,
                    "version": m.version, "levels": levels_json(m),
                    "value_histogram": m.histogram,
                    "min": stats.min, "max": stats.max, "histogram": stats.counts,
                }))?
            );
            return Ok(());
        }
        eprintln!(
            "store        {} (verified: {} pieces, {} slabs, checksums match)",
            p.display(),
            m.pieces.len(),
            m.slabs.len()
        );
        eprintln!(
            "dimensions   {}x{}x{} {}, spacing {:?}",
            m.dims[0], m.dims[1], m.dims[2], m.voxel, m.spacing
        );
        eprintln!("source       {}", m.source);
        eprintln!("segmentation {}", m.segmentation);
        eprintln!(
            "non-empty    {} voxels ({:.2}%)",
            m.stats.nonempty_voxels,
            100.0 * m.stats.nonempty_voxels as f64 / voxels as f64
        );
        eprintln!(
            "stored       {} of {} bytes",
            m.stats.stored_bytes, m.stats.input_bytes
        );
        eprintln!("bricks       {} of {}³", m.bricks.len(), m.brick_size);
        print_levels(m);
        eprintln!(
            "stored values {} .. {} (outside the region: 0)",
            stats.min, stats.max
        );
        print_histogram(&stats);
        return Ok(());
    }
    let mut src = args.input.open()?;
    let dims = src.dims();
    let (t, sp, name) = (src.voxel_type(), src.spacing(), src.describe());
    let stats = scan(&mut |z| Ok(Some(src.read_slice(z)?)), dims[2], args.bins)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "input": name, "dims": dims, "voxel": t.name(), "spacing": sp,
                "min": stats.min, "max": stats.max, "finite_voxels": stats.total, "histogram": stats.counts,
            }))?
        );
        return Ok(());
    }
    eprintln!("input        {name}");
    eprintln!(
        "dimensions   {}x{}x{} {t}, spacing {sp:?}",
        dims[0], dims[1], dims[2]
    );
    eprintln!(
        "values       {} .. {} ({} finite voxels)",
        stats.min, stats.max, stats.total
    );
    print_histogram(&stats);
    Ok(())
}
