//! Bricked ray casting benchmark (not a test), on a store written by `prep`
//! from a generated volume. Writes `out/bench/bricks.json` and
//! `out/bench/bricks_budget.png`.
//!
//! 1. Streaming: store→slot throughput (reader threads: read + checksum;
//!    the frame: convert into staging; the GPU: buffer→image copies) on a
//!    cold pool each frame, against a sequential read of the same bytes
//!    (`bricks.bin`, 1 MiB reads, page cache warm), and the share of the
//!    host's streaming time hidden behind GPU work.
//! 2. Frame time against the device budget, from a pool holding all bricked
//!    tiles down to 1/16 of them (the 1/4 row is "a volume 4× the budget"):
//!    median frame ms of frames 2–4 of an orbit (steady state), passes,
//!    uploads and pool hits per frame.
//! 3. Pool hits per frame over a 12-frame orbit at half the bricked bytes.
//!
//! `FLEXBLOCK_BENCH_QUICK=1`: a 128³ volume, fewer frames.

use flexblock_benches::{median, out_dir, register_plot_font};
use flexblock_engine::{
    BrickOptions, BrickPool, BrickRenderer, Device, DeviceOptions, Frame, FrameStats, Validation,
};
use flexblock_partition::prep::{prep, PrepParams, Segmentation};
use flexblock_partition::store::StoreBricks;
use flexblock_partition::{procedural, BrickSource, OwnedSlices};
use flexblock_raytrace::{
    Camera, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use glam::Vec3;
use plotters::prelude::*;
use serde_json::{json, Value};
use std::io::Read;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let quick = std::env::var("FLEXBLOCK_BENCH_QUICK").is_ok_and(|v| v == "1");
    let n = if quick { 128 } else { 256 };
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-bricks");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("bench dir");
    let store = dir.join(format!("demo-{n}.store"));
    let v = procedural::demo(n);
    let mut p = PrepParams::new(store.clone(), Segmentation::nonzero(v.clone()), dir.clone());
    p.brick_size = 32;
    prep(&mut OwnedSlices(v), p, None, &mut |_| {}).expect("prep");
    let source: Arc<dyn BrickSource> = Arc::new(StoreBricks::open(&store).expect("open store"));
    let layout = *source.layout();
    let geometry = VolumeGeometry::centered(layout.dims, layout.spacing);
    let mut o = DeviceOptions::from_env();
    o.validation = Validation::Off;
    let device = Device::new(&o).expect("device");
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
    let mut settings = RaycastSettings::for_spacing(1.0);
    settings.shading = Some(Phong::default());
    let size = if quick { 256 } else { 512 };
    let frame = |i: usize| Frame {
        camera: Camera::orbit(
            Vec3::ZERO,
            1.6 * geometry.diagonal(),
            30.0 + 5.0 * i as f32,
            20.0,
            Projection::Perspective { fovy_deg: 40.0 },
        ),
        tf: &tf,
        settings,
        width: size,
        height: size,
    };
    let format = flexblock_engine::conv::voxel_format(layout.voxel).expect("scalar");
    let new_renderer = |o: BrickOptions| {
        BrickRenderer::new(&device, Arc::clone(&source), geometry, o).expect("renderer")
    };
    let all = {
        let mut r = new_renderer(options(None));
        let (_, s) = r.render(&device, &frame(0)).expect("render");
        r.destroy(&device).expect("destroy");
        s.tiles_bricked as u32
    };
    println!(
        "store {n}³, {}³ tiles: {} bricked tiles in the first view",
        layout.tile, all
    );

    // 1. Streaming on a cold pool.
    let seq = sequential_read_gbps(&store.join("bricks.bin"));
    let mut streaming = Vec::new();
    // One renderer (pipelines built by a first frame); per view the pool
    // is cleared, so the frame streams every brick (cold), then the same
    // view with every brick resident (warm, the median of 3 frames): the
    // difference is what streaming costs the frame beyond what overlaps
    // the GPU.
    let mut r = new_renderer(options(None));
    r.render(&device, &frame(0)).expect("warm-up");
    for i in 0..if quick { 2 } else { 6 } {
        r.clear_pool();
        let (_, cold) = r.render(&device, &frame(i)).expect("render");
        let mut warm: Vec<FrameStats> = (0..3)
            .map(|_| r.render(&device, &frame(i)).expect("render").1)
            .collect();
        warm.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
        if warm[1].uploaded == 0 {
            streaming.push(streaming_row(&cold, &warm[1], seq));
        }
    }
    r.destroy(&device).expect("destroy");
    let mut hidden: Vec<f64> = streaming
        .iter()
        .filter_map(|r| r["hidden_share"].as_f64())
        .collect();
    let mut exposed: Vec<f64> = streaming
        .iter()
        .filter_map(|r| r["exposed_ms"].as_f64())
        .collect();
    println!(
        "streaming: median hidden share {:.2}, median exposed {:.1} ms over {} views",
        median(&mut hidden),
        median(&mut exposed),
        streaming.len()
    );
    for r in &streaming {
        println!("streaming: {r}");
    }

    // 2. Frame time against the device budget.
    let mut sweep = Vec::new();
    for div in [1u32, 2, 4, 8, 16] {
        let slots = (all / div).max(1);
        let budget = budget_for(&device, &layout, format, slots);
        let mut r = new_renderer(options(Some(budget)));
        let stats: Vec<FrameStats> = (0..4)
            .map(|i| r.render(&device, &frame(i)).expect("render").1)
            .collect();
        r.destroy(&device).expect("destroy");
        let mut ms: Vec<f64> = stats[1..].iter().map(|s| s.frame_ms).collect();
        let row = json!({
            "fraction_of_bricked": stats[0].pool_slots as f64 / f64::from(all), "budget_bytes": budget, "slots": stats[0].pool_slots,
            "frame_ms": median(&mut ms), "gpu_ms": stats[3].gpu_ms, "passes": stats[3].passes,
            "uploaded": stats[3].uploaded, "hits": stats[3].resident_hits, "evicted": stats[3].evicted,
        });
        println!("budget 1/{div}: {row}");
        sweep.push(row);
    }

    // 3. Pool hits per frame over an orbit at half the bricked bytes.
    let slots = (all / 2).max(1);
    let budget = budget_for(&device, &layout, format, slots);
    let mut r = new_renderer(options(Some(budget)));
    let orbit: Vec<Value> = (0..if quick { 4 } else { 12 })
        .map(|i| {
            let (_, s) = r.render(&device, &frame(i)).expect("render");
            json!({"frame": i, "hits": s.resident_hits, "uploaded": s.uploaded, "bricked": s.tiles_bricked, "passes": s.passes, "frame_ms": s.frame_ms})
        })
        .collect();
    r.destroy(&device).expect("destroy");
    // The same orbit with alternating frames (back to front on odd frames;
    // termination off on both so the frames agree).
    let mut o = options(Some(budget));
    o.alternate = true;
    let mut r = new_renderer(o);
    let alternating: Vec<Value> = (0..if quick { 4 } else { 12 })
        .map(|i| {
            let mut f = frame(i);
            f.settings.ert_threshold = 1.0;
            let (_, s) = r.render(&device, &f).expect("render");
            json!({"frame": i, "hits": s.resident_hits, "uploaded": s.uploaded, "bricked": s.tiles_bricked, "passes": s.passes, "frame_ms": s.frame_ms, "back_to_front": s.back_to_front})
        })
        .collect();
    r.destroy(&device).expect("destroy");
    println!(
        "orbit hits, alternating: {:?}",
        alternating
            .iter()
            .map(|o| o["hits"].as_u64().unwrap_or(0))
            .collect::<Vec<_>>()
    );
    println!(
        "orbit hits: {:?}",
        orbit
            .iter()
            .map(|o| o["hits"].as_u64().unwrap_or(0))
            .collect::<Vec<_>>()
    );

    let out = out_dir();
    let report = json!({
        "device": device.info().name, "volume": n, "tile": layout.tile, "image": size,
        "sequential_read_gbps": seq, "streaming": streaming, "budget_sweep": sweep, "orbit": orbit, "orbit_alternating": alternating,
    });
    std::fs::write(
        out.join("bricks.json"),
        serde_json::to_string_pretty(&report).expect("json"),
    )
    .expect("write");
    if let Err(e) = plot(&sweep, &out.join("bricks_budget.png")) {
        eprintln!("plot: {e}");
    }
    println!("wrote {}", out.join("bricks.json").display());
}

