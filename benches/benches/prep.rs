//! `prep` benchmark (not a test): throughput and peak memory of out-of-core
//! region growing + cropping + store writing on generated u8 volumes of
//! 256³, 512³ and 1024³ (the demo volume's closed form, streamed to a raw
//! file) with the memory budget fixed at 256 MiB. Each size runs in a child
//! process so its VmHWM is its own. The same run times an in-core 6-connected
//! flood fill of the 512³ volume (for the ratio) and a plain read of each
//! raw file (for the fraction of disk speed `prep` reaches; the page cache is
//! warm, as the file was just written — stated, not hidden).
//!
//! Writes `out/bench/prep.json`. `FLEXBLOCK_BENCH_QUICK=1`: 128³ and 256³.
//! Files go to `target/bench-prep/` (free space checked first).

use flexblock_benches::{median, out_dir};
use flexblock_partition::grow::{Connectivity, EmptySlices, GrowParams};
use flexblock_partition::prep::{prep, PrepParams, Segmentation};
use flexblock_partition::{procedural, Endian, RawLayout, RawSource, VoxelType};
use rayon::prelude::*;
use serde_json::{json, Value};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

const BUDGET: u64 = 256 << 20;

fn seed(n: u32) -> [u32; 3] {
    // Centre of the big blob at (0.28, 0.30, 0.30).
    [
        (0.28 * n as f32) as u32,
        (0.30 * n as f32) as u32,
        (0.30 * n as f32) as u32,
    ]
}

fn work_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-prep");
    let _ = std::fs::create_dir_all(&d);
    d
}

fn generate(n: u32, path: &Path) {
    generate_deep(n, n, path);
}

/// `n × n × nz`: slice `z` is slice `z mod n` of the `n³` demo volume.
fn generate_deep(n: u32, nz: u32, path: &Path) {
    if std::fs::metadata(path).is_ok_and(|m| m.len() == u64::from(n).pow(2) * u64::from(nz)) {
        return;
    }
    let tmp = path.with_extension("tmp");
    let mut f =
        std::io::BufWriter::with_capacity(8 << 20, std::fs::File::create(&tmp).expect("create"));
    for chunk in (0..nz).collect::<Vec<_>>().chunks(16) {
        let slices: Vec<Vec<u8>> = chunk
            .par_iter()
            .map(|&z| procedural::demo_slice(n, z % n))
            .collect();
        for s in slices {
            f.write_all(&s).expect("write");
        }
    }
    f.flush().expect("flush");
    drop(f);
    std::fs::rename(&tmp, path).expect("rename");
}

fn peak_rss() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// Child: one `prep` run of the `n × n × nz` file; prints JSON.
fn child_prep(n: u32, nz: u32, file: &Path) {
    let layout = RawLayout {
        dims: [n, n, nz],
        voxel: VoxelType::U8,
        endian: Endian::Little,
        offset: 0,
        spacing: [1.0; 3],
    };
    let mut src = RawSource::open(file, layout).expect("open");
    let dir = work_dir();
    let params = PrepParams {
        out: dir.join(format!("store-{n}-{nz}")),
        segmentation: Segmentation::Grow(GrowParams {
            channel: Default::default(),
            lo: 1.0,
            hi: 255.0,
            seeds: vec![seed(n)],
            connectivity: Connectivity::Six,
            slab: 20,
            empty: EmptySlices::Break,
            temp_dir: dir.clone(),
        }),
        brick_size: 64,
        slab_min: 8,
        slab_max: 64,
        memory: Some(BUDGET),
        temp_dir: dir,
        export_mask: None,
        fail_after_pieces: None,
        levels: None,
    };
    let (r, _) = prep(&mut src, params, None, &mut |_| {}).expect("prep");
    println!(
        "{}",
        json!({"n": n, "nz": nz, "seconds": r.seconds, "mb_per_s": r.input_bytes as f64 / r.seconds / 1e6,
               "peak_rss": peak_rss(), "nonempty_fraction": r.nonempty_fraction, "reduction": r.reduction,
               "slabs": r.slabs, "bricks": r.bricks, "grow_slab": r.grow_slab,
               "face_unions": r.grow.as_ref().map(|g| g.face_unions)})
    );
}

/// Child: in-core 6-connected flood fill of the `n³` file; prints JSON.
fn child_flood(n: u32, file: &Path) {
    let t0 = Instant::now();
    let data = std::fs::read(file).expect("read");
    let load = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let n = n as usize;
    let s = seed(n as u32).map(|v| v as usize);
    let mut mask = vec![false; data.len()];
    let mut stack = vec![(s[2] * n + s[1]) * n + s[0]];
    mask[stack[0]] = true;
    let mut count = 0u64;
    while let Some(i) = stack.pop() {
        count += 1;
        let (x, y, z) = (i % n, i / n % n, i / (n * n));
        let mut visit = |j: usize| {
            if data[j] >= 1 && !mask[j] {
                mask[j] = true;
                stack.push(j);
            }
        };
        if x > 0 {
            visit(i - 1)
        }
        if x + 1 < n {
            visit(i + 1)
        }
        if y > 0 {
            visit(i - n)
        }
        if y + 1 < n {
            visit(i + n)
        }
        if z > 0 {
            visit(i - n * n)
        }
        if z + 1 < n {
            visit(i + n * n)
        }
    }
    println!(
        "{}",
        json!({"n": n, "load_seconds": load, "fill_seconds": t1.elapsed().as_secs_f64(), "voxels": count, "peak_rss": peak_rss()})
    );
}

