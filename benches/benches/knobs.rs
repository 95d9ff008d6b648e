//! What the bricked ray caster's accuracy knobs cost and save (not a test):
//! for each knob, the image error (RMSE over premultiplied RGBA) against
//! the exact path (exact trilinear values, exact gradients, exact transfer
//! function, skipping on — which is exact) and the median frame time of
//! frames 2–4. Volumes: `ch2` (181×217×181 MRI) when `data-cache/` has it
//! (`scripts/fetch-data.sh`), and the 256³ demo volume; 512², shaded,
//! Δs = ½ voxel. Writes `out/bench/knobs.json` and `out/bench/knobs.png`.
//! `FLEXBLOCK_BENCH_QUICK=1`: 256², the demo volume only.

use flexblock_benches::{median, out_dir, register_plot_font};
use flexblock_engine::{
    BrickOptions, BrickRenderer, Device, DeviceOptions, Frame, Gradient, Validation,
};
use flexblock_partition::{procedural, BrickSource, Volume, VolumeBricks};
use flexblock_raytrace::{
    Camera, Filter, Image, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use glam::Vec3;
use plotters::prelude::*;
use serde_json::{json, Value};
use std::sync::Arc;

struct Knob {
    name: &'static str,
    gradient: Gradient,
    table: Option<u32>,
    filter: Filter,
    skipping: bool,
}

const KNOBS: [Knob; 9] = [
    Knob {
        name: "exact (reference)",
        gradient: Gradient::Exact,
        table: None,
        filter: Filter::Exact,
        skipping: true,
    },
    Knob {
        name: "no skipping",
        gradient: Gradient::Exact,
        table: None,
        filter: Filter::Exact,
        skipping: false,
    },
    Knob {
        name: "gradient filtered",
        gradient: Gradient::Filtered,
        table: None,
        filter: Filter::Exact,
        skipping: true,
    },
    Knob {
        name: "gradient precomputed",
        gradient: Gradient::Precomputed,
        table: None,
        filter: Filter::Exact,
        skipping: true,
    },
    Knob {
        name: "TF table 256",
        gradient: Gradient::Exact,
        table: Some(256),
        filter: Filter::Exact,
        skipping: true,
    },
    Knob {
        name: "TF table 4096",
        gradient: Gradient::Exact,
        table: Some(4096),
        filter: Filter::Exact,
        skipping: true,
    },
    Knob {
        name: "hardware filter",
        gradient: Gradient::Exact,
        table: None,
        filter: Filter::Hardware,
        skipping: true,
    },
    Knob {
        name: "precomputed + table 4096",
        gradient: Gradient::Precomputed,
        table: Some(4096),
        filter: Filter::Exact,
        skipping: true,
    },
    Knob {
        name: "precomputed + table + hw filter",
        gradient: Gradient::Precomputed,
        table: Some(4096),
        filter: Filter::Hardware,
        skipping: true,
    },
];

fn main() {
    let quick = std::env::var("FLEXBLOCK_BENCH_QUICK").is_ok_and(|v| v == "1");
    let size = if quick { 256 } else { 512 };
    let mut o = DeviceOptions::from_env();
    o.validation = Validation::Off;
    let device = Device::new(&o).expect("device");
    let mut volumes: Vec<(String, Volume)> = vec![(
        "demo-256".into(),
        procedural::demo(if quick { 128 } else { 256 }),
    )];
    let ch2 = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data-cache/ch2.nii.gz");
    if !quick && ch2.is_file() {
        let mut src =
            flexblock_partition::formats::open_source_with(&ch2, None, [1.0; 3]).expect("ch2");
        volumes.insert(
            0,
            ("ch2".into(), Volume::load(src.as_mut()).expect("read ch2")),
        );
    }
    let mut rows = Vec::new();
    for (name, v) in &volumes {
        let geo = VolumeGeometry::centered(v.dims, v.spacing);
        let (lo, hi) = v.value_range().unwrap_or((0.0, 255.0));
        let tf = TransferFunction::preset("default", lo, hi).expect("tf");
        let src: Arc<dyn BrickSource> =
            Arc::new(VolumeBricks::new(v, 64, name.clone()).expect("bricks"));
        let cam = Camera::orbit(
            Vec3::ZERO,
            1.3 * geo.diagonal(),
            30.0,
            20.0,
            Projection::Perspective { fovy_deg: 40.0 },
        );
        let mut reference: Option<Image> = None;
        for k in &KNOBS {
            let mut s = RaycastSettings::for_spacing(geo.min_spacing());
            s.shading = Some(Phong::default());
            s.filter = k.filter;
            let f = Frame {
                camera: cam,
                tf: &tf,
                settings: s,
                width: size,
                height: size,
            };
            let opts = BrickOptions {
                gradient: k.gradient,
                tf_table: k.table,
                skipping: k.skipping,
                ..BrickOptions::default()
            };
            let mut r = BrickRenderer::new(&device, Arc::clone(&src), geo, opts).expect("renderer");
            let mut ms = Vec::new();
            let mut last = None;
            for i in 0..4 {
                let (img, st) = r.render(&device, &f).expect("render");
                if i > 0 {
                    ms.push(st.frame_ms);
                }
                last = Some((img.image, st));
            }
            r.destroy(&device).expect("destroy");
            let Some((img, st)) = last else { continue };
            let rmse = match &reference {
                None => {
                    reference = Some(img);
                    0.0
                }
                Some(e) => img.compare(e).expect("same size").0,
            };
            let row = json!({
                "volume": name, "knob": k.name, "frame_ms": median(&mut ms), "gpu_ms": st.gpu_ms,
                "rmse_vs_exact": rmse, "samples": st.samples, "pool_bytes": st.pool_bytes,
            });
            println!("{row}");
            rows.push(row);
        }
    }
    let out = out_dir();
    std::fs::write(
        out.join("knobs.json"),
        serde_json::to_string_pretty(
            &json!({"device": device.info().name, "image": size, "rows": rows}),
        )
        .expect("json"),
    )
    .expect("write");
    if let Err(e) = plot(&rows, &out.join("knobs.png")) {
        eprintln!("plot: {e}");
    }
}

fn plot(rows: &[Value], path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    register_plot_font()?;
    let (w, h) = (1000u32, 700u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let pts: Vec<(f64, f64, String, String)> = rows
            .iter()
            .map(|r| {
                (
                    r["frame_ms"].as_f64().unwrap_or(1.0),
                    r["rmse_vs_exact"].as_f64().unwrap_or(0.0).max(1e-9),
                    r["knob"].as_str().unwrap_or("").to_string(),
                    r["volume"].as_str().unwrap_or("").to_string(),
                )
            })
            .collect();
        let x1 = pts.iter().map(|p| p.0).fold(1.0, f64::max) * 1.3;
        let x0 = pts.iter().map(|p| p.0).fold(f64::MAX, f64::min) * 0.7;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Bricked ray casting knobs: error vs frame time (512², shaded, lavapipe)",
                ("sans-serif", 20),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((x0..x1).log_scale(), (1e-9f64..1e-1).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("frame ms (median)")
            .y_desc("RMSE vs exact path (1e-9 = exact)")
            .draw()?;
        let volumes: Vec<String> = {
            let mut v: Vec<String> = pts.iter().map(|p| p.3.clone()).collect();
            v.dedup();
            v
        };
        for (i, vol) in volumes.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            for p in pts.iter().filter(|p| &p.3 == vol) {
                chart.draw_series(std::iter::once(Circle::new((p.0, p.1), 5, color.filled())))?;
                chart.draw_series(std::iter::once(Text::new(
                    format!("{} ({})", p.2, vol),
                    (p.0, p.1 * 1.4),
                    ("sans-serif", 12),
                )))?;
            }
        }
        root.present()?;
    }
    image::save_buffer(path, &pixels, w, h, image::ColorType::Rgb8)?;
    Ok(())
}
