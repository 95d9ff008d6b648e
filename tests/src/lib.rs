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

/// Bytes of device memory that hold `slots` bricks of `source` on
/// `device`, with room for precomputed gradients (RGBA16F per texel) when
/// `gradients`: the budget the GPU tests force multipass frames with.
pub fn slot_budget(
    device: &flexblock_engine::Device,
    source: &dyn BrickSource,
    slots: u32,
    gradients: bool,
) -> u64 {
    let l = source.layout();
    let format = flexblock_engine::conv::brick_format(l.voxel);
    let voxels = flexblock_engine::BrickPool::budget_for(device, l, format, slots).expect("budget");
    match gradients {
        true => voxels * (format.bytes + 8) as u64 / format.bytes as u64,
        false => voxels,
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

/// The pyramid's brute force (each level the mean of its 2×2×2 children
/// of the level below that exist and are finite, NaN when none is,
/// rounded half to even), written apart from the store's downsampler, and
/// random stores to check it on.
pub mod pyramid {
    use flexblock_partition::store::{Store, StoreWriter};
    use flexblock_partition::{BrickBuilder, SlabBuilder, VoxelData, VoxelType};

    fn xorshift(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    /// Random little-endian voxel bytes of `t` (f32: some NaN and ±∞).
    pub fn random_voxels(t: VoxelType, n: usize, seed: u64) -> Vec<u8> {
        let mut s = seed | 1;
        let mut out = Vec::with_capacity(n * t.bytes());
        for _ in 0..n {
            let r = xorshift(&mut s);
            match t {
                VoxelType::U8 => out.push(r as u8),
                VoxelType::U16 => out.extend_from_slice(&(r as u16).to_le_bytes()),
                VoxelType::I16 => out.extend_from_slice(&(r as i16).to_le_bytes()),
                VoxelType::F32 => {
                    let v = match r % 23 {
                        0 => f32::NAN,
                        1 => f32::INFINITY,
                        2 => f32::NEG_INFINITY,
                        _ => (r >> 20) as f32 / 4096.0 - 300.0,
                    };
                    out.extend_from_slice(&v.to_le_bytes());
                }
                VoxelType::Rgb8 => out.extend_from_slice(&r.to_le_bytes()[..3]),
                VoxelType::Rgba8 => out.extend_from_slice(&r.to_le_bytes()[..4]),
            }
        }
        out
    }

    /// Channel `c` of voxel bytes `b` of `t`, as f64 (`None`: not finite).
    fn channel(t: VoxelType, b: &[u8], c: usize) -> Option<f64> {
        let v = match t {
            VoxelType::U8 | VoxelType::Rgb8 | VoxelType::Rgba8 => f64::from(b[c]),
            VoxelType::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            VoxelType::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            VoxelType::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        };
        v.is_finite().then_some(v)
    }

    /// One level of the brute force: `dims` voxels of `t` halved.
    pub fn halve(t: VoxelType, dims: [u32; 3], v: &[u8]) -> ([u32; 3], Vec<u8>) {
        let h = dims.map(|d| d.div_ceil(2));
        let (bpv, ch) = (t.bytes(), t.channels());
        let mut out = vec![0u8; (h[0] * h[1] * h[2]) as usize * bpv];
        for z in 0..h[2] {
            for y in 0..h[1] {
                for x in 0..h[0] {
                    let o = ((z * h[1] + y) * h[0] + x) as usize * bpv;
                    for c in 0..ch {
                        let (mut sum, mut n) = (0.0f64, 0u32);
                        for dz in 0..2 {
                            for dy in 0..2 {
                                for dx in 0..2 {
                                    let p = [2 * x + dx, 2 * y + dy, 2 * z + dz];
                                    if (0..3).any(|a| p[a] >= dims[a]) {
                                        continue;
                                    }
                                    let i =
                                        ((p[2] * dims[1] + p[1]) * dims[0] + p[0]) as usize * bpv;
                                    if let Some(f) = channel(t, &v[i..i + bpv], c) {
                                        sum += f;
                                        n += 1;
                                    }
                                }
                            }
                        }
                        let mean = if n == 0 { f64::NAN } else { sum / f64::from(n) };
                        let r = mean.round_ties_even();
                        let cb = bpv / ch;
                        let dst = &mut out[o + c * cb..o + (c + 1) * cb];
                        match t {
                            VoxelType::U8 | VoxelType::Rgb8 | VoxelType::Rgba8 => dst[0] = r as u8,
                            VoxelType::U16 => dst.copy_from_slice(&(r as u16).to_le_bytes()),
                            VoxelType::I16 => dst.copy_from_slice(&(r as i16).to_le_bytes()),
                            VoxelType::F32 => dst.copy_from_slice(&(mean as f32).to_le_bytes()),
                        }
                    }
                }
            }
        }
        (h, out)
    }

    /// Writes a store of random `t` voxels of `dims` (mask: every third
    /// voxel off when `masked`; `levels`: the writer's default when
    /// `None`), as prep does; returns its level-0 voxel bytes as the store
    /// serves them (0 outside the mask).
    pub fn store_of(
        dir: &std::path::Path,
        t: VoxelType,
        dims: [u32; 3],
        masked: bool,
        seed: u64,
        levels: Option<u32>,
    ) -> Vec<u8> {
        let n = (dims[0] * dims[1] * dims[2]) as usize;
        let bytes = random_voxels(t, n, seed);
        let mask: Vec<bool> = (0..n)
            .map(|i| !masked || (i * 7 + i / 5) % 3 != 0)
            .collect();
        write_store(dir, t, dims, &bytes, &mask, levels)
    }

    /// Writes `bytes` (voxels of `t`, `dims`) with `mask` as a store of 8³
    /// bricks through the streaming builders, as prep does; returns its
    /// level-0 voxel bytes as the store serves them (0 outside the mask).
    pub fn write_store(
        dir: &std::path::Path,
        t: VoxelType,
        dims: [u32; 3],
        bytes: &[u8],
        mask: &[bool],
        levels: Option<u32>,
    ) -> Vec<u8> {
        let [nx, ny, nz] = dims;
        let area = (nx * ny) as usize;
        let mut w = StoreWriter::create(dir, dims, t, [1.0; 3], "test".into(), "mask".into(), 8)
            .expect("create");
        if let Some(l) = levels {
            w.set_levels(l).expect("levels");
        }
        let mut slabs = SlabBuilder::new(nx, ny, 2, 6);
        let mut bricks = BrickBuilder::new(nx, ny, 8);
        let bpv = t.bytes();
        for z in 0..nz as usize {
            let s = &bytes[z * area * bpv..(z + 1) * area * bpv];
            let mut values = VoxelData::with_capacity(t, area);
            values.reuse_as(t, area).copy_from_slice(s);
            let m = &mask[z * area..(z + 1) * area];
            w.add_slice(z as u32, &values, m).expect("slice");
            slabs.push(z as u32, m);
            bricks.push(z as u32, m);
        }
        let (slabs, blocks) = slabs.finish_with_blocks();
        w.set_blocks(blocks);
        w.finish(&slabs, bricks.finish()).expect("finish");
        let store = Store::open(dir).expect("open");
        (0..nz)
            .flat_map(|z| store.read_slice_bytes(z).expect("slice"))
            .collect()
    }
}

/// The CPU reference of level-of-detail ray casting (`--lod auto`),
/// written apart from the engine's band arithmetic: the wanted level of a
/// sample comes from the pixel footprint at its distance (`2·tan(fov/2)/h`
/// per unit of distance, or the orthographic pixel), a level's first
/// sample is found by search over the footprint function itself, and each
/// sample is classified by the CPU integrator of its level's brute-force
/// volume ([`pyramid::halve`]).
pub mod lod_reference {
    use flexblock_partition::Volume;
    use flexblock_raytrace::integrator::Reference;
    use flexblock_raytrace::{
        Camera, Image, Projection, RaycastSettings, TransferFunction, VolumeGeometry,
    };
    use glam::Vec3;
    use std::collections::BTreeSet;

    /// The levels, each with its CPU integrator.
    #[allow(missing_debug_implementations, reason = "holds the CPU integrators")]
    pub struct Levels {
        refs: Vec<Reference>,
        dims: Vec<[u32; 3]>,
        tile: u32,
        /// Level 0's smallest voxel spacing (the footprint's unit).
        voxel: f32,
    }

    /// What one view renders: the image, and every (level, tile index)
    /// whose samples a ray takes at its wanted level.
    #[derive(Debug)]
    pub struct View {
        pub image: Image,
        pub wanted: BTreeSet<(usize, usize)>,
        /// Samples per wanted level.
        pub per_level: Vec<u64>,
    }

    impl Levels {
        /// `volumes[l]` is level `l` (level 0 placed by `base`); voxel i of
        /// level l sits at (i + ½)·2^l − ½ level-0 voxels; tiles of `tile`.
        pub fn new(volumes: &[Volume], base: VolumeGeometry, tile: u32) -> Self {
            let refs = volumes
                .iter()
                .enumerate()
                .map(|(l, v)| {
                    let f = (1u32 << l) as f32;
                    let geo = VolumeGeometry {
                        dims: v.dims,
                        spacing: base.spacing * f,
                        origin: base.origin + base.spacing * (0.5 * f - 0.5),
                    };
                    Reference::new(v, geo).expect("reference")
                })
                .collect();
            Self {
                refs,
                dims: volumes.iter().map(|v| v.dims).collect(),
                tile,
                voxel: base.spacing.min_element(),
            }
        }

        /// Level of a sample `t` along a ray of `camera` for images `h`
        /// pixels high: ⌊log2(footprint / voxel) + bias⌋ within the levels.
        fn wanted(&self, camera: &Camera, h: u32, bias: f32, t: f32) -> usize {
            let pixel = match camera.projection {
                Projection::Perspective { fovy_deg } => {
                    2.0 * (fovy_deg.to_radians() / 2.0).tan() / h as f32 * t
                }
                Projection::Orthographic { height } => height / h as f32,
            };
            let l = ((pixel / self.voxel).log2() + bias).floor();
            if l.is_nan() || l < 0.0 {
                0
            } else {
                (l as usize).min(self.refs.len() - 1)
            }
        }

        /// Where level `l` starts along every ray: the first multiple of
        /// its step whose footprint wants it (0 for the finest level).
        fn starts(&self, camera: &Camera, h: u32, bias: f32, step: f32) -> Vec<f32> {
            let n = self.refs.len();
            let mut starts = vec![0.0f32; n + 1];
            starts[n] = f32::INFINITY;
            let finest = self.wanted(camera, h, bias, 0.0);
            for (l, s) in starts.iter_mut().enumerate().take(n).skip(1) {
                if l <= finest {
                    continue;
                }
                let d = step * (1u32 << l) as f32;
                // The wanted level grows with t: search the first j.
                let (mut lo, mut hi) = (0u64, 1u64 << 31);
                if self.wanted(camera, h, bias, hi as f32 * d) < l {
                    *s = f32::INFINITY;
                    continue;
                }
                while lo < hi {
                    let mid = (lo + hi) / 2;
                    if self.wanted(camera, h, bias, mid as f32 * d) >= l {
                        hi = mid;
                    } else {
                        lo = mid + 1;
                    }
                }
                *s = lo as f32 * d;
            }
            for l in 1..n {
                assert!(
                    starts[l + 1] >= starts[l],
                    "levels start in order: {starts:?}"
                );
            }
            starts
        }

        /// Renders the view; with `data`, samples wanting a finer level
        /// read that level's data instead (positions and opacity stay the
        /// wanted level's): what the pinned levels alone show.
        pub fn render(
            &self,
            camera: &Camera,
            tf: &TransferFunction,
            s: &RaycastSettings,
            (w, h): (u32, u32),
            bias: f32,
            data: Option<usize>,
        ) -> View {
            let starts = self.starts(camera, h, bias, s.step);
            let gen = camera.rays(w, h).expect("rays");
            let mut image = Image::new(w, h);
            let mut wanted = BTreeSet::new();
            let mut per_level = vec![0u64; self.refs.len()];
            let bounds = self.refs[0].geometry().bounds();
            for y in 0..h {
                for x in 0..w {
                    let ray = gen.ray(x, y);
                    let mut acc = [0.0f32; 4];
                    if let Some((t0, t1)) = bounds.clip(&ray) {
                        let t0 = t0.max(0.0);
                        for l in 0..self.refs.len() {
                            let d = s.step * (1u32 << l) as f32;
                            let (a, b) = (starts[l].max(t0), starts[l + 1].min(t1));
                            let mut j = (a / d).ceil();
                            let exponent = d / s.step_ref;
                            let src = &self.refs[data.map_or(l, |d| d.max(l))];
                            loop {
                                let t = j * d;
                                if t >= b || t >= t1 {
                                    break;
                                }
                                j += 1.0;
                                per_level[l] += 1;
                                let p = ray.origin + t * ray.dir;
                                wanted.insert((l, self.tile_at(l, p)));
                                let Some(c) = src.classify(p, ray.dir, tf, s, exponent) else {
                                    continue;
                                };
                                if c.alpha <= 0.0 {
                                    continue;
                                }
                                let wgt = (1.0 - acc[3]) * c.alpha;
                                for (a, c) in acc.iter_mut().zip(c.rgb) {
                                    *a += wgt * c;
                                }
                                acc[3] += wgt;
                            }
                        }
                    }
                    image.pixels[(y * w + x) as usize] = acc;
                }
            }
            View {
                image,
                wanted,
                per_level,
            }
        }

        /// The tile of level `l` owning world point `p` (tile g owns voxel
        /// coordinates u with u + ½ in [g·P, (g + 1)·P)).
        fn tile_at(&self, l: usize, p: Vec3) -> usize {
            let g = self.refs[l].geometry();
            let d = self.dims[l];
            let t: [u32; 3] = std::array::from_fn(|a| {
                let u = (p[a] - g.origin[a]) / g.spacing[a];
                let n = d[a].div_ceil(self.tile);
                (((u + 0.5) / self.tile as f32).floor().max(0.0) as u32).min(n - 1)
            });
            let n: [u32; 3] = std::array::from_fn(|a| d[a].div_ceil(self.tile));
            ((t[2] * n[1] + t[1]) * n[0] + t[0]) as usize
        }
    }
}
