//! Helpers for the cross-crate integration tests in `tests/tests/`: one
//! shared GPU per test process (validation layer required), rendering the
//! same frame on the GPU and with the CPU reference, and image comparison
//! that prints its figures and writes `actual`, `expected` and `difference`
//! images on failure.

use flexblock_engine::{
    BrickOptions, BrickRenderer, Device, DeviceOptions, Frame, FrameStats, GpuVolume, Renderer,
};
use flexblock_partition::{BrickSource, Volume};
use flexblock_raytrace::integrator::Reference;
use flexblock_raytrace::{Image, VolumeGeometry};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

/// The process's GPU and renderer.
#[derive(Debug)]
pub struct Gpu {
    pub device: Device,
    pub renderer: Renderer,
}

/// Locks the shared GPU (created on first use). Tests hold the lock for
/// their whole GPU work, so validation messages belong to the holder.
pub fn gpu() -> MutexGuard<'static, Gpu> {
    static GPU: OnceLock<Mutex<Gpu>> = OnceLock::new();
    let m = GPU.get_or_init(|| {
        let device = Device::new(&DeviceOptions::for_tests())
            .expect("create the Vulkan device (run scripts/setup.sh)");
        let renderer = Renderer::new(&device).expect("create the renderer");
        Mutex::new(Gpu { device, renderer })
    });
    // A failed test poisons the lock; the GPU itself is still fine.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Gpu {
    /// Renders `frame` of `volume` on the GPU and with the CPU reference.
    pub fn render_both(
        &mut self,
        volume: &Volume,
        geometry: VolumeGeometry,
        frame: &Frame<'_>,
    ) -> (Image, Image, u64, u64) {
        let gv = GpuVolume::upload(&self.device, volume, geometry).expect("upload volume");
        let gpu = self
            .renderer
            .render(&self.device, &gv, frame)
            .expect("GPU render");
        gv.release(&self.device);
        let cpu = Reference::new(volume, geometry)
            .expect("reference")
            .render(
                &frame.camera,
                frame.tf,
                &frame.settings,
                frame.width,
                frame.height,
            )
            .expect("CPU render");
        self.assert_no_validation_messages();
        (gpu.image, cpu.image, gpu.samples, cpu.samples)
    }

    /// Renders `frame` of `volume` with the single-texture pass (the oracle
    /// of the bricked path): image and samples.
    pub fn render_single(
        &mut self,
        volume: &Volume,
        geometry: VolumeGeometry,
        frame: &Frame<'_>,
    ) -> (Image, u64) {
        let gv = GpuVolume::upload(&self.device, volume, geometry).expect("upload volume");
        let out = self
            .renderer
            .render(&self.device, &gv, frame)
            .expect("GPU render");
        gv.release(&self.device);
        self.assert_no_validation_messages();
        (out.image, out.samples)
    }

    /// Renders `frames` of `source` with a fresh [`BrickRenderer`] (one
    /// renderer for all, so residency carries over): images and figures.
    pub fn render_bricked(
        &mut self,
        source: Arc<dyn BrickSource>,
        geometry: VolumeGeometry,
        frames: &[Frame<'_>],
        options: BrickOptions,
    ) -> Vec<(Image, FrameStats)> {
        let mut r =
            BrickRenderer::new(&self.device, source, geometry, options).expect("brick renderer");
        let out = frames
            .iter()
            .map(|f| {
                let (img, stats) = r.render(&self.device, f).expect("bricked render");
                (img.image, stats)
            })
            .collect();
        r.destroy(&self.device).expect("destroy");
        self.assert_no_validation_messages();
        out
    }

    /// Fails with the messages if the validation layer reported anything.
    pub fn assert_no_validation_messages(&self) {
        let msgs = self.device.take_validation_messages();
        assert!(
            msgs.is_empty(),
            "{} validation message(s):\n{}",
            msgs.len(),
            msgs.join("\n")
        );
    }
}

/// Compares `actual` with `expected`: prints RMSE and max absolute error
/// over all channels, fails (after writing the three images) when either
/// exceeds its bound, and fails on any NaN.
pub fn assert_images_close(
    name: &str,
    actual: &Image,
    expected: &Image,
    max_rmse: f64,
    max_abs: f64,
) -> (f64, f64) {
    assert!(!actual.has_nan(), "{name}: GPU image has NaN pixels");
    assert!(!expected.has_nan(), "{name}: CPU image has NaN pixels");
    let (rmse, max) = actual.compare(expected).expect("same size");
    println!("{name}: RMSE {rmse:.3e}  max abs {max:.3e}  (bounds {max_rmse:.0e}, {max_abs:.0e})");
    if rmse >= max_rmse || max >= max_abs {
        let dir = failure_dir();
        let _ = std::fs::create_dir_all(&dir);
        for (suffix, img) in [
            ("actual", actual),
            ("expected", expected),
            ("difference", &actual.difference(expected)),
        ] {
            let _ = img.save(&dir.join(format!("{name}-{suffix}.exr")), [0.0; 3]);
        }
        panic!(
            "{name}: images differ: RMSE {rmse:.3e} (bound {max_rmse:.0e}), max abs {max:.3e} (bound {max_abs:.0e}); images in {}",
            dir.display()
        );
    }
    (rmse, max)
}

/// Test volumes shared by the GPU test binaries.
pub mod volumes {
    use flexblock_partition::{procedural, Volume, VoxelData};

    /// The 32³ demo volume as u16 (×250) and as i16 (×250 − 32768): the
    /// same shapes in wider data units.
    pub fn u16_and_i16_demo() -> (Volume, Volume) {
        let base = procedural::demo(32);
        let VoxelData::U8(b) = &base.data else {
            panic!("u8 demo")
        };
        let u16v = Volume::new(
            base.dims,
            base.spacing,
            VoxelData::U16(b.iter().map(|&x| u16::from(x) * 250).collect()),
        )
        .expect("u16");
        let i16v = Volume::new(
            base.dims,
            base.spacing,
            VoxelData::I16(
                b.iter()
                    .map(|&x| (i32::from(x) * 250 - 32768) as i16)
                    .collect(),
            ),
        )
        .expect("i16");
        (u16v, i16v)
    }

    /// A 32³ f32 ball (12 − distance) with NaN, +Inf and −Inf voxels
    /// sprinkled through it: missing data.
    pub fn f32_ball_with_missing_data() -> Volume {
        let mut v = procedural::from_fn_f32([32; 3], [1.0; 3], |x, y, z| {
            let d = ((x - 15.5).powi(2) + (y - 15.5).powi(2) + (z - 15.5).powi(2)).sqrt();
            (12.0 - d).max(0.0)
        });
        if let VoxelData::F32(d) = &mut v.data {
            for i in (0..d.len()).step_by(97) {
                d[i] = f32::NAN;
            }
            for i in (5..d.len()).step_by(131) {
                d[i] = f32::INFINITY;
            }
            for i in (11..d.len()).step_by(173) {
                d[i] = f32::NEG_INFINITY;
            }
        }
        v
    }
}

/// Where failing comparisons leave their images.
pub fn failure_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/test-failures")
}
