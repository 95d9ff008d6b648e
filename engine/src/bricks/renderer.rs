//! One multipass frame from bricks (ALGORITHMS.md §12): plan on the host,
//! assign pool slots for every batch (Belady over this frame and the next,
//! predicted to repeat this one), read bricks ahead in that order, then per
//! pass stage and copy the batch's missing bricks and dispatch the ray-cast
//! pass over the batch's screen rectangle. A final pass over the whole
//! image, with every brick marked *earlier*, finishes rays that only cross
//! constant tiles. All work goes to one queue in submission order; each
//! pass's barriers order it after exactly what it reads.

use super::pass::{Bindings, BrickedPass, Variant};
use super::pool::BrickPool;
use super::schedule::{block_skip_bits, classify, FramePlan, TileClass, Viewpoint};
use super::screen::{box_rect, tile_world_box, union};
use super::stream::{to_texels, Readers, StagingRing};
use crate::conv::{voxel_format, VoxelFormat};
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{color_layers, Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::profiler::Profiler;
use crate::raycast::{frame_params, tf_points, write_mapped};
use crate::renderer::{fill_metadata, Frame, Rendered};
use crate::sync;
use ash::vk;
use flexblock_partition::{BrickLayout, BrickSource};
use flexblock_raytrace::{Filter, Image, VolumeGeometry};
use flexblock_shaders::{page, BrickParams};
use std::sync::Arc;
use std::time::Instant;

/// How a [`BrickRenderer`] uses memory and skips.
#[derive(Clone, Copy, Debug)]
pub struct BrickOptions {
    /// Device memory for the pool (`None`: half the device-local heap).
    pub device_memory: Option<u64>,
    /// Host memory for read-ahead buffers and the staging ring.
    pub host_memory: u64,
    /// Empty-space skipping (tiles and 8³ blocks); off samples everything.
    pub skipping: bool,
    /// Reader threads.
    pub readers: usize,
}

impl Default for BrickOptions {
    fn default() -> Self {
        Self {
            device_memory: None,
            host_memory: 256 << 20,
            skipping: true,
            readers: 2,
        }
    }
}

/// What one frame did (ALGORITHMS.md §12's per-frame figures).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct FrameStats {
    pub tiles_total: usize,
    pub tiles_with_data: usize,
    pub tiles_skipped: usize,
    pub tiles_constant: usize,
    /// Tiles sampled from bricks this frame.
    pub tiles_bricked: usize,
    pub uploaded: usize,
    pub evicted: usize,
    pub resident_hits: usize,
    pub bytes_uploaded: u64,
    pub passes: usize,
    pub pool_slots: usize,
    pub pool_bytes: u64,
    /// GPU time of each ray-cast pass (the last finishes constant tiles).
    pub pass_ms: Vec<f64>,
    pub gpu_ms: Option<f64>,
    pub frame_ms: f64,
    /// Host time reading records (summed over reader threads).
    pub read_ms: f64,
    /// Host time waiting for records and converting them into staging
    /// (waits for the GPU to free staging excluded).
    pub stage_ms: f64,
    /// Host time waiting for the GPU to free staging chunks.
    pub staging_wait_ms: f64,
    /// Bytes read from the source per second of reader time.
    pub read_gbps: f64,
    /// Bytes uploaded per second of frame time spent staging.
    pub store_to_slot_gbps: f64,
    pub samples: u64,
    /// Rays that met a tile of an earlier pass (must be 0).
    pub earlier_pass_hits: u32,
}

/// Per-size targets: accumulation and resume images, counters, readback.
#[derive(Debug)]
struct Targets {
    size: (u32, u32),
    accum: GpuImage,
    resume: GpuImage,
    counters: Buffer,
    readback: Buffer,
}

/// Host-written per-frame buffers, reused once the frame that last read
/// them has completed (asserted on the timeline).
#[derive(Debug)]
struct HostBuffers {
    params: Buffer,
    bricks: Buffer,
    tf: Buffer,
    pages: Buffer,
    bits: Buffer,
    last_use: Submission,
}

