//! One multipass frame from bricks (ALGORITHMS.md §12): plan on the host
//! (classes under the TF, tiles out of view dropped, visibility order, one
//! batch per pool-full), assign pool slots for every batch (Belady over
//! this frame and the next, predicted to repeat this one or, alternating,
//! to run the other way), read bricks ahead in that order, then record the
//! passes (`record.rs`): per pass stage and copy the batch's missing
//! bricks and dispatch the ray cast over the batch's screen rectangle,
//! leaving out batches no live ray reaches. A final pass over the whole
//! image, with every brick marked *earlier*, finishes rays that only cross
//! constant tiles. All work goes to one queue in submission order; each
//! pass's barriers order it after exactly what it reads.

use super::options::{BrickOptions, ColourOpacity, FrameStats, Gradient};
use super::pass::{Bindings, BrickedPass, Variant};
use super::pool::BrickPool;
use super::record::FrameWork;
use super::region::{Overlap, Region};
use super::schedule::{
    classify, Classifier, FramePlan, RangeMeaning, TfTable, TileClass, Viewpoint,
};
use super::stream::{Readers, StagingRing};
use crate::conv::{brick_format, VoxelFormat};
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc, GpuImage, ImageDesc};
use crate::profiler::Profiler;
use crate::renderer::{fill_metadata, Frame, Rendered};
use ash::vk;
use flexblock_partition::{BrickLayout, BrickSource};
use flexblock_raytrace::{Filter, VolumeGeometry};
use flexblock_shaders::BrickParams;
use std::sync::Arc;
use std::time::Instant;

/// Frames a renderer keeps in flight: `submit` writes the host buffers of
/// one slot while the GPU may still run the frame of the other.
pub const FRAMES_IN_FLIGHT: usize = 2;

/// Per-size targets: accumulation and resume images and counters (shared
/// by the frames in flight, ordered on the GPU), and one readback buffer
/// per frame in flight (the host reads one while the next frame copies
/// into the other).
#[derive(Debug)]
pub(super) struct Targets {
    pub(super) size: (u32, u32),
    pub(super) accum: GpuImage,
    pub(super) resume: GpuImage,
    pub(super) counters: Buffer,
    pub(super) readback: Vec<Buffer>,
}

/// Host-written buffers of one frame in flight, reused once the frame that
/// last read them has completed (waited for on the timeline).
#[derive(Debug)]
pub(super) struct HostBuffers {
    pub(super) params: Buffer,
    pub(super) bricks: Buffer,
    pub(super) tf: Buffer,
    pub(super) pages: Buffer,
    pub(super) bits: Buffer,
    pub(super) table: Buffer,
    /// One bit per macro cell of skipped tiles.
    pub(super) macro_bits: Buffer,
    /// Per pass, one bit per 16×16-pixel cell holding a live ray after it
    /// (written by the GPU, read by the host two passes later).
    pub(super) live: Buffer,
    /// Per pass, the slots whose gradients to compute (aligned lists).
    pub(super) grad_slots: Buffer,
    /// The render's region boxes (a count, then `lo, hi` pairs).
    pub(super) region: Buffer,
    pub(super) last_use: Submission,
}

/// A region's render, left on the GPU: its pixels `rect` of the frame
/// (`[x0, y0, x1, y1)`, the image holds pixel `(x0, y0)` at its origin),
/// premultiplied RGBA, transparent outside the region's samples.
#[derive(Debug)]
pub struct RegionImage {
    pub image: GpuImage,
    pub rect: [u32; 4],
    pub stats: FrameStats,
}

/// What one render produced.
enum Output {
    Image(Rendered, FrameStats),
    Region(RegionImage),
}

/// A frame submitted by [`BrickRenderer::submit`], not yet read back: pass
/// it to [`BrickRenderer::finish`]. Up to [`FRAMES_IN_FLIGHT`] may be
/// pending; finish them in submission order.
#[must_use = "a submitted frame is read back by BrickRenderer::finish"]
#[derive(Debug)]
pub struct PendingFrame {
    slot: usize,
    size: (u32, u32),
    start: Instant,
    last: Submission,
    stats: FrameStats,
    /// A region render's image (else the whole image is read back).
    out: Option<(GpuImage, [u32; 4])>,
}

impl PendingFrame {
    /// The frame's last submission (its readback).
    pub fn submission(&self) -> Submission {
        self.last
    }
}

