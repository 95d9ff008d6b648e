//! Level-of-detail benchmark (not a test): `render --lod auto` against
//! `--lod 0` on the same generated shape (the demo volume, prepped with
//! its levels) at 256³, 512³, 1024³ and 2048³, 512² images, the default
//! view and bias, `--device-memory 256M`. Per size, in a child process of
//! its own (so its peak RSS is its own): the first image's time (setup
//! and frame 0), frames to converge, bytes uploaded per frame until then,
//! the steady frame (median interval of the frames after convergence),
//! `submit_ms`, samples, device memory and peak RSS; then `--lod 0`'s
//! frame and the RMSE of the converged image against it. Writes
//! `out/bench/lod.json` and prints the table.
//!
//! Stores are cached in `data-cache/lod/` (the 2048³ one takes about a
//! minute to prep). `FLEXBLOCK_BENCH_QUICK=1` runs 256³ and 512³ only.
//! `lod --child raw 1024 data-cache/lod/demo-1024.raw` writes the 1 GiB
//! volume the VTK comparison reads.

use flexblock_benches::{median, out_dir};
use flexblock_engine::{
    BrickOptions, BrickRenderer, Device, DeviceOptions, Frame, LodOptions, LodRenderer, Validation,
};
use flexblock_partition::prep::{prep, LabelSet, PrepParams, Segmentation};
use flexblock_partition::procedural::DemoSlices;
use flexblock_partition::store::StoreBricks;
use flexblock_partition::BrickSource;
use flexblock_raytrace::{
    Camera, Image, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

const BUDGET: u64 = 256 << 20;
const SIZE: u32 = 512;
const FRAMES: u32 = 12;

fn peak_rss() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// The demo store of side `n` with its levels, made once.
fn store(n: u32) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data-cache/lod");
    let out = dir.join(format!("demo-{n}.store"));
    if out.join("manifest.json").is_file() {
        return out;
    }
    std::fs::create_dir_all(&dir).expect("cache dir");
    let t = Instant::now();
    let mut src = DemoSlices::new(n, [1.0; 3]);
    let segmentation = Segmentation::Mask {
        source: Box::new(DemoSlices::new(n, [1.0; 3])),
        labels: LabelSet::parse("1-4294967295").expect("labels"),
    };
    let params = PrepParams::new(out.clone(), segmentation, std::env::temp_dir());
    prep(&mut src, params, None, &mut |_| {}).expect("prep");
    eprintln!(
        "prepped the {n}³ demo store in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    out
}

fn levels(store: &Path) -> Vec<Arc<dyn BrickSource>> {
    let n = StoreBricks::open(store)
        .expect("store")
        .manifest()
        .levels
        .len();
    (0..=n as u32)
        .map(|l| {
            Arc::new(StoreBricks::open_level(store, l).expect("level")) as Arc<dyn BrickSource>
        })
        .collect()
}

/// `render`'s default view of a store: orbit at 1.3 diagonals, azimuth
/// 30°, elevation 20°, 40° field of view; the default TF over the range.
fn view(src: &dyn BrickSource) -> (VolumeGeometry, Camera, TransferFunction, RaycastSettings) {
    let l = src.layout();
    let geo = VolumeGeometry::centered(l.dims, l.spacing);
    let cam = Camera::orbit(
        geo.center(),
        1.3 * geo.diagonal(),
        30.0,
        20.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let (lo, hi) = src.ranges().value_range().unwrap_or((0.0, 255.0));
    let tf = TransferFunction::preset("default", lo, hi).expect("tf");
    (
        geo,
        cam,
        tf,
        RaycastSettings::for_spacing(geo.min_spacing()),
    )
}

fn device() -> Device {
    let mut o = DeviceOptions::from_env();
    o.validation = Validation::Off;
    Device::new(&o).expect("device")
}

/// Child: `--lod auto` at `bias`, FRAMES frames of the same view.
fn child_auto(store: &Path, bias: f32, image: &Path) {
    let start = Instant::now();
    let device = device();
    let levels = levels(store);
    let (geo, camera, tf, settings) = view(levels[0].as_ref());
    let options = LodOptions {
        device_memory: Some(BUDGET),
        bias,
        ..LodOptions::default()
    };
    let mut r = LodRenderer::new(&device, levels, geo, options).expect("renderer");
    let setup_ms = start.elapsed().as_secs_f64() * 1e3;
    let frame = Frame {
        camera,
        tf: &tf,
        settings,
        width: SIZE,
        height: SIZE,
    };
    let mut frames = Vec::new();
    let mut last = None;
    for _ in 0..FRAMES {
        let (img, stats) = r.render(&device, &frame).expect("frame");
        frames.push(serde_json::to_value(&stats).expect("json"));
        last = Some(img.image);
    }
    r.destroy(&device).expect("destroy");
    last.expect("image").save(image, [0.0; 3]).expect("save");
    println!(
        "{}",
        json!({"setup_ms": setup_ms, "frames": frames, "peak_rss": peak_rss()})
    );
}

/// Child: `--lod 0`, two frames (the second with the pool warm).
fn child_level0(store: &Path, image: &Path) {
    let device = device();
    let src: Arc<dyn BrickSource> = Arc::new(StoreBricks::open(store).expect("store"));
    let (geo, camera, tf, settings) = view(src.as_ref());
    let options = BrickOptions {
        device_memory: Some(BUDGET),
        ..BrickOptions::default()
    };
    let mut r = BrickRenderer::new(&device, src, geo, options).expect("renderer");
    let frame = Frame {
        camera,
        tf: &tf,
        settings,
        width: SIZE,
        height: SIZE,
    };
    let mut ms = Vec::new();
    let mut last = None;
    for _ in 0..2 {
        let (img, stats) = r.render(&device, &frame).expect("frame");
        ms.push(json!({"frame_ms": stats.frame_ms, "gpu_ms": stats.gpu_ms, "samples": stats.samples, "bytes_uploaded": stats.bytes_uploaded, "passes": stats.passes}));
        last = Some(img.image);
    }
    r.destroy(&device).expect("destroy");
    last.expect("image").save(image, [0.0; 3]).expect("save");
    println!("{}", json!({"frames": ms, "peak_rss": peak_rss()}));
}

/// `--child raw N PATH`: the demo volume of side N as raw u8 slices (for
/// the VTK peers, `benches/peers/vtk_side_by_side.py --volumes demo1024`).
fn write_raw(n: u32, path: &Path) {
    use std::io::Write;
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    for z in 0..n {
        f.write_all(&flexblock_partition::procedural::demo_slice(n, z))
            .expect("write");
    }
    f.flush().expect("flush");
}

fn run_child(args: &[&str]) -> Value {
    let out = std::process::Command::new(std::env::current_exe().expect("exe"))
        .arg("--child")
        .args(args)
        .output()
        .expect("child");
    assert!(
        out.status.success(),
        "child {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("child json")
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The figures of one `--lod auto` run.
fn summarize(auto: &Value) -> Value {
    let frames = auto["frames"].as_array().cloned().unwrap_or_default();
    let converged_at = frames.iter().position(|s| s["converged"] == true);
    let until = converged_at.map_or(frames.len(), |i| i + 1);
    let bytes: Vec<u64> = frames[..until]
        .iter()
        .map(|s| s["lod_bytes_uploaded"].as_u64().unwrap_or(0))
        .collect();
    let mut steady: Vec<f64> = frames[until.min(frames.len() - 1)..]
        .iter()
        .map(|s| f(&s["interval_ms"]))
        .collect();
    let mut submit: Vec<f64> = frames[until.min(frames.len() - 1)..]
        .iter()
        .map(|s| f(&s["submit_ms"]))
        .collect();
    let last = frames.last().cloned().unwrap_or_default();
    json!({
        "first_image_ms": f(&auto["setup_ms"]) + f(&frames[0]["frame_ms"]),
        "first_frame_ms": f(&frames[0]["frame_ms"]),
        "frames_to_converge": converged_at.map(|i| i + 1),
        "bytes_per_frame_until_converged": bytes,
        "steady_ms": median(&mut steady),
        "steady_submit_ms": median(&mut submit),
        "samples": last["samples"],
        "levels_sampled": last["levels_sampled"],
        "device_bytes": last["device_bytes"],
        "peak_rss": auto["peak_rss"],
        "converged": last["converged"],
        "lod_budget_limited": last["lod_budget_limited"],
        "lod_bias": last["lod_bias"],
    })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--list") {
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "--child") {
        let store = PathBuf::from(&args[i + 2]);
        let image = PathBuf::from(&args[i + 3]);
        match args[i + 1].as_str() {
            "auto" => child_auto(&store, args[i + 4].parse().expect("bias"), &image),
            "raw" => write_raw(args[i + 2].parse().expect("side"), &image),
            _ => child_level0(&store, &image),
        }
        return;
    }
    let quick = std::env::var("FLEXBLOCK_BENCH_QUICK").is_ok_and(|v| v == "1");
    let sizes: &[u32] = if quick {
        &[256, 512]
    } else {
        &[256, 512, 1024, 2048]
    };
    let out = out_dir().join("lod");
    std::fs::create_dir_all(&out).expect("out");
    let mut rows = Vec::new();
    println!(
        "{:>6} {:>10} {:>9} {:>8} {:>10} {:>9} {:>11} {:>9} {:>9} {:>11} {:>9} {:>10}",
        "side",
        "first ms",
        "frames",
        "steady",
        "submit",
        "samples",
        "device MB",
        "RSS MB",
        "lod0 ms",
        "RMSE",
        "bias",
        "converged"
    );
    for &n in sizes {
        let s = store(n);
        let auto_img = out.join(format!("auto-{n}.exr"));
        let zero_img = out.join(format!("level0-{n}.exr"));
        let auto = run_child(&[
            "auto",
            s.to_str().expect("utf8"),
            auto_img.to_str().expect("utf8"),
            "0",
        ]);
        let zero = run_child(&[
            "level0",
            s.to_str().expect("utf8"),
            zero_img.to_str().expect("utf8"),
        ]);
        let a = Image::read_exr(&auto_img).expect("auto image");
        let z = Image::read_exr(&zero_img).expect("level-0 image");
        let (rmse, max) = a.compare(&z).expect("same size");
        let mut row = summarize(&auto);
        row["side"] = json!(n);
        row["rmse_vs_lod0"] = json!(rmse);
        row["max_abs_vs_lod0"] = json!(max);
        row["lod0"] = zero.clone();
        println!(
            "{:>6} {:>10.1} {:>9} {:>8.1} {:>10.1} {:>9} {:>11.1} {:>9.1} {:>9.1} {:>11.3e} {:>9} {:>10}",
            n,
            f(&row["first_image_ms"]),
            row["frames_to_converge"],
            f(&row["steady_ms"]),
            f(&row["steady_submit_ms"]),
            row["samples"],
            f(&row["device_bytes"]) / 1e6,
            f(&row["peak_rss"]) / 1e6,
            f(&zero["frames"][1]["frame_ms"]),
            rmse,
            row["lod_bias"],
            row["converged"],
        );
        println!(
            "       bytes per frame until converged: {}",
            row["bytes_per_frame_until_converged"]
        );
        rows.push(row);
    }
    let file = out_dir().join("lod.json");
    std::fs::write(
        &file,
        serde_json::to_string_pretty(
            &json!({"size": SIZE, "device_memory": BUDGET, "frames": FRAMES, "rows": rows}),
        )
        .expect("json"),
    )
    .expect("write");
    println!("wrote {}", file.display());
}