/// Renders frames of one brick source.
#[derive(Debug)]
pub struct BrickRenderer {
    source: Arc<dyn BrickSource>,
    layout: BrickLayout,
    geometry: VolumeGeometry,
    format: VoxelFormat,
    options: BrickOptions,
    pool: BrickPool,
    ring: StagingRing,
    readers: Readers,
    pass: BrickedPass,
    targets: Option<Targets>,
    host: HostBuffers,
    profiler: Option<Profiler>,
}

const PROFILED_PASSES: u32 = 512;

impl BrickRenderer {
    /// A renderer for `source` placed by `geometry`.
    pub fn new(
        device: &Device,
        source: Arc<dyn BrickSource>,
        geometry: VolumeGeometry,
        options: BrickOptions,
    ) -> Result<Self> {
        let layout = *source.layout();
        if geometry.dims != layout.dims {
            return Err(Error::Unsupported(
                "geometry and bricks disagree on the dimensions".into(),
            ));
        }
        let format = voxel_format(layout.voxel).ok_or_else(|| {
            Error::Unsupported(format!(
                "{} volumes cannot be rendered yet: choose a channel",
                layout.voxel
            ))
        })?;
        let budget = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        let pool = BrickPool::new(device, &layout, format, budget)?;
        let record = layout.record_bytes() as u64;
        // Half the host budget each for staging and read-ahead, at least 2
        // records each; staging for two batches is enough to fill the next
        // batch while the GPU renders this one.
        let per = (options.host_memory / 2 / record).max(2) as usize;
        let ring = StagingRing::new(device, record, per.min(2 * pool.capacity()).max(2))?;
        let readers = Readers::new(Arc::clone(&source), options.readers, per);
        let host_buf = |name: &str, size: u64, usage| {
            device.create_buffer(name, BufferDesc::host_to_gpu(size, usage))
        };
        let host = HostBuffers {
            params: host_buf(
                "bricked params",
                std::mem::size_of::<flexblock_shaders::RaycastParams>() as u64,
                vk::BufferUsageFlags::UNIFORM_BUFFER,
            )?,
            bricks: host_buf(
                "brick params",
                std::mem::size_of::<BrickParams>() as u64,
                vk::BufferUsageFlags::UNIFORM_BUFFER,
            )?,
            tf: host_buf(
                "bricked transfer function",
                (flexblock_raytrace::MAX_CONTROL_POINTS
                    * std::mem::size_of::<flexblock_shaders::TfPoint>()) as u64,
                vk::BufferUsageFlags::STORAGE_BUFFER,
            )?,
            pages: host_buf("page tables", 1 << 16, vk::BufferUsageFlags::STORAGE_BUFFER)?,
            bits: host_buf(
                "block skip bits",
                1 << 12,
                vk::BufferUsageFlags::STORAGE_BUFFER,
            )?,
            last_use: Submission(0),
        };
        Ok(Self {
            source,
            layout,
            geometry,
            format,
            options,
            pool,
            ring,
            readers,
            pass: BrickedPass::new(device)?,
            targets: None,
            host,
            profiler: Profiler::new(device, PROFILED_PASSES)?,
        })
    }

    /// Slots in the pool.
    pub fn pool_slots(&self) -> usize {
        self.pool.capacity()
    }

    /// Bytes of device memory the pool's atlas holds.
    pub fn pool_bytes(&self) -> u64 {
        self.pool.bytes
    }

    /// The source's bricks.
    pub fn layout(&self) -> &BrickLayout {
        &self.layout
    }