/// Device memory for about `slots` slots: the real size of one row of
/// slots (at most the texture limit), scaled up for more rows.
fn budget_for(
    device: &Device,
    layout: &flexblock_partition::BrickLayout,
    format: flexblock_engine::conv::VoxelFormat,
    slots: u32,
) -> u64 {
    let row = slots.min(4096 / layout.record_side()).max(1);
    let bytes = BrickPool::budget_for(device, layout, format, row).expect("budget");
    bytes.max(bytes / u64::from(row) * u64::from(slots))
}

fn options(device_memory: Option<u64>) -> BrickOptions {
    BrickOptions {
        device_memory,
        host_memory: 256 << 20,
        skipping: true,
        readers: 2,
        ..BrickOptions::default()
    }
}

fn sequential_read_gbps(path: &std::path::Path) -> f64 {
    let mut best = Vec::new();
    for _ in 0..3 {
        let mut f = std::fs::File::open(path).expect("open");
        let mut buf = vec![0u8; 1 << 20];
        let (t, mut n) = (Instant::now(), 0u64);
        loop {
            let k = f.read(&mut buf).expect("read");
            if k == 0 {
                break;
            }
            n += k as u64;
        }
        best.push(n as f64 / t.elapsed().as_secs_f64() / 1e9);
    }
    median(&mut best)
}

