//! Sort-last compositing on the GPU (docs/algorithms.md §13): node images, each
//! covering a screen rectangle, are combined front to back with
//! `F(i1, i2) = (C1 + (1 − α1)·C2, α1 + (1 − α1)·α2)` — associative, not
//! commutative — by compute steps that touch rectangles only.
//!
//! *Chain* folds the images into one frame-sized accumulator in order (the
//! original's method: `n` steps, each over one image's rectangle). *Tree*
//! combines neighbours pairwise, `⌈log2 n⌉` levels, each step over the
//! union of its two rectangles (the steps of one level are independent:
//! its critical path is its slowest step). One submission records every
//! step with a barrier between dependent ones; the frame waits once.

use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{color_layers, Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::pipeline::ComputePipeline;
use crate::profiler::Profiler;
use crate::raycast::write_mapped;
use crate::sync;
use crate::Wait;
use ash::vk;
use flexblock_raytrace::Image;
use flexblock_shaders::COMPOSITE_SPV;

const BINDINGS: [vk::DescriptorType; 4] = [
    vk::DescriptorType::STORAGE_BUFFER,
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_IMAGE,
    vk::DescriptorType::STORAGE_IMAGE,
];
/// Bytes per step's parameters (a multiple of every storage-buffer offset
/// alignment Vulkan allows).
const STEP_BYTES: u64 = 256;
const GROUP: u32 = 8;
const MAX_STEPS: u32 = 1024;

/// How node images are combined.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CompositeMethod {
    /// Fold front to back into one accumulator.
    #[default]
    Chain,
    /// Pairwise in order, `⌈log2 n⌉` levels.
    Tree,
}

/// One image to composite: premultiplied RGBA over frame pixels `rect`
/// (`[x0, y0, x1, y1)`, the image's origin at `(x0, y0)`).
#[derive(Debug)]
pub struct Layer {
    pub image: GpuImage,
    pub rect: [u32; 4],
}

impl Layer {
    /// Releases `layers` after everything submitted so far (a frame that
    /// failed before compositing them).
    pub fn release_all(device: &Device, layers: Vec<Layer>) {
        let last = device.last_submission();
        for l in layers {
            device.release_image_after(l.image, last);
        }
    }
}

/// A node frame's GPU times from its nodes' (`node_gpu`, ms) and the
/// compositing's: serial (measured, one device: all of them) and parallel
/// (computed: the slowest node plus the compositing's critical path).
pub fn node_frame_gpu_ms(node_gpu: &[f64], composite: &CompositeStats) -> (f64, f64) {
    let serial = node_gpu.iter().sum::<f64>() + composite.gpu_ms.unwrap_or(0.0);
    let parallel =
        node_gpu.iter().copied().fold(0.0, f64::max) + composite.critical_ms.unwrap_or(0.0);
    (serial, parallel)
}

/// A layer read back to the host: its rectangle and its pixels, row by
/// row.
pub type HostLayer = ([u32; 4], Vec<[f32; 4]>);

/// What one composite cost.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CompositeStats {
    /// Compute steps recorded (0 for no image, as for one image by tree).
    pub steps: usize,
    /// Pixels the steps covered.
    pub pixels: u64,
    /// GPU time of all steps, summed (timestamps), ms.
    pub gpu_ms: Option<f64>,
    /// GPU time along the critical path (computed from the step times:
    /// chain, their sum; tree, the sum over levels of the slowest step).
    pub critical_ms: Option<f64>,
}

/// The compositing pipelines and timer.
#[derive(Debug)]
pub struct Compositor {
    chain: ComputePipeline,
    pair: ComputePipeline,
    profiler: Option<Profiler>,
}

/// One recorded step: parameters and images.
struct Step {
    area: [u32; 4],
    front: (vk::ImageView, [u32; 4]),
    back: (vk::ImageView, [u32; 4]),
    dst: (vk::ImageView, [u32; 4]),
    in_place: bool,
    level: usize,
}

