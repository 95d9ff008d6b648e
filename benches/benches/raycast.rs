//! Ray-cast benchmark (not a test). Writes `out/bench/raycast.json` and the
//! plot `out/bench/raycast_accuracy.png`.
//!
//! 1. Throughput: the demo volume at 128³ and 256³, images 256² and 512²,
//!    default settings (Δs = ½ voxel, exact filter, termination at 0.99, no
//!    shading): median GPU ms (timestamps), median wall ms, samples/s.
//! 2. What accuracy costs in time: RMSE against a Δs = 1/16 voxel reference
//!    (exact, no early termination) vs GPU ms, for Δs from 2 down to 1/8
//!    voxel, termination thresholds 0.9–1.0, exact and hardware filtering.
//!
//! `FLEXBLOCK_BENCH_QUICK=1` shrinks repetitions for a smoke run.

use flexblock_benches::{median, out_dir, register_plot_font};
use flexblock_engine::{Device, DeviceOptions, Frame, GpuVolume, Renderer, Validation};
use flexblock_partition::procedural;
use flexblock_raytrace::{
    Camera, Filter, Image, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use glam::Vec3;
use plotters::prelude::*;
use serde_json::{json, Value};

struct Bench {
    device: Device,
    renderer: Renderer,
    reps: usize,
}

struct Timing {
    gpu_ms: f64,
    wall_ms: f64,
    samples: u64,
    image: Image,
}

impl Bench {
    fn time(&mut self, volume: &GpuVolume, frame: &Frame<'_>) -> Timing {
        let warm = self
            .renderer
            .render(&self.device, volume, frame)
            .expect("render");
        let (mut gpu, mut wall) = (Vec::new(), Vec::new());
        for _ in 0..self.reps {
            let r = self
                .renderer
                .render(&self.device, volume, frame)
                .expect("render");
            gpu.push(r.gpu_ms.unwrap_or(r.wall_ms));
            wall.push(r.wall_ms);
        }
        Timing {
            gpu_ms: median(&mut gpu),
            wall_ms: median(&mut wall),
            samples: warm.samples,
            image: warm.image,
        }
    }
}

fn camera(geo: &VolumeGeometry) -> Camera {
    Camera::orbit(
        Vec3::ZERO,
        1.6 * geo.diagonal(),
        30.0,
        20.0,
        Projection::Perspective { fovy_deg: 40.0 },
    )
}

fn throughput(b: &mut Bench, tf: &TransferFunction) -> Vec<Value> {
    let mut rows = Vec::new();
    for n in [128u32, 256] {
        let v = procedural::demo(n);
        let geo = VolumeGeometry::centered(v.dims, v.spacing);
        let gv = GpuVolume::upload(&b.device, &v, geo).expect("upload");
        for size in [256u32, 512] {
            let frame = Frame {
                camera: camera(&geo),
                tf,
                settings: RaycastSettings::for_spacing(1.0),
                width: size,
                height: size,
            };
            let t = b.time(&gv, &frame);
            let sps = t.samples as f64 / (t.gpu_ms * 1e-3);
            println!(
                "raycast {n}³ at {size}²: GPU {:8.2} ms  wall {:8.2} ms  {:>10} samples  {:7.1} M samples/s",
                t.gpu_ms,
                t.wall_ms,
                t.samples,
                sps / 1e6
            );
            rows.push(json!({
                "volume": n, "image": size, "gpu_ms": t.gpu_ms, "wall_ms": t.wall_ms,
                "samples": t.samples, "samples_per_second": sps,
            }));
        }
        gv.release(&b.device);
    }
    rows
}

struct Curve {
    label: String,
    points: Vec<(f64, f64, f32)>, // (gpu ms, rmse, step)
}

fn accuracy(b: &mut Bench, tf: &TransferFunction, quick: bool) -> (Vec<Value>, Vec<Curve>) {
    let v = procedural::demo(128);
    let geo = VolumeGeometry::centered(v.dims, v.spacing);
    let gv = GpuVolume::upload(&b.device, &v, geo).expect("upload");
    let size = 256;
    let frame = |step: f32, ert: f32, filter: Filter| {
        let mut s = RaycastSettings::for_spacing(1.0);
        s.step = step;
        s.ert_threshold = ert;
        s.filter = filter;
        Frame {
            camera: camera(&geo),
            tf,
            settings: s,
            width: size,
            height: size,
        }
    };
    let reference = b
        .renderer
        .render(&b.device, &gv, &frame(1.0 / 16.0, 1.0, Filter::Exact))
        .expect("reference");
    let steps: &[f32] = if quick {
        &[2.0, 0.5]
    } else {
        &[2.0, 1.0, 0.5, 0.25, 0.125]
    };
    let erts: &[f32] = if quick {
        &[1.0]
    } else {
        &[0.9, 0.95, 0.99, 1.0]
    };
    let (mut rows, mut curves) = (Vec::new(), Vec::new());
    for filter in [Filter::Exact, Filter::Hardware] {
        for &ert in erts {
            let name = if filter == Filter::Exact {
                "exact"
            } else {
                "hardware"
            };
            let mut curve = Curve {
                label: format!("{name}, ERT {ert}"),
                points: Vec::new(),
            };
            for &step in steps {
                let t = b.time(&gv, &frame(step, ert, filter));
                let (rmse, max) = t.image.compare(&reference.image).expect("same size");
                println!(
                    "accuracy {name:8} ert {ert:4} step {step:6}: GPU {:8.2} ms  RMSE {rmse:.3e}  max {max:.3e}",
                    t.gpu_ms
                );
                rows.push(json!({
                    "filter": name, "ert": ert, "step_voxels": step, "gpu_ms": t.gpu_ms,
                    "wall_ms": t.wall_ms, "samples": t.samples, "rmse": rmse, "max_abs": max,
                }));
                curve.points.push((t.gpu_ms, rmse, step));
            }
            curves.push(curve);
        }
    }
    gv.release(&b.device);
    (rows, curves)
}

fn plot(curves: &[Curve], path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    register_plot_font()?;
    let pts = curves.iter().flat_map(|c| c.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y, _) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y.max(1e-9));
        y1 = y1.max(y);
    }
    let (w, h) = (1000u32, 700u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    draw(curves, &mut pixels, (w, h), (x0, x1, y0, y1))?;
    image::save_buffer(path, &pixels, w, h, image::ColorType::Rgb8)?;
    Ok(())
}