    fn ensure_targets(&mut self, device: &Device, w: u32, h: u32) -> Result<()> {
        if self.targets.as_ref().is_some_and(|t| t.size == (w, h)) {
            return Ok(());
        }
        if let Some(old) = self.targets.take() {
            let after = device.last_submission();
            device.release_image_after(old.accum, after);
            device.release_image_after(old.resume, after);
            device.release_buffer_after(old.counters, after);
            device.release_buffer_after(old.readback, after);
        }
        let max = device.info().max_image_dimension_2d;
        if w > max || h > max {
            return Err(Error::Unsupported(format!(
                "image {w}x{h} exceeds this device's limit of {max} per side"
            )));
        }
        let accum = device.create_image("accumulation", ImageDesc::storage_rgba32f(w, h))?;
        let resume = device.create_image(
            "resume sample index",
            ImageDesc {
                extent: [w, h, 1],
                format: vk::Format::R32_UINT,
                usage: vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_DST,
                ty: vk::ImageType::TYPE_2D,
            },
        )?;
        let counters = device.create_buffer(
            "bricked counters",
            BufferDesc::gpu_only(
                16 + u64::from(h) * 4,
                vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_SRC,
            ),
        )?;
        let readback = device.create_buffer(
            "bricked readback",
            BufferDesc::readback(u64::from(w) * u64::from(h) * 16 + 16 + u64::from(h) * 4),
        )?;
        self.targets = Some(Targets {
            size: (w, h),
            accum,
            resume,
            counters,
            readback,
        });
        Ok(())
    }

