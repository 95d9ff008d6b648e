//! The brick renderer: one multipass frame from bricks, out of core. It
//! owns the parts and drives a frame through them: the planner
//! (`planner.rs`: classes under the TF, tiles out of view dropped,
//! visibility order, one batch per pool-full, pool slots for every batch
//! by Belady over this frame and the next), the readers that read bricks
//! ahead in that order, the frame's host buffers (`frame_data.rs`), the
//! targets (`targets.rs`), and the steps that record and submit the
//! passes (`record.rs`): per pass, stage and copy the batch's missing
//! bricks and dispatch the ray cast over the batch's screen rectangle,
//! leaving out batches no live ray reaches. A final pass over the whole
//! image, with every brick marked *earlier*, finishes rays that only cross
//! constant tiles. All work goes to one queue in submission order; each
//! pass's barriers order it after exactly what it reads.

use super::descriptors::FramePools;
use super::frame_data::{FrameBuffers, FrameData};
use super::options::{BrickOptions, ColourOpacity, FrameStats, Gradient};
use super::pass::{set_plan, Bindings, BrickedPass, Variant};
use super::planner::PlannedFrame;
use super::pool::BrickPool;
use super::record::FrameWork;
use super::region::{Overlap, Region};
use super::schedule::RangeMeaning;
use super::stream::{Readers, StagingRing};
use super::targets::Targets;
use crate::conv::{brick_format, VoxelFormat};
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{GpuImage, ImageDesc};
use crate::profiler::Profiler;
use crate::renderer::{fill_metadata, Frame, Rendered};
use crate::Wait;
use flexblock_partition::{BrickLayout, BrickSource};
use flexblock_raytrace::{Filter, VolumeGeometry};
use std::sync::Arc;
use std::time::Instant;