fn streaming_row(s: &FrameStats, warm: &FrameStats, seq: f64) -> Value {
    // Streaming time: reads (two threads, summed, so /2), staging, and
    // the GPU's buffer→atlas copies; what the frame could not hide is its
    // time beyond the same frame with every brick already resident, less
    // the gradient precomputation of the uploaded bricks (not streaming:
    // with precomputed gradients a cold frame also computes them).
    let host_ms = s.read_ms / 2.0 + s.stage_ms;
    let streaming_ms = host_ms + s.upload_gpu_ms;
    let exposed = (s.frame_ms - warm.frame_ms - s.gradient_gpu_ms).max(0.0);
    json!({
        "bytes": s.bytes_uploaded, "uploaded": s.uploaded, "read_gbps_per_thread": s.read_gbps,
        "staging_gbps": if s.stage_ms > 0.0 { s.bytes_uploaded as f64 / (s.stage_ms * 1e-3) / 1e9 } else { 0.0 },
        "store_to_slot_gbps": s.bytes_uploaded as f64 / (streaming_ms.max(1e-6) * 1e-3) / 1e9,
        "upload_gpu_ms": s.upload_gpu_ms, "streaming_ms": streaming_ms,
        "sequential_read_gbps": seq, "host_streaming_ms": host_ms, "frame_ms": s.frame_ms,
        "gpu_ms": s.gpu_ms, "warm_frame_ms": warm.frame_ms, "exposed_ms": exposed,
        "gradient_gpu_ms": s.gradient_gpu_ms,
        "hidden_share": if streaming_ms > 0.0 { (1.0 - exposed / streaming_ms).clamp(0.0, 1.0) } else { 1.0 },
    })
}

fn plot(rows: &[Value], path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    register_plot_font()?;
    let pts: Vec<(f64, f64, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["fraction_of_bricked"].as_f64().unwrap_or(0.0),
                r["frame_ms"].as_f64().unwrap_or(0.0),
                r["passes"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    let ymax = pts.iter().map(|p| p.1).fold(0.0, f64::max) * 1.2;
    let (w, h) = (900u32, 600u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Frame time vs device budget (bricked, shaded, lavapipe)",
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d((0.04f64..1.3).log_scale(), 0.0..ymax)?;
        chart
            .configure_mesh()
            .x_desc("budget / bytes of the bricked tiles")
            .y_desc("frame ms (median)")
            .draw()?;
        chart.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            BLUE.stroke_width(2),
        ))?;
        for &(x, y, passes) in &pts {
            chart.draw_series(std::iter::once(Circle::new((x, y), 4, BLUE.filled())))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{passes} passes"),
                (x, y + ymax * 0.03),
                ("sans-serif", 13),
            )))?;
        }
        root.present()?;
    }
    image::save_buffer(path, &pixels, w, h, image::ColorType::Rgb8)?;
    Ok(())
}