/// Renders frames of one brick source.
#[derive(Debug)]
pub struct BrickRenderer {
    pub(super) source: Arc<dyn BrickSource>,
    pub(super) layout: BrickLayout,
    pub(super) geometry: VolumeGeometry,
    pub(super) format: VoxelFormat,
    pub(super) options: BrickOptions,
    pub(super) pool: BrickPool,
    pub(super) ring: StagingRing,
    pub(super) readers: Readers,
    pub(super) pass: BrickedPass,
    pub(super) targets: Option<Targets>,
    /// Host buffers and GPU timers, one of each per frame in flight; frame
    /// `frames` uses slot `cur`.
    pub(super) slots: Vec<HostBuffers>,
    pub(super) profilers: Vec<Option<Profiler>>,
    pub(super) cur: usize,
    /// Frames submitted and not yet finished.
    pub(super) pending: usize,
    /// Frames rendered (alternation runs odd frames back to front).
    pub(super) frames: u64,
    /// When the last frame's image reached the host.
    pub(super) last_finish: Option<Instant>,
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
        Self::for_region(device, source, geometry, options, None)
    }

    /// A renderer that will render `region` only (a render node's cells):
    /// automatic gradients are precomputed when its pool holds every data
    /// tile the region meets.
    pub fn for_region(
        device: &Device,
        source: Arc<dyn BrickSource>,
        geometry: VolumeGeometry,
        options: BrickOptions,
        region: Option<&Region>,
    ) -> Result<Self> {
        let layout = *source.layout();
        if geometry.dims != layout.dims {
            return Err(Error::Unsupported(
                "geometry and bricks disagree on the dimensions".into(),
            ));
        }
        let format = brick_format(layout.voxel);
        let colour = layout.voxel.channels() > 1;
        if colour && matches!(options.gradient, Gradient::Precomputed | Gradient::Filtered) {
            return Err(Error::Unsupported(format!(
                "{:?} gradients are for scalar volumes; this one is {} (use exact gradients)",
                options.gradient, layout.voxel
            )));
        }
        let budget = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        let mut options = options;
        if colour && options.gradient == Gradient::Auto {
            options.gradient = Gradient::Exact;
        }
        if options.gradient == Gradient::Auto {
            // Precomputing costs a compute pass per uploaded brick: worth it
            // when the pool keeps every brick with data across frames.
            let info = device.info();
            let fits = BrickPool::plan(
                layout.record_side(),
                format.bytes + 8,
                budget,
                info.max_image_dimension_3d,
                info.max_allocation,
            )
            .is_ok_and(|g| {
                let needed = source
                    .ranges()
                    .data_tiles()
                    .iter()
                    .filter(|&&t| region.is_none_or(|r| r.overlap(&layout, t) != Overlap::Outside))
                    .count();
                g.iter().map(|&v| v as usize).product::<usize>() >= needed
            });
            options.gradient = if fits {
                Gradient::Precomputed
            } else {
                Gradient::Exact
            };
        }
        let pool = BrickPool::new(
            device,
            &layout,
            format,
            budget,
            options.gradient == Gradient::Precomputed,
        )?;
        // Staging holds converted texels; reader buffers hold records.
        let record = (layout.record_voxels() * format.bytes) as u64;
        // Half the host budget each for staging and read-ahead, at least 2
        // records each; staging for two batches is enough to fill the next
        // batch while the GPU renders this one.
        let per = (options.host_memory / 2 / record).max(2) as usize;
        let ring = StagingRing::new(device, record, per.min(2 * pool.capacity()).max(2))?;
        let readers = Readers::new(Arc::clone(&source), options.readers, per);
        let host_buf = |name: &str, size: u64, usage| {
            device.create_buffer(name, BufferDesc::host_to_gpu(size, usage))
        };
        let new_slot = || -> Result<HostBuffers> {
            Ok(HostBuffers {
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
                        * std::mem::size_of::<flexblock_shaders::TfPoint>())
                        as u64,
                    vk::BufferUsageFlags::STORAGE_BUFFER,
                )?,
                pages: host_buf("page tables", 1 << 16, vk::BufferUsageFlags::STORAGE_BUFFER)?,
                bits: host_buf(
                    "block skip bits",
                    1 << 12,
                    vk::BufferUsageFlags::STORAGE_BUFFER,
                )?,
                table: host_buf(
                    "transfer-function table",
                    1 << 12,
                    vk::BufferUsageFlags::STORAGE_BUFFER,
                )?,
                macro_bits: host_buf(
                    "macro skip bits",
                    1 << 12,
                    vk::BufferUsageFlags::STORAGE_BUFFER,
                )?,
                live: device.create_buffer(
                    "liveness bitmaps",
                    BufferDesc {
                        size: 1 << 12,
                        usage: vk::BufferUsageFlags::STORAGE_BUFFER,
                        location: gpu_allocator::MemoryLocation::GpuToCpu,
                    },
                )?,
                grad_slots: host_buf(
                    "gradient slot lists",
                    1 << 12,
                    vk::BufferUsageFlags::STORAGE_BUFFER,
                )?,
                region: host_buf(
                    "render region",
                    1 << 10,
                    vk::BufferUsageFlags::STORAGE_BUFFER,
                )?,
                last_use: Submission(0),
            })
        };
        let slots = (0..FRAMES_IN_FLIGHT)
            .map(|_| new_slot())
            .collect::<Result<Vec<_>>>()?;
        let profilers = (0..FRAMES_IN_FLIGHT)
            .map(|_| Profiler::new(device, PROFILED_PASSES))
            .collect::<Result<Vec<_>>>()?;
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
            slots,
            profilers,
            cur: 0,
            pending: 0,
            frames: 0,
            last_finish: None,
        })
    }

    /// What this volume's block ranges mean for skipping.
    fn range_meaning(&self) -> RangeMeaning {
        match (
            self.layout.voxel.channels() > 1,
            self.options.colour_opacity,
        ) {
            (false, _) => RangeMeaning::Scalar,
            (true, ColourOpacity::Luminance) => RangeMeaning::Luminance,
            (true, ColourOpacity::Alpha) => RangeMeaning::Alpha,
        }
    }

    /// In-brick block skipping: with skipping, unless opacity comes from
    /// a colour volume's alpha (the ranges are of luminance).
    pub(super) fn block_skipping(&self) -> bool {
        self.options.skipping && self.range_meaning() != RangeMeaning::Alpha
    }

    /// `flexblock_shaders::colour::*` for this volume.
    fn colour_mode(&self) -> u32 {
        match (
            self.layout.voxel.channels() > 1,
            self.options.colour_opacity,
        ) {
            (false, _) => flexblock_shaders::colour::SCALAR,
            (true, ColourOpacity::Luminance) => flexblock_shaders::colour::LUMINANCE,
            (true, ColourOpacity::Alpha) => flexblock_shaders::colour::ALPHA,
        }
    }

    /// Per tile: whether its box projects into the image of `rays`
    /// (conservatively: see `screen::box_rect`).
    fn visible_tiles(&self, rays: &flexblock_raytrace::RayGenerator) -> Vec<bool> {
        (0..self.layout.tile_count())
            .map(|i| {
                let t = self.layout.tile_at(i);
                let (lo, hi) = super::screen::tile_world_box(&self.layout, &self.geometry, t);
                let r = super::screen::box_rect(rays, lo, hi);
                r[2] > r[0] && r[3] > r[1]
            })
            .collect()
    }

    /// True when this renderer's uploads go to the device's upload lane:
    /// it has one, and its copy granularity allows whole slots.
    pub fn uses_upload_lane(&self, device: &Device) -> bool {
        device
            .upload_lane()
            .is_some_and(|l| l.copies_slots_of(self.pool.side))
    }

    /// Forgets every resident brick: the next frame streams all it needs
    /// (benchmarks measure streaming this way, pipelines already built).
    pub fn clear_pool(&mut self) {
        self.pool.residency.clear();
    }

    /// The gradient mode in use (`Auto` resolved).
    pub fn gradient(&self) -> Gradient {
        self.options.gradient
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
            for b in old.readback {
                device.release_buffer_after(b, after);
            }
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
        let readback = (0..FRAMES_IN_FLIGHT)
            .map(|_| {
                device.create_buffer(
                    "bricked readback",
                    BufferDesc::readback(u64::from(w) * u64::from(h) * 16 + 16 + u64::from(h) * 4),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        self.targets = Some(Targets {
            size: (w, h),
            accum,
            resume,
            counters,
            readback,
        });
        Ok(())
    }

    /// Renders `frame` in as many passes as the pool needs and waits for
    /// its image (`submit`, then `finish`).
    pub fn render(&mut self, device: &Device, frame: &Frame<'_>) -> Result<(Rendered, FrameStats)> {
        let pending = self.submit(device, frame)?;
        self.finish(device, frame, pending)
    }

    /// Renders `frames` in order, two in flight (frame i + 1 is planned
    /// and submitted before frame i is read back), handing each frame's
    /// index, image and figures to `each` as the image reaches the host.
    pub fn render_pipelined(
        &mut self,
        device: &Device,
        frames: &[Frame<'_>],
        mut each: impl FnMut(usize, Rendered, FrameStats) -> Result<()>,
    ) -> Result<()> {
        let mut pending = std::collections::VecDeque::with_capacity(FRAMES_IN_FLIGHT);
        let mut done = 0;
        for f in frames {
            if pending.len() == FRAMES_IN_FLIGHT {
                let p = pending
                    .pop_front()
                    .ok_or_else(|| Error::Unsupported("no pending frame to finish".into()))?;
                let (rendered, stats) = self.finish(device, &frames[done], p)?;
                each(done, rendered, stats)?;
                done += 1;
            }
            pending.push_back(self.submit(device, f)?);
        }
        for p in pending {
            let (rendered, stats) = self.finish(device, &frames[done], p)?;
            each(done, rendered, stats)?;
            done += 1;
        }
        Ok(())
    }

    /// Plans, records and submits `frame` without waiting for it: the next
    /// frame can be planned and submitted while the GPU renders this one.
    /// The host waits only when every frame-in-flight slot is taken by an
    /// unfinished earlier frame (`FrameStats::frame_wait_ms`).
    pub fn submit(&mut self, device: &Device, frame: &Frame<'_>) -> Result<PendingFrame> {
        match self.submit_to(device, frame, None)? {
            Some(p) => Ok(p),
            None => Err(Error::Unsupported(
                "a whole-volume render produced no image".into(),
            )),
        }
    }

    /// Waits for a frame from [`Self::submit`] and reads its image back;
    /// `frame` is the one it was submitted with (for the image's metadata).
    pub fn finish(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        pending: PendingFrame,
    ) -> Result<(Rendered, FrameStats)> {
        match self.finish_to(device, frame, pending)? {
            Output::Image(rendered, stats) => Ok((rendered, stats)),
            _ => Err(Error::Unsupported(
                "a whole-volume render produced no image".into(),
            )),
        }
    }

    /// Renders the samples of `frame` inside `region` (a render node's run
    /// of cells) into a new image of the region's screen rectangle, left on
    /// the GPU for compositing; `None` when the region projects off screen
    /// (nothing is rendered).
    pub fn render_region(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        region: &Region,
    ) -> Result<Option<RegionImage>> {
        let Some(pending) = self.submit_to(device, frame, Some(region))? else {
            return Ok(None);
        };
        match self.finish_to(device, frame, pending)? {
            Output::Region(image) => Ok(Some(image)),
            Output::Image(..) => Err(Error::Unsupported(
                "a region render read its image back".into(),
            )),
        }
    }

    /// Plans and submits a frame (of `region` only, when given); `None`
    /// when the region projects off screen.
    fn submit_to(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        region: Option<&Region>,
    ) -> Result<Option<PendingFrame>> {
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
        // Checked before anything is planned or assigned: a refused frame
        // leaves the pool and the readers as they were. A region render
        // takes a frame-in-flight slot too (its readback and timers).
        if self.pending >= FRAMES_IN_FLIGHT {
            return Err(Error::Unsupported(format!(
                "{FRAMES_IN_FLIGHT} frames are already pending: finish one first"
            )));
        }
        if self.pending > 0 && self.targets.as_ref().is_some_and(|t| t.size != (w, h)) {
            return Err(Error::Unsupported(format!(
                "a {w}x{h} frame was submitted while {} frame(s) of another size are pending: finish them first",
                self.pending
            )));
        }
        let rays = frame.camera.rays(w, h)?;
        let ranges = self.source.ranges();
        let table = self
            .options
            .tf_table
            .map(|n| TfTable::new(frame.tf, n, frame.settings.step / frame.settings.step_ref));
        let classifier = match &table {
            Some(t) => Classifier::Table(t),
            None => Classifier::Exact(frame.tf),
        };
        let mut classes = classify(
            ranges,
            classifier,
            self.options.skipping,
            self.range_meaning(),
        );
        // A tile whose box projects outside the image meets no ray: it is
        // neither uploaded nor looked at this frame.
        let visible = self.visible_tiles(&rays);
        for (c, v) in classes.iter_mut().zip(&visible) {
            if !v {
                *c = TileClass::Skip;
            }
        }
        // A region: tiles outside it are skipped, tiles cut by its faces
        // test their samples, and no pass runs outside its rectangle.
        let mut cut = vec![false; self.layout.tile_count()];
        let mut region_rect = [0, 0, w, h];
        if let Some(r) = region {
            region_rect = r.screen_rect(&self.geometry, &rays);
            if region_rect[2] <= region_rect[0] || region_rect[3] <= region_rect[1] {
                return Ok(None);
            }
            for (i, c) in classes.iter_mut().enumerate() {
                match r.overlap(&self.layout, self.layout.tile_at(i)) {
                    Overlap::Outside => *c = TileClass::Skip,
                    Overlap::Cut => cut[i] = true,
                    Overlap::Inside => {}
                }
            }
        }
        let view = Viewpoint::of(&rays, &self.geometry, self.layout.tile);
        // Alternate frames run back to front, so a frame starts with the
        // bricks the previous one ended with (still resident).
        let reverse = self.options.alternate && self.frames % 2 == 1;
        self.frames += 1;
        let mut plan = FramePlan::new(classes, &self.layout, view, self.pool.capacity(), reverse);
        let deferred = match self.options.upload_cap {
            Some(cap) => {
                let residency = &self.pool.residency;
                plan.defer_uploads(cap, |t| residency.slot_of(t).is_some())
            }
            None => 0,
        };
        let (skipped, constant) = plan.counts();
        let mut stats = FrameStats {
            tiles_total: self.layout.tile_count(),
            tiles_with_data: ranges.data_tiles().len(),
            tiles_skipped: skipped - deferred,
            tiles_deferred: deferred,
            tiles_constant: constant,
            tiles_visible: visible.iter().filter(|&&v| v).count(),
            tiles_bricked: plan.order.len(),
            passes: plan.batches.len() + 1,
            pool_slots: self.pool.capacity(),
            pool_bytes: self.pool.bytes,
            gradient: self.options.gradient,
            tf_table: self.options.tf_table.unwrap_or(0),
            back_to_front: reverse,
            upload_lane: self.uses_upload_lane(device),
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
                // Used: next in the next frame, which runs the other way
                // when frames alternate.
                p if self.options.alternate => n + (n - 1 - p),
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

        // Host-written buffers: this slot's earlier frame (two frames back)
        // must be done with them.
        self.cur = (self.cur + 1) % FRAMES_IN_FLIGHT;
        let last_use = self.slots[self.cur].last_use;
        if device.completed()? < last_use.0 {
            let t = Instant::now();
            device.wait(last_use)?;
            stats.frame_wait_ms = t.elapsed().as_secs_f64() * 1e3;
        }
        // Each pass's screen rectangle and gradient slot list, computed once
        // for the host buffers and the recording.
        let rects = self.pass_rects(&plan, &rays, region_rect);
        let grad_lists = self.gradient_lists(&assignments);
        self.write_frame_buffers(
            device,
            frame,
            &plan,
            &assignments,
            &batch_of,
            &rects,
            &grad_lists,
            table.as_ref(),
            (&cut, region),
        )?;
        self.ensure_targets(device, w, h)?;
        let variant = Variant {
            shading: s.shading.is_some(),
            hw_filter: hw,
            block_skip: self.block_skipping(),
            colour: self.colour_mode(),
            reverse,
            gradient: match self.options.gradient {
                Gradient::Exact | Gradient::Auto => flexblock_shaders::gradient::EXACT,
                Gradient::Filtered => flexblock_shaders::gradient::FILTERED,
                Gradient::Precomputed => flexblock_shaders::gradient::PRECOMPUTED,
            },
            tf_table: table.is_some(),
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
            params: &self.slots[self.cur].params,
            atlas: &self.pool.atlas,
            tf: &self.slots[self.cur].tf,
            accum: &t.accum,
            resume: &t.resume,
            counters: &t.counters,
            bricks: &self.slots[self.cur].bricks,
            pages: &self.slots[self.cur].pages,
            page_stride,
            block_bits: &self.slots[self.cur].bits,
            gradients: self.pool.gradients.as_ref().unwrap_or(&self.pool.atlas),
            tf_table: &self.slots[self.cur].table,
            macro_bits: &self.slots[self.cur].macro_bits,
            region: &self.slots[self.cur].region,
        };
        let pipeline = self.pass.get(variant)?;
        let (dpool, sets) = self
            .pass
            .descriptor_sets(device, pipeline, &bindings, passes)?;
        let out = match region {
            Some(_) => Some(device.create_image(
                "region image",
                ImageDesc::storage_rgba32f(
                    region_rect[2] - region_rect[0],
                    region_rect[3] - region_rect[1],
                ),
            )?),
            None => None,
        };
        let work = FrameWork {
            into: out.as_ref().map(|i| (i.raw, region_rect)),
            variant,
            assignments: &assignments,
            sets: &sets,
            rects: &rects,
            grad_lists: &grad_lists,
            pool: dpool,
        };
        let result = self.record_passes(device, &work, &mut stats);
        stats.uploaded -= stats.uploads_left_out;
        stats.bytes_uploaded =
            stats.uploaded as u64 * (self.layout.record_voxels() * self.format.bytes) as u64;
        let last = device.last_submission();
        device.release_descriptor_pool_after(dpool, last);
        self.slots[self.cur].last_use = last;
        let sub = match result {
            Ok(s) => s,
            Err(e) => {
                if let Some(i) = out {
                    device.release_image_after(i, last);
                }
                return Err(e);
            }
        };
        self.pending += 1;
        stats.submit_ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(Some(PendingFrame {
            slot: self.cur,
            size: (w, h),
            start,
            last: sub,
            stats,
            out: out.map(|i| (i, region_rect)),
        }))
    }

    /// Waits for `pending` and reads back its image (or hands over its
    /// region image) with its figures.
    fn finish_to(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        pending: PendingFrame,
    ) -> Result<Output> {
        let PendingFrame {
            slot,
            size,
            start,
            last: sub,
            mut stats,
            out,
        } = pending;
        self.pending = self.pending.saturating_sub(1);
        device.wait(sub)?;
        let (rendered, samples, earlier) = self.read_back(slot, size, start, out.is_none())?;
        stats.samples = samples;
        stats.earlier_pass_hits = earlier;
        if let Some(p) = &self.profilers[slot] {
            let times = p.read(device)?;
            let of = |name: &'static str| -> Vec<f64> {
                times
                    .iter()
                    .filter(|t| t.name == name)
                    .map(|t| t.ms)
                    .collect()
            };
            stats.pass_ms = of("raycast pass");
            stats.upload_gpu_ms = of("uploads").iter().fold(0.0, |a, b| a + b);
            stats.gradient_gpu_ms = of("gradients").iter().fold(0.0, |a, b| a + b);
            stats.gpu_ms = Some(times.iter().map(|t| t.ms).sum());
        }
        let now = Instant::now();
        stats.frame_ms = (now - start).as_secs_f64() * 1e3;
        let from = self.last_finish.filter(|&t| t > start).unwrap_or(start);
        stats.interval_ms = (now - from).as_secs_f64() * 1e3;
        self.last_finish = Some(now);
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
        if let Some((image, rect)) = out {
            return Ok(Output::Region(RegionImage { image, rect, stats }));
        }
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
            .set(
                "gradient",
                format!("{:?}", self.options.gradient).to_lowercase(),
            )
            .set(
                "tf_table",
                self.options
                    .tf_table
                    .map_or("exact".to_string(), |n| n.to_string()),
            )
            .set("pool_slots", stats.pool_slots);
        Ok(Output::Image(rendered, stats))
    }

    /// Destroys the renderer's GPU resources after all submitted work.
    pub fn destroy(self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        self.pass.destroy(device);
        self.pool.release(device);
        self.ring.release(device);
        for h in self.slots {
            for b in [
                h.params,
                h.bricks,
                h.tf,
                h.pages,
                h.bits,
                h.table,
                h.grad_slots,
                h.live,
                h.macro_bits,
                h.region,
            ] {
                device.destroy_buffer(b);
            }
        }
        if let Some(t) = self.targets {
            device.destroy_image(t.accum);
            device.destroy_image(t.resume);
            device.destroy_buffer(t.counters);
            for b in t.readback {
                device.destroy_buffer(b);
            }
        }
        for p in self.profilers.into_iter().flatten() {
            p.destroy(device);
        }
        device.collect_garbage();
        Ok(())
    }
}