fn draw(
    curves: &[Curve],
    pixels: &mut [u8],
    size: (u32, u32),
    (x0, x1, y0, y1): (f64, f64, f64, f64),
) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(pixels, size).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Ray casting: image error vs GPU time (128³ demo volume, 256², lavapipe)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (x0 * 0.8..x1 * 1.25).log_scale(),
            (y0 * 0.5..y1 * 2.0).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("GPU time per frame [ms] (timestamps)")
        .y_desc("RMSE vs Δs = 1/16 voxel reference")
        .label_style(("sans-serif", 14))
        .draw()?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let data: Vec<(f64, f64)> = c.points.iter().map(|&(x, y, _)| (x, y.max(1e-9))).collect();
        chart
            .draw_series(LineSeries::new(data.clone(), color.stroke_width(2)))?
            .label(c.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart.draw_series(data.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        if i == 0 {
            for &(x, y, s) in &c.points {
                chart.draw_series(std::iter::once(Text::new(
                    format!("Δs={s}"),
                    (x, y.max(1e-9) * 1.25),
                    ("sans-serif", 13),
                )))?;
            }
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    root.present()?;
    Ok(())
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo bench -- --list` and `cargo test --benches` compatibility
    }
    let quick = std::env::var("FLEXBLOCK_BENCH_QUICK").is_ok_and(|v| v == "1");
    let mut options = DeviceOptions::from_env();
    options.validation = Validation::Off; // validation costs time; tests cover correctness
    let device = Device::new(&options).expect("Vulkan device");
    let renderer = Renderer::new(&device).expect("renderer");
    let device_name = device.info().name.clone();
    let mut b = Bench {
        device,
        renderer,
        reps: if quick { 1 } else { 5 },
    };
    let tf = TransferFunction::preset("default", 0.0, 255.0).expect("preset");
    let rows = throughput(&mut b, &tf);
    let (acc_rows, curves) = accuracy(&mut b, &tf, quick);
    let dir = out_dir();
    let report = json!({
        "device": device_name,
        "repetitions": b.reps,
        "throughput": rows,
        "accuracy": acc_rows,
    });
    let json_path = dir.join("raycast.json");
    std::fs::write(
        &json_path,
        serde_json::to_string_pretty(&report).expect("json"),
    )
    .expect("write json");
    let png = dir.join("raycast_accuracy.png");
    match plot(&curves, &png) {
        Ok(()) => println!("wrote {} and {}", json_path.display(), png.display()),
        Err(e) => {
            eprintln!("plot failed: {e}");
            std::process::exit(1);
        }
    }
    b.renderer.destroy(&b.device).expect("destroy");
}