/// Frames a renderer keeps in flight: `submit` writes the host buffers of
/// one slot while the GPU may still run the frame of the other.
pub const FRAMES_IN_FLIGHT: usize = 2;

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
    pub(super) slots: Vec<FrameBuffers>,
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
        let budget = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        let mut options = options;
        options.gradient =
            resolve_gradient(device, source.as_ref(), options.gradient, budget, region)?;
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
        let slots = (0..FRAMES_IN_FLIGHT)
            .map(|_| FrameBuffers::new(device))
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
            old.release_after(device, device.last_submission());
        }
        self.targets = Some(Targets::new(device, w, h)?);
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
        match self.submit_to(device, frame, (None, false))? {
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
        let Some(pending) = self.submit_to(device, frame, (Some(region), false))? else {
            return Ok(None);
        };
        match self.finish_to(device, frame, pending)? {
            Output::Region(image) => Ok(Some(image)),
            Output::Image(..) => Err(Error::Unsupported(
                "a region render read its image back".into(),
            )),
        }
    }

    /// Renders `frame` into a new image left on the GPU (the whole
    /// screen: `rect` is `[0, 0, width, height]`), for a caller that shows
    /// it without a readback (the viewer's present path). Only the frame's
    /// counters and timings come back to the host.
    pub fn render_on_gpu(&mut self, device: &Device, frame: &Frame<'_>) -> Result<RegionImage> {
        let Some(pending) = self.submit_to(device, frame, (None, true))? else {
            return Err(Error::Unsupported(
                "a whole-screen render produced no image".into(),
            ));
        };
        match self.finish_to(device, frame, pending)? {
            Output::Region(image) => Ok(image),
            Output::Image(..) => Err(Error::Unsupported(
                "a render on the GPU read its image back".into(),
            )),
        }
    }

    /// Plans and submits a frame (of `region` only, when given; into an
    /// image left on the GPU when `on_gpu`); `None`
    /// when the region projects off screen.
    fn submit_to(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        (region, on_gpu): (Option<&Region>, bool),
    ) -> Result<Option<PendingFrame>> {
        let start = Instant::now();
        let counted = device.counters();
        crate::fault::at_frame(self.frames)?;
        self.check_frame(device, frame)?;
        let Some(mut planned) = self.plan_frame(frame, region)? else {
            return Ok(None);
        };
        planned.stats.upload_lane = self.uses_upload_lane(device);
        // Host-written buffers: this slot's earlier frame (two frames back)
        // must be done with them.
        self.cur = (self.cur + 1) % FRAMES_IN_FLIGHT;
        let last_use = self.slots[self.cur].last_use;
        if device.completed()? < last_use.0 {
            let t = Instant::now();
            device.wait(last_use, Wait::FrameSlot)?;
            planned.stats.frame_wait_ms = t.elapsed().as_secs_f64() * 1e3;
        }
        let data = FrameData {
            frame,
            geometry: &self.geometry,
            layout: &self.layout,
            format: &self.format,
            ranges: self.source.ranges(),
            pool: &self.pool,
            table: planned.table.as_ref(),
            block_skipping: self.block_skipping(),
            planned: &planned,
        };
        self.slots[self.cur].write(device, &data)?;
        planned.stats.page_table_bytes = self.slots[self.cur].page_bytes_written;
        let (w, h) = (frame.width, frame.height);
        self.ensure_targets(device, w, h)?;
        let variant = self.variant(frame, &planned);
        self.pass.ensure(device, variant)?;
        let passes = planned.plan.batches.len() + 1;
        let gradient_passes = match self.pool.gradients.is_empty() {
            false => planned
                .grad_lists
                .iter()
                .filter(|(_, l)| !l.is_empty())
                .count(),
            true => 0,
        };
        let mut pools = FramePools::new(device, &set_plan(passes, gradient_passes))?;
        let sets = match self.descriptor_sets(device, variant, passes, &mut pools) {
            Ok(s) => s,
            Err(e) => {
                pools.release_after(device, device.last_submission());
                return Err(e);
            }
        };
        let pools = std::cell::RefCell::new(pools);
        let rect = planned.region_rect;
        let out = match region.is_some() || on_gpu {
            true => Some(device.create_image(
                "region image",
                ImageDesc::storage_rgba32f(rect[2] - rect[0], rect[3] - rect[1]),
            )?),
            false => None,
        };
        let work = FrameWork {
            into: out.as_ref().map(|i| (i.raw, rect)),
            variant,
            assignments: &planned.assignments,
            sets: &sets,
            rects: &planned.rects,
            grad_lists: &planned.grad_lists,
            pools: &pools,
        };
        let mut stats = std::mem::take(&mut planned.stats);
        let result = self.record_passes(device, &work, &mut stats);
        stats.uploaded -= stats.uploads_left_out;
        stats.bytes_uploaded = stats.uploaded as u64 * self.record_texel_bytes();
        let last = device.last_submission();
        let pools = pools.into_inner();
        stats.descriptor_pools = pools.usage();
        pools.release_after(device, last);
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
        stats.host = device.counters().since(&counted);
        Ok(Some(PendingFrame {
            slot: self.cur,
            start,
            last: sub,
            stats,
            out: out.map(|i| (i, rect)),
        }))
    }

    /// The pass variant `frame` needs under `planned`.
    fn variant(&self, frame: &Frame<'_>, planned: &PlannedFrame<'_>) -> Variant {
        Variant {
            shading: frame.settings.shading.is_some(),
            hw_filter: frame.settings.filter == Filter::Hardware,
            block_skip: self.block_skipping(),
            colour: self.colour_mode(),
            reverse: planned.reverse,
            gradient: match self.options.gradient {
                Gradient::Exact | Gradient::Auto => flexblock_shaders::gradient::EXACT,
                Gradient::Filtered => flexblock_shaders::gradient::FILTERED,
                Gradient::Precomputed => flexblock_shaders::gradient::PRECOMPUTED,
            },
            tf_table: planned.table.is_some(),
            atlases: self.pool.atlases.len() as u32,
        }
    }

    /// A descriptor pool with one set per pass over the current frame slot's
    /// buffers, the pool and the targets.
    fn descriptor_sets(
        &self,
        device: &Device,
        variant: Variant,
        passes: usize,
        pools: &mut FramePools,
    ) -> Result<Vec<ash::vk::DescriptorSet>> {
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported(
                "bricked targets missing after creation".into(),
            ));
        };
        let host = &self.slots[self.cur];
        let bindings = Bindings {
            params: &host.params,
            atlases: &self.pool.atlases,
            gradient_atlases: &self.pool.gradients,
            tf: &host.tf,
            accum: &t.accum,
            resume: &t.resume,
            counters: &t.counters,
            bricks: &host.bricks,
            pages: &host.pages,
            block_bits: &host.bits,
            tf_table: &host.table,
            macro_bits: &host.macro_bits,
            region: &host.region,
        };
        let pipeline = self.pass.get(variant)?;
        self.pass
            .descriptor_sets(device, pipeline, &bindings, pools, passes)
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
            start,
            last: sub,
            mut stats,
            out,
        } = pending;
        self.pending = self.pending.saturating_sub(1);
        let counted = device.counters();
        device.wait(sub, Wait::Readback)?;
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("bricked targets missing".into()));
        };
        let (rendered, [samples, lookups], earlier) = t.read_back(slot, start, out.is_none())?;
        stats.samples = samples;
        stats.lookups = lookups;
        stats.earlier_pass_hits = earlier;
        stats.batches_skipped_on_gpu = self.slots[slot].skipped_on_gpu()?;
        self.gpu_times(device, slot, &mut stats)?;
        self.host_times(start, &mut stats);
        stats.host.add(&device.counters().since(&counted));
        if let Some((image, rect)) = out {
            return Ok(Output::Region(RegionImage { image, rect, stats }));
        }
        let mut rendered = rendered;
        rendered.gpu_ms = stats.gpu_ms;
        self.fill_metadata(device, frame, &mut rendered, &stats);
        Ok(Output::Image(rendered, stats))
    }

    /// The GPU times frame slot `slot` measured.
    fn gpu_times(&self, device: &Device, slot: usize, stats: &mut FrameStats) -> Result<()> {
        let Some(p) = &self.profilers[slot] else {
            return Ok(());
        };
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
        Ok(())
    }

    /// The frame's wall times and the readers' figures (then reset).
    fn host_times(&mut self, start: Instant, stats: &mut FrameStats) {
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
    }

    /// The EXR metadata of a whole-image render.
    fn fill_metadata(
        &self,
        device: &Device,
        frame: &Frame<'_>,
        rendered: &mut Rendered,
        stats: &FrameStats,
    ) {
        let (samples, frame_ms, gpu_ms) = (rendered.samples, stats.frame_ms, stats.gpu_ms);
        let meta = &mut rendered.image.metadata;
        fill_metadata(meta, device, frame, samples, frame_ms, gpu_ms);
        meta.set("bricks", self.source.describe())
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
    }

    /// Destroys the renderer's GPU resources after all submitted work.
    pub fn destroy(self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        self.pass.destroy(device);
        self.pool.release(device);
        self.ring.release(device);
        for h in self.slots {
            h.destroy(device);
        }
        if let Some(t) = self.targets {
            t.destroy(device);
        }
        for p in self.profilers.into_iter().flatten() {
            p.destroy(device);
        }
        device.collect_garbage();
        Ok(())
    }
}

