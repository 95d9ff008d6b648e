//! The ray caster's knobs (bricked renderer, the frame path of `render`):
//! step, early termination, filter, gradient mode, transfer-function table,
//! brick size, device budget (passes) and the pyramid level rendered
//! (`render --lod`, from a store of the volume) or `--lod auto`'s bias (−1 to
//! 2, timed once converged), on the built-in demo volume,
//! shaded, from `flexblock render`'s defaults (automatic gradients, a
//! 4096-entry TF table), against a converged reference (step ⅛ voxel,
//! every knob exact).

use super::{Point, Section, Sizes};
use anyhow::{Context, Result};
use flexblock_engine::{
    BrickOptions, BrickRenderer, Device, DeviceOptions, Frame, Gradient, LodOptions, LodRenderer,
};
use flexblock_partition::prep::{prep, PrepParams, Segmentation};
use flexblock_partition::store::StoreBricks;
use flexblock_partition::{procedural, BrickSource, VolumeBricks};
use flexblock_raytrace::{
    Camera, Filter, Image, Phong, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
};
use glam::Vec3;
use std::sync::Arc;

/// One configuration: every knob's value.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Config {
    /// Step in voxels of the smallest spacing.
    step: f32,
    ert: f32,
    filter: Filter,
    gradient: Gradient,
    table: Option<u32>,
    brick: u32,
    /// Device budget as a fraction of what the frame would upload.
    budget: Option<f32>,
    /// The pyramid level rendered (`render --lod`; above 0 from a store).
    level: u32,
    /// `render --lod auto` at this bias (from the store's pyramid; timed
    /// once converged), instead of one level.
    lod_bias: Option<f32>,
}

/// `flexblock render`'s defaults (and `prep`'s brick size).
const DEFAULT: Config = Config {
    step: 0.5,
    ert: 0.99,
    filter: Filter::Exact,
    gradient: Gradient::Auto,
    table: Some(4096),
    brick: 32,
    budget: None,
    level: 0,
    lod_bias: None,
};

/// The configurations tried: each knob alone off its default (levels 1
/// to `levels` of the store's pyramid).
fn configs(levels: u32) -> Vec<(&'static str, String, Config)> {
    let mut v = Vec::new();
    for step in [0.25f32, 0.5, 1.0, 2.0] {
        v.push(("step", format!("{step} voxel"), Config { step, ..DEFAULT }));
    }
    for ert in [0.9f32, 0.95, 1.0] {
        v.push((
            "early termination",
            format!("α ≥ {ert}"),
            Config { ert, ..DEFAULT },
        ));
    }
    v.push((
        "filter",
        "hardware".into(),
        Config {
            filter: Filter::Hardware,
            ..DEFAULT
        },
    ));
    for (name, gradient) in [
        ("exact", Gradient::Exact),
        ("filtered", Gradient::Filtered),
        ("precomputed", Gradient::Precomputed),
    ] {
        v.push((
            "gradient",
            name.into(),
            Config {
                gradient,
                ..DEFAULT
            },
        ));
    }
    for t in [Some(256u32), Some(1024), None] {
        v.push((
            "TF table",
            t.map_or("exact".into(), |t| format!("{t} entries")),
            Config {
                table: t,
                ..DEFAULT
            },
        ));
    }
    for brick in [16u32, 64] {
        v.push((
            "brick size",
            format!("{brick}³"),
            Config { brick, ..DEFAULT },
        ));
    }
    // With 16³ bricks, so that even a small volume spans many slots; compare
    // with the 16³ point, which has no budget.
    for f in [0.5f32, 0.25] {
        v.push((
            "device budget",
            format!("{f} of the data, 16³"),
            Config {
                budget: Some(f),
                brick: 16,
                ..DEFAULT
            },
        ));
    }
    for level in 1..=levels {
        v.push((
            "level (--lod)",
            format!("level {level}"),
            Config { level, ..DEFAULT },
        ));
    }
    for bias in [-1.0f32, 0.0, 1.0, 2.0] {
        v.push((
            "level of detail (--lod auto)",
            format!("bias {bias}"),
            Config {
                lod_bias: Some(bias),
                ..DEFAULT
            },
        ));
    }
    v
}

