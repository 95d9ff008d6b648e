//! The ray tracer's knobs (the CPU queue tracer; the GPU tracer is being
//! built, issue #11): ray depth, shadows and the throughput cut-off, on the
//! lake scene (procedural, shipped with the binary), against a converged
//! reference (depth 10, cut-off 10⁻⁴).

use super::{Point, Section, Sizes};
use anyhow::Result;
use flexblock_raytrace::cells::CellGrid;
use flexblock_raytrace::scene::SceneFile;
use flexblock_raytrace::schedule::MaxWork;
use flexblock_raytrace::tracer::{QueueTracer, TraceOptions};
use flexblock_raytrace::world::World;
use flexblock_raytrace::Image;
use std::path::Path;

const LAKE: &str = include_str!("../../../assets/scenes/lake.toml");
const CLOUD_TF: &str = include_str!("../../../assets/tf/cloud.json");

#[derive(Clone, Copy, Debug, PartialEq)]
struct Config {
    depth: u32,
    shadows: bool,
    cutoff: f32,
}

const DEFAULT: Config = Config {
    depth: 5,
    shadows: true,
    cutoff: 0.01,
};

fn trace(cfg: Config, size: u32, frames: usize, base: &Path) -> Result<(Image, f64, u64)> {
    let mut scene = SceneFile::parse(LAKE, "lake.toml (built in)")?;
    scene.image.width = size;
    scene.image.height = size;
    scene.image.max_depth = cfg.depth;
    scene.image.throughput_cutoff = cfg.cutoff;
    if !cfg.shadows {
        for l in &mut scene.lights {
            match l {
                flexblock_raytrace::scene::LightSpec::Point { cast_shadows, .. }
                | flexblock_raytrace::scene::LightSpec::Directional { cast_shadows, .. } => {
                    *cast_shadows = false
                }
            }
        }
    }
    let world = World::build(&scene, base)?;
    let tracer = QueueTracer::new(
        &world,
        CellGrid::new(world.bounds, [2; 3]),
        TraceOptions {
            build_tree: false,
            ..Default::default()
        },
    );
    let cam = world.camera(0, 0.0);
    let mut secs = Vec::new();
    let mut last = None;
    for _ in 0..frames.max(1) {
        let f = tracer.trace(&cam, &mut MaxWork)?;
        secs.push(f.seconds * 1e3);
        last = Some(f);
    }
    secs.sort_by(f64::total_cmp);
    let f = last.expect("a frame");
    Ok((f.image, secs[secs.len() / 2], f.created.total()))
}

/// Measures the section.
pub fn run(sizes: &Sizes, out: &Path) -> Result<Section> {
    let size = if sizes.quick { 48 } else { 160 };
    // The scene's files where its relative paths expect them.
    let base = out.join("scene/scenes");
    std::fs::create_dir_all(&base)?;
    std::fs::create_dir_all(out.join("scene/tf"))?;
    std::fs::write(out.join("scene/tf/cloud.json"), CLOUD_TF)?;
    let base = base.as_path();
    let reference = Config {
        depth: 10,
        shadows: true,
        cutoff: 1e-4,
    };
    let (ref_img, ..) = trace(reference, size, 1, base)?;
    let mut configs = vec![("defaults", "all".to_string(), DEFAULT)];
    for depth in [0u32, 1, 2, 3] {
        configs.push(("ray depth", depth.to_string(), Config { depth, ..DEFAULT }));
    }
    configs.push((
        "shadows",
        "off".into(),
        Config {
            shadows: false,
            ..DEFAULT
        },
    ));
    for cutoff in [0.1f32, 0.001] {
        configs.push((
            "throughput cut-off",
            cutoff.to_string(),
            Config { cutoff, ..DEFAULT },
        ));
    }
    let mut points = Vec::new();
    for (knob, value, cfg) in configs {
        let (img, ms, rays) = trace(cfg, size, sizes.frames, base)?;
        points.push(Point {
            knob: knob.into(),
            value,
            time: ms,
            error: img.compare(&ref_img)?.0,
            default: cfg == DEFAULT,
            pareto: false,
            extra: serde_json::json!({ "rays": rays }),
        });
    }
    Ok(Section {
        name: "raytrace".into(),
        title: format!("Ray tracing (CPU queue tracer): error vs frame time (lake, {size}²)"),
        time_desc: "frame ms (median)".into(),
        error_desc: "RMSE vs converged reference".into(),
        reference: "ray depth 10, throughput cut-off 1e-4, shadows on".into(),
        meaning: "What each effect costs: fewer bounces or no shadow rays save time and add \
                  error; the cut-off drops rays whose contribution is small."
            .into(),
        points,
    })
}