impl Compositor {
    /// Builds both pipelines.
    pub fn new(device: &Device) -> Result<Self> {
        Ok(Self {
            chain: ComputePipeline::new(device, "composite-chain", COMPOSITE_SPV, &BINDINGS, &[1])?,
            pair: ComputePipeline::new(device, "composite-pair", COMPOSITE_SPV, &BINDINGS, &[0])?,
            profiler: Profiler::new(device, MAX_STEPS)?,
        })
    }

    /// Composites `layers` (front to back, written by earlier submissions
    /// that made them readable to compute) into a `width × height` image
    /// read back to the host. The layers are released after the work.
    pub fn composite(
        &mut self,
        device: &Device,
        layers: Vec<Layer>,
        (width, height): (u32, u32),
        method: CompositeMethod,
    ) -> Result<(Image, CompositeStats)> {
        let mut stats = CompositeStats::default();
        let Planned {
            steps,
            made,
            result: (result_raw, result_rect),
        } = plan(device, &layers, (width, height), method)?;
        stats.steps = steps.len();
        stats.pixels = steps.iter().map(|s| area(s.area)).sum();
        let (rw, rh) = (
            result_rect[2] - result_rect[0],
            result_rect[3] - result_rect[1],
        );
        let readback = device.create_buffer(
            "composite readback",
            BufferDesc::readback(u64::from(rw.max(1)) * u64::from(rh.max(1)) * 16),
        )?;
        let mut params = device.create_buffer(
            "composite steps",
            BufferDesc::host_to_gpu(
                STEP_BYTES * steps.len().max(1) as u64,
                vk::BufferUsageFlags::STORAGE_BUFFER,
            ),
        )?;
        let mut bytes = vec![0u8; STEP_BYTES as usize * steps.len()];
        for (i, s) in steps.iter().enumerate() {
            let words: [[u32; 4]; 4] = [s.area, s.front.1, s.back.1, s.dst.1];
            let at = i * STEP_BYTES as usize;
            bytes[at..at + 64].copy_from_slice(bytemuck::cast_slice(&words));
        }
        let recorded = (|| -> Result<vk::DescriptorPool> {
            if !bytes.is_empty() {
                write_mapped(&mut params, &bytes)?;
            }
            let (dpool, sets) = self.sets(device, &params, &steps)?;
            let chain_acc = (method == CompositeMethod::Chain).then_some(result_raw);
            let profiler = &mut self.profiler;
            let (chain, pair) = (&self.chain, &self.pair);
            let sub = device.submit("composite", |cmd| {
                if let Some(p) = profiler.as_mut() {
                    p.reset(device, cmd);
                }
                prepare_images(device, cmd, chain_acc, &made);
                let mut prev_level = usize::MAX;
                for (s, &set) in steps.iter().zip(&sets) {
                    if s.level != prev_level && prev_level != usize::MAX {
                        // This step reads what the previous level (chain:
                        // step) wrote.
                        sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
                    }
                    prev_level = s.level;
                    let pipeline = if s.in_place { chain } else { pair };
                    let name = format!("composite level {}", s.level);
                    let (w, h) = (s.area[2] - s.area[0], s.area[3] - s.area[1]);
                    Profiler::scoped(profiler, device, cmd, &name, || {
                        pipeline.dispatch(
                            device,
                            cmd,
                            set,
                            [w.div_ceil(GROUP), h.div_ceil(GROUP), 1],
                        );
                    });
                }
                copy_result(device, cmd, result_raw, readback.raw, (rw, rh));
                Ok(())
            })?;
            device.wait(sub, Wait::Readback)?;
            Ok(dpool)
        })();
        let last = device.last_submission();
        for l in layers {
            device.release_image_after(l.image, last);
        }
        for i in made {
            device.release_image_after(i, last);
        }
        device.release_buffer_after(params, last);
        let dpool = match recorded {
            Ok(p) => p,
            Err(e) => {
                device.release_buffer_after(readback, last);
                return Err(e);
            }
        };
        device.release_descriptor_pool_after(dpool, last);
        let image = into_frame(&readback, result_rect, (width, height));
        device.release_buffer_after(readback, last);
        let image = image?;
        if let Some(p) = &self.profiler {
            let times = p.read(device)?;
            stats.gpu_ms = Some(times.iter().map(|t| t.ms).sum());
            let mut per_level: Vec<f64> = Vec::new();
            for (s, t) in steps.iter().zip(&times) {
                if per_level.len() <= s.level {
                    per_level.resize(s.level + 1, 0.0);
                }
                per_level[s.level] = per_level[s.level].max(t.ms);
            }
            stats.critical_ms = Some(per_level.iter().sum());
        }
        Ok((image, stats))
    }