fn read_speed(file: &Path) -> f64 {
    let mut times = Vec::new();
    let len = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    for _ in 0..3 {
        let t = Instant::now();
        let mut f = std::fs::File::open(file).expect("open");
        let mut buf = vec![0u8; 1 << 20];
        while f.read(&mut buf).expect("read") > 0 {}
        times.push(t.elapsed().as_secs_f64());
    }
    len as f64 / median(&mut times) / 1e6
}

fn run_child(kind: &str, n: u32, nz: u32, file: &Path) -> Value {
    let out = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args([
            "--child",
            kind,
            &n.to_string(),
            file.to_str().expect("utf8"),
            &nz.to_string(),
        ])
        .output()
        .expect("child");
    assert!(
        out.status.success(),
        "child {kind} {n}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("child json")
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--list") {
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "--child") {
        let n: u32 = args[i + 2].parse().expect("n");
        let file = PathBuf::from(&args[i + 3]);
        let nz: u32 = args[i + 4].parse().expect("nz");
        match args[i + 1].as_str() {
            "prep" => child_prep(n, nz, &file),
            _ => child_flood(n, &file),
        }
        return;
    }
    let quick = std::env::var("FLEXBLOCK_BENCH_QUICK").is_ok_and(|v| v == "1");
    let sizes: &[u32] = if quick {
        &[128, 256]
    } else {
        &[256, 512, 1024]
    };
    let flood_n = if quick { 256 } else { 512 };
    let dir = work_dir();
    let biggest = u64::from(*sizes.last().unwrap_or(&256)).pow(3);
    let free = std::process::Command::new("df")
        .args(["-B1", "--output=avail"])
        .arg(&dir)
        .output()
        .ok()
        .and_then(|o| {
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .nth(1)?
                .trim()
                .parse::<u64>()
                .ok()
        })
        .unwrap_or(u64::MAX);
    let need: u64 = sizes.iter().map(|&n| u64::from(n).pow(3)).sum::<u64>() + 3 * biggest;
    if free < need {
        eprintln!(
            "prep bench needs {} MiB free in {}, has {} MiB",
            need >> 20,
            dir.display(),
            free >> 20
        );
        std::process::exit(1);
    }
    let mut rows = Vec::new();
    let mut flood = Value::Null;
    for &n in sizes {
        let file = dir.join(format!("demo-{n}.raw"));
        generate(n, &file);
        let disk = read_speed(&file);
        let r = run_child("prep", n, n, &file);
        println!(
            "prep {n:>4}³ ({:>6.0} MiB): {:6.2} s  {:7.1} MB/s  peak RSS {:6.1} MiB (budget {} MiB)  raw read {:7.1} MB/s  ({:.0}% of it)  slab {}",
            (u64::from(n).pow(3) >> 20) as f64,
            r["seconds"].as_f64().unwrap_or(0.0),
            r["mb_per_s"].as_f64().unwrap_or(0.0),
            r["peak_rss"].as_f64().unwrap_or(0.0) / 1048576.0,
            BUDGET >> 20,
            disk,
            100.0 * r["mb_per_s"].as_f64().unwrap_or(0.0) / disk,
            r["grow_slab"]
        );
        if n == flood_n {
            flood = run_child("flood", n, n, &file);
            let ratio = r["seconds"].as_f64().unwrap_or(0.0)
                / flood["fill_seconds"].as_f64().unwrap_or(1.0);
            println!(
                "in-core flood fill {n}³: {:.2} s (+ {:.2} s to load), peak RSS {:.0} MiB; prep / flood fill = {ratio:.2}",
                flood["fill_seconds"].as_f64().unwrap_or(0.0),
                flood["load_seconds"].as_f64().unwrap_or(0.0),
                flood["peak_rss"].as_f64().unwrap_or(0.0) / 1048576.0
            );
        }
        let mut row = r;
        row["raw_read_mb_per_s"] = json!(disk);
        rows.push(row);
        let _ = std::fs::remove_dir_all(dir.join(format!("store-{n}-{n}")));
    }
    // Depth series: the same slice size, ever more slices. Peak memory is
    // set by the slab (slices × area), so it must not grow with depth.
    let (dn, depths): (u32, &[u32]) = if quick {
        (128, &[64, 256])
    } else {
        (512, &[256, 1024, 4096])
    };
    let mut deep = Vec::new();
    for &nz in depths {
        let file = dir.join(format!("deep-{dn}-{nz}.raw"));
        generate_deep(dn, nz, &file);
        let r = run_child("prep", dn, nz, &file);
        println!(
            "prep {dn}²×{nz:<5} ({:>6.0} MiB): {:6.2} s  {:7.1} MB/s  peak RSS {:6.1} MiB",
            ((u64::from(dn).pow(2) * u64::from(nz)) >> 20) as f64,
            r["seconds"].as_f64().unwrap_or(0.0),
            r["mb_per_s"].as_f64().unwrap_or(0.0),
            r["peak_rss"].as_f64().unwrap_or(0.0) / 1048576.0
        );
        deep.push(r);
        let _ = std::fs::remove_dir_all(dir.join(format!("store-{dn}-{nz}")));
        let _ = std::fs::remove_file(&file);
    }
    let path = out_dir().join("prep.json");
    let report =
        json!({"budget_bytes": BUDGET, "runs": rows, "flood_fill": flood, "page_cache": "warm"});
    std::fs::write(&path, serde_json::to_string_pretty(&report).expect("json")).expect("write");
    println!("wrote {}", path.display());
}