/// The gradient mode `requested` resolves to for `source`: colour volumes
/// take exact gradients (the others are for scalars); `Auto` precomputes
/// them when a pool under `budget` keeps every brick with data (of
/// `region`) across frames — worth a compute pass per uploaded brick —
/// and is exact otherwise.
fn resolve_gradient(
    device: &Device,
    source: &dyn BrickSource,
    requested: Gradient,
    budget: u64,
    region: Option<&Region>,
) -> Result<Gradient> {
    let layout = source.layout();
    let colour = layout.voxel.channels() > 1;
    if colour && matches!(requested, Gradient::Precomputed | Gradient::Filtered) {
        return Err(Error::Unsupported(format!(
            "{requested:?} gradients are for scalar volumes; this one is {} (use exact gradients)",
            layout.voxel
        )));
    }
    if requested != Gradient::Auto {
        return Ok(requested);
    }
    if colour {
        return Ok(Gradient::Exact);
    }
    let format = brick_format(layout.voxel);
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
            .filter(|&&t| region.is_none_or(|r| r.overlap(layout, t) != Overlap::Outside))
            .count();
        g.iter().map(|&v| v as usize).product::<usize>() >= needed
    });
    Ok(if fits {
        Gradient::Precomputed
    } else {
        Gradient::Exact
    })
}