    /// Reads `layers` (written by earlier submissions that made them
    /// readable to compute) back to the host in one submission: each one's
    /// rectangle and its pixels, row by row. The layers are released after
    /// the work. For node images that leave this device (an MPI rank's).
    pub fn read_back(&mut self, device: &Device, layers: Vec<Layer>) -> Result<Vec<HostLayer>> {
        let sizes: Vec<u64> = layers.iter().map(|l| area(l.rect) * 16).collect();
        let total: u64 = sizes.iter().sum();
        let readback =
            device.create_buffer("node image readback", BufferDesc::readback(total.max(16)))?;
        let sub = device.submit("node image readback", |cmd| {
            let mut at = 0u64;
            for (l, &size) in layers.iter().zip(&sizes) {
                if size == 0 {
                    continue;
                }
                sync::general_image(
                    device,
                    cmd,
                    l.image.raw,
                    sync::COMPUTE_RW,
                    sync::TRANSFER_READ,
                );
                let copy = vk::BufferImageCopy::default()
                    .buffer_offset(at)
                    .image_subresource(color_layers())
                    .image_extent(vk::Extent3D {
                        width: l.rect[2] - l.rect[0],
                        height: l.rect[3] - l.rect[1],
                        depth: 1,
                    });
                // SAFETY: recording; the buffer holds every image at its offset.
                unsafe {
                    device.raw.cmd_copy_image_to_buffer(
                        cmd,
                        l.image.raw,
                        vk::ImageLayout::GENERAL,
                        readback.raw,
                        &[copy],
                    )
                };
                device.count_image_readback(size);
                at += size;
            }
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
            Ok(())
        });
        let waited = sub.and_then(|s| device.wait(s, Wait::Readback));
        let last = device.last_submission();
        let rects: Vec<[u32; 4]> = layers.iter().map(|l| l.rect).collect();
        for l in layers {
            device.release_image_after(l.image, last);
        }
        let out = waited.and_then(|()| {
            let src = readback
                .allocation
                .mapped_slice()
                .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
            let mut at = 0usize;
            Ok(rects
                .iter()
                .zip(&sizes)
                .map(|(&r, &size)| {
                    let px: &[[f32; 4]] = bytemuck::cast_slice(&src[at..at + size as usize]);
                    at += size as usize;
                    (r, px.to_vec())
                })
                .collect())
        });
        device.release_buffer_after(readback, last);
        out
    }