/// What every configuration renders: the device, volume, view and size.
struct Bench<'a> {
    device: &'a Device,
    volume: &'a flexblock_partition::Volume,
    geo: VolumeGeometry,
    tf: &'a TransferFunction,
    camera: Camera,
    size: u32,
    /// A store of the volume with its pyramid (for the level knob).
    store: &'a std::path::Path,
}

/// One configuration's result: the last frame's image, the median frame
/// ms of the timed frames, its passes, and the bytes the first (cold)
/// frame uploaded.
struct Rendered {
    image: Image,
    ms: f64,
    passes: usize,
    uploaded: u64,
}

impl Bench<'_> {
    /// Renders `cfg` for one warm-up and `frames` timed frames (none: the
    /// one frame is timed); a budget is a fraction of `data_bytes`.
    fn render(&self, cfg: Config, frames: usize, data_bytes: u64) -> Result<Rendered> {
        if let Some(bias) = cfg.lod_bias {
            return self.render_auto(cfg, bias, frames);
        }
        let device = self.device;
        let (src, geo): (Arc<dyn BrickSource>, VolumeGeometry) = if cfg.level == 0 {
            let v = VolumeBricks::new(self.volume, cfg.brick, "demo".into())?;
            (Arc::new(v), self.geo)
        } else {
            let level = StoreBricks::open_level(self.store, cfg.level)?;
            let geo = self.geo.coarser(cfg.level, level.layout().dims);
            (Arc::new(level), geo)
        };
        let mut s = RaycastSettings::for_spacing(self.geo.min_spacing());
        s.step = cfg.step * self.geo.min_spacing() * (1u32 << cfg.level) as f32;
        s.ert_threshold = cfg.ert;
        s.shading = Some(Phong::default());
        s.filter = cfg.filter;
        let frame = Frame {
            camera: self.camera,
            tf: self.tf,
            settings: s,
            width: self.size,
            height: self.size,
        };
        let opts = BrickOptions {
            gradient: cfg.gradient,
            tf_table: cfg.table,
            device_memory: cfg
                .budget
                .map(|f| (data_bytes as f64 * f64::from(f)) as u64),
            ..BrickOptions::default()
        };
        let mut r = BrickRenderer::new(device, src, geo, opts)?;
        let mut ms = Vec::new();
        let mut last = None;
        let mut uploaded = 0;
        for i in 0..=frames {
            let (img, st) = r.render(device, &frame)?;
            if i == 0 {
                uploaded = st.bytes_uploaded;
            }
            if i > 0 || frames == 0 {
                ms.push(st.frame_ms);
            }
            last = Some((img.image, st));
        }
        r.destroy(device)?;
        let (image, st) = last.context("no frame")?;
        ms.sort_by(f64::total_cmp);
        Ok(Rendered {
            image,
            ms: ms[ms.len() / 2],
            passes: st.passes,
            uploaded,
        })
    }
}

impl Bench<'_> {
    /// `--lod auto` at `bias`: frames until the view converges (the
    /// uploads they make), then `frames` timed converged frames.
    fn render_auto(&self, cfg: Config, bias: f32, frames: usize) -> Result<Rendered> {
        let device = self.device;
        let count = StoreBricks::open(self.store)?.manifest().levels.len() as u32;
        let levels = (0..=count)
            .map(|l| Ok(Arc::new(StoreBricks::open_level(self.store, l)?) as Arc<dyn BrickSource>))
            .collect::<Result<Vec<_>>>()?;
        let mut s = RaycastSettings::for_spacing(self.geo.min_spacing());
        s.step = cfg.step * self.geo.min_spacing();
        s.ert_threshold = cfg.ert;
        s.shading = Some(Phong::default());
        let frame = Frame {
            camera: self.camera,
            tf: self.tf,
            settings: s,
            width: self.size,
            height: self.size,
        };
        let opts = LodOptions {
            tf_table: cfg.table,
            bias,
            ..LodOptions::default()
        };
        let mut r = LodRenderer::new(device, levels, self.geo, opts)?;
        let mut uploaded = 0;
        for _ in 0..64 {
            let (_, st) = r.render(device, &frame)?;
            uploaded += st.lod_bytes_uploaded;
            if st.converged {
                break;
            }
        }
        let mut ms = Vec::new();
        let mut last = None;
        for _ in 0..frames.max(1) {
            let (img, st) = r.render(device, &frame)?;
            ms.push(st.frame_ms);
            last = Some(img.image);
        }
        r.destroy(device)?;
        ms.sort_by(f64::total_cmp);
        Ok(Rendered {
            image: last.context("no frame")?,
            ms: ms[ms.len() / 2],
            passes: 1,
            uploaded,
        })
    }
}