    /// Renders `frame` in as many passes as the pool needs.
    pub fn render(&mut self, device: &Device, frame: &Frame<'_>) -> Result<(Rendered, FrameStats)> {
        let start = Instant::now();
        let s = &frame.settings;
        s.validate()?;
        s.check_range(&self.geometry, frame.camera.eye)?;
        frame.tf.validate()?;
        let hw = s.filter == Filter::Hardware;
        if hw && !device.supports_linear_filter(self.format.format) {
            return Err(Error::Unsupported(format!(
                "hardware filtering of {:?} is not supported on {}; use exact filtering",
                self.format.format,
                device.info().name
            )));
        }
        let (w, h) = (frame.width, frame.height);
        let rays = frame.camera.rays(w, h)?;
        let ranges = self.source.ranges();
        let classes = classify(ranges, frame.tf, self.options.skipping);
        let view = Viewpoint::of(&rays, &self.geometry, self.layout.tile);
        let plan = FramePlan::new(classes, &self.layout, view, self.pool.capacity());
        let (skipped, constant) = plan.counts();
        let mut stats = FrameStats {
            tiles_total: self.layout.tile_count(),
            tiles_with_data: ranges.data_tiles().len(),
            tiles_skipped: skipped,
            tiles_constant: constant,
            tiles_bricked: plan.order.len(),
            passes: plan.batches.len() + 1,
            pool_slots: self.pool.capacity(),
            pool_bytes: self.pool.bytes,
            ..Default::default()
        };

        // Slots for every batch, decided before any upload.
        let mut pos = vec![u64::MAX; self.layout.tile_count()];
        for (i, &t) in plan.order.iter().enumerate() {
            pos[t] = i as u64;
        }
        let n = plan.order.len() as u64;
        let mut batch_of = vec![usize::MAX; self.layout.tile_count()];
        let mut assignments = Vec::with_capacity(plan.batches.len());
        for (b, range) in plan.batches.iter().enumerate() {
            let tiles = &plan.order[range.clone()];
            tiles.iter().for_each(|&t| batch_of[t] = b);
            let end = range.end as u64;
            let a = self.pool.residency.assign(tiles, |t| match pos[t] {
                u64::MAX => u64::MAX,
                p if p >= end => p,
                p => n + p,
            })?;
            stats.resident_hits += tiles.len() - a.uploads.len();
            stats.uploaded += a.uploads.len();
            stats.evicted += a.evicted;
            assignments.push(a);
        }
        stats.bytes_uploaded =
            stats.uploaded as u64 * (self.layout.record_voxels() * self.format.bytes) as u64;
        self.readers.want(
            assignments
                .iter()
                .flat_map(|a| a.uploads.iter().map(|&(t, _)| t))
                .collect::<Vec<_>>(),
        );

        // Host-written buffers: the previous frame must be done with them.
        if device.completed()? < self.host.last_use.0 {
            device.wait(self.host.last_use)?;
        }
        self.write_frame_buffers(device, frame, &plan, &assignments, &batch_of, &rays)?;
        self.ensure_targets(device, w, h)?;
        let variant = Variant {
            shading: s.shading.is_some(),
            hw_filter: hw,
            block_skip: self.options.skipping,
        };
        self.pass.ensure(device, variant)?;
        let passes = plan.batches.len() + 1;
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported(
                "bricked targets missing after creation".into(),
            ));
        };
        let page_stride = self.page_stride();
        let bindings = Bindings {
            params: &self.host.params,
            atlas: &self.pool.atlas,
            tf: &self.host.tf,
            accum: &t.accum,
            resume: &t.resume,
            counters: &t.counters,
            bricks: &self.host.bricks,
            pages: &self.host.pages,
            page_stride,
            block_bits: &self.host.bits,
        };
        let pipeline = self.pass.get(variant)?;
        let (dpool, sets) = self
            .pass
            .descriptor_sets(device, pipeline, &bindings, passes, hw)?;
        let rects = self.pass_rects(&plan, &rays);

        let result = self.record_passes(device, variant, &assignments, &sets, &rects, &mut stats);
        let last = device.last_submission();
        device.release_descriptor_pool_after(dpool, last);
        self.host.last_use = last;
        let sub = result?;
        device.wait(sub)?;
        let (rendered, samples, earlier) = self.read_back(device, frame, start)?;
        stats.samples = samples;
        stats.earlier_pass_hits = earlier;
        if let Some(p) = &self.profiler {
            let times = p.read(device)?;
            stats.pass_ms = times.iter().map(|t| t.ms).collect();
            stats.gpu_ms = Some(stats.pass_ms.iter().sum());
        }
        stats.frame_ms = start.elapsed().as_secs_f64() * 1e3;
        let read_bytes = self.readers.read_bytes;
        stats.read_ms = self.readers.read_s * 1e3;
        stats.read_gbps = if self.readers.read_s > 0.0 {
            read_bytes as f64 / self.readers.read_s / 1e9
        } else {
            0.0
        };
        stats.store_to_slot_gbps = if stats.stage_ms > 0.0 {
            stats.bytes_uploaded as f64 / (stats.stage_ms * 1e-3) / 1e9
        } else {
            0.0
        };
        self.readers.read_s = 0.0;
        self.readers.read_bytes = 0;
        let mut rendered = rendered;
        rendered.gpu_ms = stats.gpu_ms;
        fill_metadata(
            &mut rendered.image.metadata,
            device,
            frame,
            samples,
            stats.frame_ms,
            stats.gpu_ms,
        );
        rendered
            .image
            .metadata
            .set("bricks", self.source.describe())
            .set("passes", stats.passes)
            .set("brick_size", self.layout.tile)
            .set("skipping", self.options.skipping)
            .set("pool_slots", stats.pool_slots);
        Ok((rendered, stats))
    }

    fn page_stride(&self) -> u64 {
        let bytes = 16 + self.layout.tile_count() as u64 * 8;
        bytes.next_multiple_of(256)
    }

    /// Screen rectangle of each batch, then the whole image (final pass).
    fn pass_rects(
        &self,
        plan: &FramePlan,
        rays: &flexblock_raytrace::RayGenerator,
    ) -> Vec<[u32; 4]> {
        let mut rects: Vec<[u32; 4]> = plan
            .batches
            .iter()
            .map(|r| {
                plan.order[r.clone()].iter().fold([0; 4], |acc, &t| {
                    let (lo, hi) =
                        tile_world_box(&self.layout, &self.geometry, self.layout.tile_at(t));
                    union(acc, box_rect(rays, lo, hi))
                })
            })
            .collect();
        rects.push([0, 0, rays.width, rays.height]);
        rects
    }

    #[allow(
        clippy::too_many_arguments,
        reason = "the pieces of one frame's host data"
    )]
    fn write_frame_buffers(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        plan: &FramePlan,
        assignments: &[super::pool::Assignment],
        batch_of: &[usize],
        rays: &flexblock_raytrace::RayGenerator,
    ) -> Result<()> {
        let params = frame_params(
            &self.geometry,
            &self.format,
            &frame.camera,
            frame.tf,
            &frame.settings,
            frame.width,
            frame.height,
        )?;
        write_mapped(&mut self.host.params, bytemuck::bytes_of(&params))?;
        write_mapped(
            &mut self.host.tf,
            bytemuck::cast_slice(&tf_points(frame.tf)),
        )?;
        let ranges = self.source.ranges();
        let g = ranges.block_grid();
        let extent = self.pool.grid.map(|v| (v * self.pool.side) as f32);
        let bp = BrickParams {
            tiles: [
                self.layout.tiles()[0],
                self.layout.tiles()[1],
                self.layout.tiles()[2],
                self.layout.tile,
            ],
            atlas: [
                self.pool.grid[0],
                self.pool.grid[1],
                self.pool.grid[2],
                self.pool.side,
            ],
            blocks: [g[0], g[1], g[2], 0],
            extent: [extent[0], extent[1], extent[2], 0.0],
        };
        write_mapped(&mut self.host.bricks, bytemuck::bytes_of(&bp))?;
        let bits = block_skip_bits(
            ranges,
            frame.tf,
            if self.options.skipping {
                &plan.order
            } else {
                &[]
            },
        );
        grow(
            device,
            &mut self.host.bits,
            bits.len() as u64 * 4,
            "block skip bits",
        )?;
        write_mapped(&mut self.host.bits, bytemuck::cast_slice(&bits))?;

        // One page table per pass (+ the final pass), each after a header
        // holding the pass's screen rectangle.
        let rects = self.pass_rects(plan, rays);
        let stride = self.page_stride();
        let passes = plan.batches.len() + 1;
        grow(
            device,
            &mut self.host.pages,
            stride * passes as u64,
            "page tables",
        )?;
        let mut slot_of = vec![0u32; self.layout.tile_count()];
        for a in assignments {
            for &(t, s) in &a.slots {
                slot_of[t] = s;
            }
        }
        let base: Vec<[u32; 2]> = plan
            .classes
            .iter()
            .map(|c| match *c {
                TileClass::Skip => [page::SKIP << 28, 0],
                TileClass::Constant(v) => [
                    page::CONSTANT << 28,
                    ((v - self.format.bias) / self.format.scale).to_bits(),
                ],
                TileClass::Upload => [page::LATER << 28, 0],
            })
            .collect();
        let mem = self
            .host
            .pages
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("page tables are not host-visible".into()))?;
        for (p, header) in rects.iter().enumerate().take(passes) {
            let at = p * stride as usize;
            mem[at..at + 16].copy_from_slice(bytemuck::cast_slice(header));
            let table: &mut [[u32; 2]] =
                bytemuck::cast_slice_mut(&mut mem[at + 16..at + 16 + base.len() * 8]);
            table.copy_from_slice(&base);
            for &t in &plan.order {
                let b = batch_of[t];
                table[t][0] = if b < p {
                    page::EARLIER << 28
                } else if b == p {
                    page::RESIDENT << 28 | slot_of[t]
                } else {
                    page::LATER << 28
                };
            }
        }
        Ok(())
    }

    /// Records and submits every pass; returns the last submission.
    fn record_passes(
        &mut self,
        device: &Device,
        variant: Variant,
        assignments: &[super::pool::Assignment],
        sets: &[vk::DescriptorSet],
        rects: &[[u32; 4]],
        stats: &mut FrameStats,
    ) -> Result<Submission> {
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("bricked targets missing".into()));
        };
        let (accum, resume, counters) = (t.accum.raw, t.resume.raw, t.counters.raw);
        let atlas = self.pool.atlas.raw;
        let pipeline = self.pass.get(variant)?;
        // Clear the accumulation (0), resume (not started) and counters.
        let profiler = &mut self.profiler;
        device.submit("bricked frame start", |cmd| {
            if let Some(p) = profiler.as_mut() {
                p.reset(device, cmd);
            }
            // The previous frame wrote and read these targets.
            sync::discard_to_general(
                device,
                cmd,
                accum,
                sync::PREVIOUS_FRAME,
                sync::TRANSFER_WRITE,
            );
            sync::discard_to_general(
                device,
                cmd,
                resume,
                sync::PREVIOUS_FRAME,
                sync::TRANSFER_WRITE,
            );
            sync::memory(device, cmd, sync::PREVIOUS_FRAME, sync::TRANSFER_WRITE);
            let zero = vk::ClearColorValue { float32: [0.0; 4] };
            let start = vk::ClearColorValue {
                uint32: [page::RAY_START; 4],
            };
            let range = [crate::memory::color_range()];
            // SAFETY: recording; both images are in GENERAL and live.
            unsafe {
                device.raw.cmd_clear_color_image(
                    cmd,
                    accum,
                    vk::ImageLayout::GENERAL,
                    &zero,
                    &range,
                );
                device.raw.cmd_clear_color_image(
                    cmd,
                    resume,
                    vk::ImageLayout::GENERAL,
                    &start,
                    &range,
                );
                device
                    .raw
                    .cmd_fill_buffer(cmd, counters, 0, vk::WHOLE_SIZE, 0);
            }
            sync::general_image(device, cmd, accum, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
            sync::general_image(device, cmd, resume, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
            Ok(())
        })?;
        let side = self.pool.side;
        for (p, &set) in sets.iter().enumerate() {
            let uploads: &[(usize, u32)] = assignments.get(p).map_or(&[], |a| &a.uploads);
            let mut chunks = uploads.chunks(self.ring.chunks()).peekable();
            let mut first = true;
            loop {
                let group = chunks.next().unwrap_or(&[]);
                let stage_start = Instant::now();
                let mut copies = Vec::with_capacity(group.len());
                for &(tile, slot) in group {
                    let record = self.readers.take(tile)?;
                    let (offset, dst) = self.ring.acquire(device)?;
                    let r = to_texels(self.layout.voxel, &self.format, &record, dst);
                    self.readers.recycle(record);
                    r?;
                    let o = self.pool.slot_origin(slot);
                    copies.push(
                        vk::BufferImageCopy::default()
                            .buffer_offset(offset)
                            .image_subresource(color_layers())
                            .image_offset(vk::Offset3D {
                                x: o[0] as i32,
                                y: o[1] as i32,
                                z: o[2] as i32,
                            })
                            .image_extent(vk::Extent3D {
                                width: side,
                                height: side,
                                depth: side,
                            }),
                    );
                }
                let waited = self.ring.take_wait_s() * 1e3;
                stats.staging_wait_ms += waited;
                stats.stage_ms += stage_start.elapsed().as_secs_f64() * 1e3 - waited;
                let dispatch = chunks.peek().is_none();
                let staging = self.ring.buffer.raw;
                let profiler = &mut self.profiler;
                let name = if dispatch {
                    "bricked pass"
                } else {
                    "brick uploads"
                };
                let sub = device.submit(name, |cmd| {
                    if !copies.is_empty() {
                        // Earlier passes sampled these slots: their reads
                        // finish before the copies overwrite them.
                        sync::general_image(
                            device,
                            cmd,
                            atlas,
                            sync::COMPUTE_READ,
                            sync::TRANSFER_WRITE,
                        );
                        // SAFETY: staging holds the converted records at the offsets.
                        unsafe {
                            device.raw.cmd_copy_buffer_to_image(
                                cmd,
                                staging,
                                atlas,
                                vk::ImageLayout::GENERAL,
                                &copies,
                            )
                        };
                        sync::general_image(
                            device,
                            cmd,
                            atlas,
                            sync::TRANSFER_WRITE,
                            sync::COMPUTE_READ,
                        );
                    }
                    if dispatch {
                        if !first || p > 0 {
                            // The previous pass's rays are read and extended.
                            sync::general_image(
                                device,
                                cmd,
                                accum,
                                sync::COMPUTE_RW,
                                sync::COMPUTE_RW,
                            );
                            sync::general_image(
                                device,
                                cmd,
                                resume,
                                sync::COMPUTE_RW,
                                sync::COMPUTE_RW,
                            );
                            sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
                        }
                        let scope = profiler
                            .as_mut()
                            .and_then(|pr| pr.begin(device, cmd, "raycast pass"));
                        BrickedPass::record(device, cmd, pipeline, set, rects[p]);
                        if let (Some(pr), Some(s)) = (profiler.as_ref(), scope) {
                            pr.end(device, cmd, s);
                        }
                    }
                    Ok(())
                })?;
                self.ring.submitted(sub);
                first = false;
                if dispatch {
                    break;
                }
            }
        }
        // Read back the accumulation and the counters.
        let (readback, (w, h)) = (t.readback.raw, t.size);
        device.submit("bricked readback", |cmd| {
            sync::general_image(device, cmd, accum, sync::COMPUTE_RW, sync::TRANSFER_READ);
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
            let region = vk::BufferImageCopy::default()
                .image_subresource(color_layers())
                .image_extent(vk::Extent3D {
                    width: w,
                    height: h,
                    depth: 1,
                });
            let pixel_bytes = u64::from(w) * u64::from(h) * 16;
            let counts = vk::BufferCopy::default()
                .dst_offset(pixel_bytes)
                .size(16 + u64::from(h) * 4);
            // SAFETY: recording; sizes match the targets.
            unsafe {
                device.raw.cmd_copy_image_to_buffer(
                    cmd,
                    accum,
                    vk::ImageLayout::GENERAL,
                    readback,
                    &[region],
                );
                device
                    .raw
                    .cmd_copy_buffer(cmd, counters, readback, &[counts]);
            }
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
            Ok(())
        })
    }

    fn read_back(
        &self,
        device: &Device,
        frame: &Frame<'_>,
        start: Instant,
    ) -> Result<(Rendered, u64, u32)> {
        let _ = device;
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("bricked targets missing".into()));
        };
        let bytes = t
            .readback
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
        let (w, h) = t.size;
        let n = w as usize * h as usize;
        let pixels: Vec<[f32; 4]> = bytemuck::cast_slice::<u8, [f32; 4]>(&bytes[..n * 16]).to_vec();
        let counters: &[u32] = bytemuck::cast_slice(&bytes[n * 16..n * 16 + 16 + h as usize * 4]);
        let samples = counters[4..].iter().map(|&c| u64::from(c)).sum();
        let image = Image {
            width: frame.width,
            height: frame.height,
            pixels,
            metadata: Default::default(),
        };
        Ok((
            Rendered {
                image,
                gpu_ms: None,
                wall_ms: start.elapsed().as_secs_f64() * 1e3,
                samples,
            },
            samples,
            counters[0],
        ))
    }

    /// Destroys the renderer's GPU resources after all submitted work.
    pub fn destroy(self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        self.pass.destroy(device);
        self.pool.release(device);
        self.ring.release(device);
        for b in [
            self.host.params,
            self.host.bricks,
            self.host.tf,
            self.host.pages,
            self.host.bits,
        ] {
            device.destroy_buffer(b);
        }
        if let Some(t) = self.targets {
            device.destroy_image(t.accum);
            device.destroy_image(t.resume);
            device.destroy_buffer(t.counters);
            device.destroy_buffer(t.readback);
        }
        if let Some(p) = self.profiler {
            p.destroy(device);
        }
        device.collect_garbage();
        Ok(())
    }
}

/// Replaces host-visible `buffer` by a larger one when it holds fewer than
/// `size` bytes (the old one is released after the last submission).
fn grow(device: &Device, buffer: &mut Buffer, size: u64, name: &str) -> Result<()> {
    if buffer.desc.size >= size {
        return Ok(());
    }
    let desc = BufferDesc::host_to_gpu(size.next_power_of_two(), buffer.desc.usage);
    let new = device.create_buffer(name, desc)?;
    let old = std::mem::replace(buffer, new);
    device.release_buffer_after(old, device.last_submission());
    Ok(())
}