    /// One descriptor set per step.
    fn sets(
        &self,
        device: &Device,
        params: &Buffer,
        steps: &[Step],
    ) -> Result<(vk::DescriptorPool, Vec<vk::DescriptorSet>)> {
        let n = steps.len().max(1) as u32;
        let sizes = [
            vk::DescriptorPoolSize::default()
                .ty(vk::DescriptorType::STORAGE_BUFFER)
                .descriptor_count(n),
            vk::DescriptorPoolSize::default()
                .ty(vk::DescriptorType::STORAGE_IMAGE)
                .descriptor_count(3 * n),
        ];
        let layouts: Vec<_> = steps
            .iter()
            .map(|s| {
                if s.in_place {
                    self.chain.set_layout
                } else {
                    self.pair.set_layout
                }
            })
            .collect();
        let (pool, sets) = crate::pipeline::pool_with_sets(device, &sizes, &layouts)?;
        for (i, (s, &set)) in steps.iter().zip(&sets).enumerate() {
            let buf = [vk::DescriptorBufferInfo::default()
                .buffer(params.raw)
                .offset(i as u64 * STEP_BYTES)
                .range(64)];
            let img = |v: vk::ImageView| {
                [vk::DescriptorImageInfo::default()
                    .image_view(v)
                    .image_layout(vk::ImageLayout::GENERAL)]
            };
            let (f, b, d) = (img(s.front.0), img(s.back.0), img(s.dst.0));
            let w = |binding: u32| {
                vk::WriteDescriptorSet::default()
                    .dst_set(set)
                    .dst_binding(binding)
                    .descriptor_type(BINDINGS[binding as usize])
            };
            let writes = [
                w(0).buffer_info(&buf),
                w(1).image_info(&f),
                w(2).image_info(&b),
                w(3).image_info(&d),
            ];
            // SAFETY: live resources; the sets are new.
            unsafe { device.raw.update_descriptor_sets(&writes, &[]) };
        }
        Ok((pool, sets))
    }

    /// Destroys the pipelines; the caller guarantees no pending work.
    pub fn destroy(self, device: &Device) {
        self.chain.destroy(device);
        self.pair.destroy(device);
        if let Some(p) = self.profiler {
            p.destroy(device);
        }
    }
}

fn area(r: [u32; 4]) -> u64 {
    u64::from(r[2].saturating_sub(r[0])) * u64::from(r[3].saturating_sub(r[1]))
}

/// Union of two non-empty rectangles.
fn union(a: [u32; 4], b: [u32; 4]) -> [u32; 4] {
    [
        a[0].min(b[0]),
        a[1].min(b[1]),
        a[2].max(b[2]),
        a[3].max(b[3]),
    ]
}

/// A composite's steps, the images it makes, and the image holding the
/// result with its rectangle.
struct Planned {
    steps: Vec<Step>,
    made: Vec<GpuImage>,
    result: (vk::Image, [u32; 4]),
}

/// The steps compositing `layers` (front to back) into a `width × height`
/// frame by `method`: one in-place step per layer into an accumulator
/// (chain), or pairs level by level into images of their union (tree).
fn plan(
    device: &Device,
    layers: &[Layer],
    (width, height): (u32, u32),
    method: CompositeMethod,
) -> Result<Planned> {
    let mut made: Vec<GpuImage> = Vec::new();
    let mut steps: Vec<Step> = Vec::new();
    let full = [0, 0, width, height];
    // The image holding the result and its rectangle.
    let (result_raw, result_rect);
    match method {
        CompositeMethod::Chain => {
            let acc = device.create_image(
                "composite accumulator",
                ImageDesc::storage_rgba32f(width, height),
            )?;
            for l in layers {
                steps.push(Step {
                    area: l.rect,
                    front: (acc.view, full),
                    back: (l.image.view, l.rect),
                    dst: (acc.view, full),
                    in_place: true,
                    level: steps.len(),
                });
            }
            (result_raw, result_rect) = (acc.raw, full);
            made.push(acc);
        }
        CompositeMethod::Tree => {
            let mut level: Vec<(vk::ImageView, vk::Image, [u32; 4])> = layers
                .iter()
                .map(|l| (l.image.view, l.image.raw, l.rect))
                .collect();
            let mut depth = 0;
            while level.len() > 1 {
                let mut next = Vec::with_capacity(level.len().div_ceil(2));
                for pair in level.chunks(2) {
                    let [a, b] = pair else {
                        next.push(pair[0]);
                        continue;
                    };
                    let rect = union(a.2, b.2);
                    let out = device.create_image(
                        "composite level image",
                        ImageDesc::storage_rgba32f(rect[2] - rect[0], rect[3] - rect[1]),
                    )?;
                    steps.push(Step {
                        area: rect,
                        front: (a.0, a.2),
                        back: (b.0, b.2),
                        dst: (out.view, rect),
                        in_place: false,
                        level: depth,
                    });
                    next.push((out.view, out.raw, rect));
                    made.push(out);
                }
                level = next;
                depth += 1;
            }
            match level.first() {
                Some(&(_, r, rect)) => (result_raw, result_rect) = (r, rect),
                None => {
                    // Nothing on screen: a transparent frame.
                    let acc = device.create_image(
                        "composite accumulator",
                        ImageDesc::storage_rgba32f(width, height),
                    )?;
                    (result_raw, result_rect) = (acc.raw, full);
                    made.push(acc);
                }
            }
        }
    }
    Ok(Planned {
        steps,
        made,
        result: (result_raw, result_rect),
    })
}