/// Measures the section; returns it and the device's name.
pub fn run(sizes: &Sizes) -> Result<(Section, String)> {
    let device = Device::new(&DeviceOptions::from_env())?;
    let (side, size) = if sizes.quick { (128, 96) } else { (256, 384) };
    let volume = procedural::demo(side);
    let geo = VolumeGeometry::centered(volume.dims, volume.spacing);
    let (lo, hi) = volume.value_range().unwrap_or((0.0, 255.0));
    let levels = flexblock_partition::store::auto_levels(volume.dims, DEFAULT.brick);
    let tf = TransferFunction::preset("default", lo, hi)?;
    let camera = Camera::orbit(
        Vec3::ZERO,
        1.3 * geo.diagonal(),
        30.0,
        20.0,
        Projection::Perspective { fovy_deg: 40.0 },
    );
    let store = tempfile::tempdir()?;
    let tmp = store.path().join("tmp");
    std::fs::create_dir(&tmp)?;
    let params = PrepParams::new(
        store.path().join("demo.store"),
        Segmentation::nonzero(volume.clone()),
        tmp,
    );
    prep(
        &mut flexblock_partition::OwnedSlices(volume.clone()),
        params,
        None,
        &mut |_| {},
    )?;
    let store_dir = store.path().join("demo.store");
    let bench = Bench {
        device: &device,
        volume: &volume,
        geo,
        tf: &tf,
        camera,
        size,
        store: &store_dir,
    };
    let reference_cfg = Config {
        step: 0.125,
        ert: 1.0,
        gradient: Gradient::Exact,
        table: None,
        ..DEFAULT
    };
    let reference = bench.render(reference_cfg, 0, 0)?.image;
    // What a frame with 16³ bricks uploads cold: the budget knob's 100%.
    let small = Config {
        brick: 16,
        ..DEFAULT
    };
    let pool = bench.render(small, 0, 0)?.uploaded;
    let mut points = Vec::new();
    let mut add = |knob: &str, value: String, cfg: Config| -> Result<()> {
        let Rendered {
            image: img,
            ms,
            passes,
            ..
        } = bench.render(cfg, sizes.frames, pool)?;
        let (rmse, _) = img.compare(&reference)?;
        points.push(Point {
            knob: knob.into(),
            value,
            time: ms,
            error: rmse,
            default: cfg == DEFAULT,
            pareto: false,
            extra: serde_json::json!({ "passes": passes }),
        });
        Ok(())
    };
    add("defaults", "all".into(), DEFAULT)?;
    for (knob, value, cfg) in configs(levels) {
        if cfg != DEFAULT {
            add(knob, value, cfg)?;
        }
    }
    let messages = device.validation_messages();
    if !messages.is_empty() {
        anyhow::bail!(
            "{} validation message(s): {}",
            messages.len(),
            messages.join("\n")
        );
    }
    let name = device.info().name.clone();
    device.wait_idle()?;
    Ok((
        Section {
            name: "raycast".into(),
            title: format!("Ray casting: error vs frame time ({size}², demo {side}³, shaded)"),
            time_desc: "frame ms (median)".into(),
            error_desc: "RMSE vs converged reference".into(),
            reference: "step ⅛ voxel, no early termination, exact filter, gradients and transfer function".into(),
            meaning: "Each knob alone off the defaults: points left of the defaults are faster, \
                      points below more accurate; the front is what no other setting beats on both. \
                      A budget below the data makes more passes: the same image, more time."
                .into(),
            points,
        },
        name,
    ))
}