/// The result's rectangle `rect` (read back into `readback`) placed in a
/// transparent `width × height` image.
fn into_frame(readback: &Buffer, rect: [u32; 4], (width, height): (u32, u32)) -> Result<Image> {
    let (rw, rh) = (rect[2] - rect[0], rect[3] - rect[1]);
    let mut image = Image::new(width, height);
    let src = readback
        .allocation
        .mapped_slice()
        .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
    let px: &[[f32; 4]] = bytemuck::cast_slice(&src[..rw as usize * rh as usize * 16]);
    for y in 0..rh as usize {
        let row = &px[y * rw as usize..(y + 1) * rw as usize];
        let at = (rect[1] as usize + y) * width as usize + rect[0] as usize;
        image.pixels[at..at + rw as usize].copy_from_slice(row);
    }
    Ok(image)
}

/// Lays out the images a composite makes: the chain's accumulator
/// `chain_acc`, cleared to transparent, and the tree's level images, each
/// written by its step.
fn prepare_images(
    device: &Device,
    cmd: vk::CommandBuffer,
    chain_acc: Option<vk::Image>,
    made: &[GpuImage],
) {
    if let Some(acc) = chain_acc {
        // A new accumulator, cleared to transparent.
        sync::discard_to_general(device, cmd, acc, sync::NONE, sync::TRANSFER_WRITE);
        let zero = vk::ClearColorValue { float32: [0.0; 4] };
        // SAFETY: recording; the image is in GENERAL and live.
        unsafe {
            device.raw.cmd_clear_color_image(
                cmd,
                acc,
                vk::ImageLayout::GENERAL,
                &zero,
                &[crate::memory::color_range()],
            )
        };
        sync::general_image(device, cmd, acc, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
    }
    for img in made.iter().filter(|i| Some(i.raw) != chain_acc) {
        // New level images: written by their step.
        sync::discard_to_general(device, cmd, img.raw, sync::NONE, sync::COMPUTE_RW);
    }
}

/// Copies the result image (`rw × rh`) into `readback`, visible to the host.
fn copy_result(
    device: &Device,
    cmd: vk::CommandBuffer,
    result_raw: vk::Image,
    readback: vk::Buffer,
    (rw, rh): (u32, u32),
) {
    sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
    sync::general_image(
        device,
        cmd,
        result_raw,
        sync::COMPUTE_RW,
        sync::TRANSFER_READ,
    );
    if rw > 0 && rh > 0 {
        let copy = crate::memory::whole_image_copy(rw, rh);
        // SAFETY: recording; the buffer holds the whole image.
        unsafe {
            device.raw.cmd_copy_image_to_buffer(
                cmd,
                result_raw,
                vk::ImageLayout::GENERAL,
                readback,
                &[copy],
            )
        };
        device.count_image_readback(u64::from(rw) * u64::from(rh) * 16);
    }
    sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
}
