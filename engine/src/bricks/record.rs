//! Recording one frame's GPU work as a list of steps ([`Step`]): the
//! frame's start (targets cleared), per pass the copies of its missing
//! bricks (inline, or on the upload lane) and its dispatches (gradients of
//! the new bricks, the ray cast over the batch's screen rectangle, the
//! liveness of its rays), and the readback. The steps record into the
//! frame's open commands, submitted once at the readback — a frame whose
//! bricks are resident is one submission, its passes ordered by barriers —
//! or earlier only where the host must get something back: staging
//! chunks to refill, or slots the lane is to overwrite
//! ([`BrickRenderer::submit_open`], the one place a frame submits on the
//! compute queue). The host never waits for a pass of its own frame.
//! Every barrier names its hazard.

use super::descriptors::FramePools;
use super::frame_data::{live_layout, FrameBuffers, PASS_HEADER};
use super::options::FrameStats;
use super::pass::{BrickedPass, Variant};
use super::pool::{Assignment, BrickPool};
use super::renderer::BrickRenderer;
use super::stream::to_texels;
use super::targets::{counter_bytes, Targets};
use crate::device::{Device, Recording, Submission};
use crate::error::{Error, Result};
use crate::lane::UploadSubmission;
use crate::pipeline::ComputePipeline;
use crate::profiler::Profiler;
use crate::sync;
use ash::vk;
use flexblock_shaders::page;
use std::time::Instant;

/// What the passes of one frame use, decided before recording.
#[derive(Clone, Copy, Debug)]
pub(super) struct FrameWork<'a> {
    pub variant: Variant,
    pub assignments: &'a [Assignment],
    /// One descriptor set per pass, from `pool`.
    pub sets: &'a [vk::DescriptorSet],
    /// Each pass's screen rectangle.
    pub rects: &'a [[u32; 4]],
    /// Each pass's gradient slot list and its offset (see `PlannedFrame`).
    pub grad_lists: &'a [(u64, Vec<u32>)],
    /// The frame's descriptor pools (liveness and gradient sets are taken
    /// as their passes record).
    pub pools: &'a std::cell::RefCell<FramePools>,
    /// A region render: the image its rectangle of the accumulation is
    /// copied into (instead of reading the whole image back).
    pub into: Option<(vk::Image, [u32; 4])>,
}

/// One step of a frame, recorded into the frame's open commands (lane
/// copies excepted: they are their own submission on the upload lane).
#[derive(Clone, Copy, Debug)]
pub(super) enum Step<'a> {
    /// Timers reset, accumulation, resume image and counters cleared.
    Start,
    /// Staged bricks copied on the upload lane, after `after` (the passes
    /// that last sampled the slots they overwrite).
    LaneCopies {
        copies: &'a [SlotCopy],
        after: Submission,
    },
    /// Pass `p`: staged bricks copied inline (`copies`), then, when
    /// `dispatch`, its gradients, ray cast and liveness; `first` when no
    /// earlier pass of the frame was recorded.
    Pass {
        p: usize,
        copies: &'a [SlotCopy],
        dispatch: bool,
        first: bool,
    },
    /// The image (or the region's rectangle) and the counters copied back.
    Readback,
}

/// The frame's commands recorded and not yet submitted: a resident frame
/// is one of these from start to readback; a frame that streams bricks
/// submits it only when the host must (staging space it needs back, lane
/// copies that overwrite slots it samples).
#[derive(Debug, Default)]
pub(super) struct Open {
    rec: Option<Recording>,
    /// Pool slots its passes sample (their `read_by` is set on submit).
    reads: Vec<u32>,
    /// It holds a ray cast (the lane then waits for it before overwriting).
    dispatched: bool,
}

/// What a step's recording reads: the renderer's parts, borrowed apart so
/// the frame's timers can be written while the rest is read.
struct Recorder<'a> {
    device: &'a Device,
    pass: &'a BrickedPass,
    pipeline: &'a ComputePipeline,
    pool: &'a BrickPool,
    host: &'a FrameBuffers,
    targets: &'a Targets,
    staging: vk::Buffer,
    profiler: &'a mut Option<Profiler>,
    work: &'a FrameWork<'a>,
}

impl BrickRenderer {
    /// Records `step` of the frame `work` describes into the frame's open
    /// commands (begun if none); lane copies are submitted on the lane at
    /// once (returned).
    fn record_step(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        open: &mut Open,
        step: Step<'_>,
    ) -> Result<Option<UploadSubmission>> {
        let Some(targets) = self.targets.as_ref() else {
            return Err(Error::Unsupported("bricked targets missing".into()));
        };
        let mut r = Recorder {
            device,
            pass: &self.pass,
            pipeline: self.pass.get(work.variant)?,
            pool: &self.pool,
            host: &self.slots[self.cur],
            targets,
            staging: self.ring.buffer.raw,
            profiler: &mut self.profilers[self.cur],
            work,
        };
        if let Step::LaneCopies { copies, after } = step {
            return device
                .submit_upload("brick uploads (lane)", after, |cmd| {
                    // After earlier lane copies (other slots, or this slot
                    // before a pass that has since been waited for).
                    r.copies(cmd, copies, sync::TRANSFER_WRITE);
                    Ok(())
                })
                .map(Some);
        }
        if open.rec.is_none() {
            open.rec = Some(device.begin_recording("bricked frame")?);
        }
        let cmd = open
            .rec
            .as_ref()
            .map_or(vk::CommandBuffer::null(), Recording::cmd);
        match step {
            Step::Start => r.start(cmd)?,
            Step::Pass {
                p,
                copies,
                dispatch,
                first,
            } => {
                r.pass(cmd, p, copies, dispatch, first)?;
                if dispatch {
                    open.dispatched = true;
                    if let Some(a) = work.assignments.get(p) {
                        open.reads.extend(a.slots.iter().map(|&(_, slot)| slot));
                    }
                }
            }
            Step::Readback => r.readback(cmd, self.cur),
            Step::LaneCopies { .. } => {}
        }
        Ok(None)
    }

    /// Submits the frame's open commands, if any: the one place a frame
    /// submits on the compute queue. On the lane, they wait for every copy
    /// so far (those of the bricks they sample, and all before them).
    fn submit_open(&mut self, device: &Device, open: &mut Open) -> Result<Option<Submission>> {
        let Some(rec) = open.rec.take() else {
            return Ok(None);
        };
        let lane = self.uses_upload_lane(device);
        let sub = device.submit_pass_recording(rec, (lane, lane && open.dispatched))?;
        if !lane {
            self.ring.submitted(sub);
        }
        for slot in open.reads.drain(..) {
            self.pool.read_by[slot as usize] = sub;
        }
        open.dispatched = false;
        Ok(Some(sub))
    }

    /// Records and submits every step of the frame; returns the last
    /// submission.
    pub(super) fn record_passes(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        stats: &mut FrameStats,
    ) -> Result<Submission> {
        let mut open = Open::default();
        let result = self.record_frame(device, work, &mut open, stats);
        if let Some(rec) = open.rec.take() {
            device.abandon_recording(rec);
        }
        result
    }

    fn record_frame(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        open: &mut Open,
        stats: &mut FrameStats,
    ) -> Result<Submission> {
        self.record_step(device, work, open, Step::Start)?;
        let last_pass = work.sets.len() - 1;
        let lane = self.uses_upload_lane(device);
        // Per pass: the submission that holds it (`None` while it is in
        // the open commands), and which liveness region holds the rays'
        // state after it (a left-out pass changes nothing).
        let mut pass_sub: Vec<Option<Submission>> = Vec::with_capacity(work.sets.len());
        let mut live_after: Vec<Option<usize>> = Vec::with_capacity(work.sets.len());
        let mut recorded = false;
        for p in 0..work.sets.len() {
            crate::fault::at_pass(p);
            let uploads: &[(usize, u32)] = work.assignments.get(p).map_or(&[], |a| &a.uploads);
            // The rays' state two passes back, when the GPU already has it
            // (nothing waits for it): no ray alive then reaches this
            // batch's rectangle, so its bricks are neither uploaded nor
            // sampled.
            if p >= 2
                && p < last_pass
                && self.no_live_ray(device, work.rects[p], pass_sub[p - 2], live_after[p - 2])?
            {
                for &(tile, _) in uploads {
                    let record = self.readers.take(tile)?;
                    self.readers.recycle(record);
                    self.pool.residency.forget(tile);
                }
                stats.batches_left_out += 1;
                stats.uploads_left_out += uploads.len();
                // No liveness runs after a left-out pass: the next pass's
                // ray cast is turned on from here (before its submission)
                // unless the same bits show no live ray for it either.
                self.slots[self.cur].left_out(p);
                if let Some(&rect) = work.rects.get(p + 1) {
                    if !self.no_live_ray(device, rect, pass_sub[p - 2], live_after[p - 2])? {
                        self.slots[self.cur].dispatch_on(p + 1, rect)?;
                    }
                }
                pass_sub.push(pass_sub[p - 1]);
                live_after.push(live_after[p - 1]);
                continue;
            }
            let flushed =
                self.record_pass_steps(device, work, open, (p, !recorded), (uploads, lane), stats)?;
            recorded = true;
            // A submission made while recording this pass holds the
            // earlier passes.
            if let Some(sub) = flushed {
                for s in pass_sub.iter_mut().filter(|s| s.is_none()) {
                    *s = Some(sub);
                }
            }
            pass_sub.push(None);
            live_after.push((p < last_pass).then_some(p));
        }
        self.record_step(device, work, open, Step::Readback)?;
        self.submit_open(device, open)?
            .ok_or_else(|| Error::Unsupported("a frame without commands".into()))
    }

    /// Stages pass `p`'s `uploads` and records their copies (on the lane,
    /// or inline before the pass's dispatch) and the pass; submits the
    /// open commands first only when the staging ring needs chunks they
    /// copy from, or lane copies overwrite slots they sample. Returns the
    /// last such submission.
    fn record_pass_steps(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        open: &mut Open,
        (p, first): (usize, bool),
        (uploads, lane): (&[(usize, u32)], bool),
        stats: &mut FrameStats,
    ) -> Result<Option<Submission>> {
        let mut flushed = None;
        let mut rest = uploads;
        let mut first = first;
        loop {
            if !lane && !rest.is_empty() && self.ring.open_chunks() == self.ring.chunks() {
                // Every chunk holds a copy not submitted yet.
                flushed = self.submit_open(device, open)?.or(flushed);
            }
            let room = match lane {
                true => self.ring.chunks(),
                false => self.ring.chunks() - self.ring.open_chunks(),
            };
            let (group, next) = rest.split_at(room.min(rest.len()));
            rest = next;
            let mut copies = self.stage(device, group, stats)?;
            let dispatch = rest.is_empty();
            if lane && !copies.is_empty() {
                // The open commands go first: the copies wait for the
                // passes that sampled their slots, and nothing recorded
                // before them waits for the copies.
                flushed = self.submit_open(device, open)?.or(flushed);
                // The copies overwrite slots that earlier passes (or
                // frames) sampled: after the last of them.
                let after = group
                    .iter()
                    .map(|&(_, slot)| self.pool.read_by[slot as usize])
                    .max()
                    .unwrap_or(Submission(0));
                let step = Step::LaneCopies {
                    copies: &copies,
                    after,
                };
                if let Some(up) = self.record_step(device, work, open, step)? {
                    self.ring.submitted_upload(up);
                }
                copies.clear();
                if !dispatch {
                    continue;
                }
            }
            let step = Step::Pass {
                p,
                copies: &copies,
                dispatch,
                first,
            };
            self.record_step(device, work, open, step)?;
            first = false;
            if dispatch {
                return Ok(flushed);
            }
        }
    }

    /// Converts the records of `group` into staging chunks and returns the
    /// copies into their slots.
    fn stage(
        &mut self,
        device: &Device,
        group: &[(usize, u32)],
        stats: &mut FrameStats,
    ) -> Result<Vec<SlotCopy>> {
        let stage_start = Instant::now();
        let mut copies = Vec::with_capacity(group.len());
        for &(tile, slot) in group {
            let record = self.readers.take(tile)?;
            let (offset, dst) = self.ring.acquire(device)?;
            let r = to_texels(self.layout.voxel, &self.format, &record, dst);
            self.readers.recycle(record);
            r?;
            copies.push(self.pool.slot_copy(slot, offset));
        }
        let waited = self.ring.take_wait_s() * 1e3;
        stats.staging_wait_ms += waited;
        stats.stage_ms += stage_start.elapsed().as_secs_f64() * 1e3 - waited;
        Ok(copies)
    }

    /// True when the liveness bitmap `region` (written by submission
    /// `after`, already complete: nothing waits here) has no live ray in a
    /// cell that `rect` touches. Unknown (not submitted or not complete,
    /// or no bitmap yet) counts as live.
    fn no_live_ray(
        &self,
        device: &Device,
        rect: [u32; 4],
        after: Option<Submission>,
        region: Option<usize>,
    ) -> Result<bool> {
        let (Some(region), Some(after), Some(t)) = (region, after, self.targets.as_ref()) else {
            return Ok(false);
        };
        if device.completed()? < after.0 {
            return Ok(false);
        }
        self.slots[self.cur].no_live_ray(t.size, rect, region)
    }
}

impl Recorder<'_> {
    /// Resets the timers and clears the accumulation (0), the resume image
    /// (not started) and the counters.
    fn start(&mut self, cmd: vk::CommandBuffer) -> Result<()> {
        let device = self.device;
        if let Some(p) = self.profiler.as_mut() {
            p.reset(device, cmd);
        }
        let t = self.targets;
        let (accum, resume) = (t.accum.raw, t.resume.raw);
        // The previous frame wrote and read these targets.
        for image in [accum, resume] {
            sync::discard_to_general(
                device,
                cmd,
                image,
                sync::PREVIOUS_FRAME,
                sync::TRANSFER_WRITE,
            );
        }
        sync::memory(device, cmd, sync::PREVIOUS_FRAME, sync::TRANSFER_WRITE);
        let zero = vk::ClearColorValue { float32: [0.0; 4] };
        let start = vk::ClearColorValue {
            uint32: [page::RAY_START; 4],
        };
        let range = [crate::memory::color_range()];
        let general = vk::ImageLayout::GENERAL;
        // SAFETY: recording; both images are in GENERAL and live.
        unsafe {
            device
                .raw
                .cmd_clear_color_image(cmd, accum, general, &zero, &range);
            device
                .raw
                .cmd_clear_color_image(cmd, resume, general, &start, &range);
            device
                .raw
                .cmd_fill_buffer(cmd, t.counters.raw, 0, vk::WHOLE_SIZE, 0);
        }
        sync::general_image(device, cmd, accum, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
        sync::general_image(device, cmd, resume, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
        Ok(())
    }

    /// Copies staged bricks into their atlas slots, after `earlier` (what
    /// last touched those slots on this queue).
    fn copies(&self, cmd: vk::CommandBuffer, copies: &[SlotCopy], earlier: sync::Scope) {
        record_copies(self.device, cmd, (self.staging, self.pool), copies, earlier);
    }

    /// Pass `p`: inline `copies`, then (when `dispatch`) gradients of the
    /// new bricks, the ray cast and the liveness of its rays.
    fn pass(
        &mut self,
        cmd: vk::CommandBuffer,
        p: usize,
        copies: &[SlotCopy],
        dispatch: bool,
        first: bool,
    ) -> Result<()> {
        let device = self.device;
        if !copies.is_empty() {
            let (staging, pool) = (self.staging, self.pool);
            Profiler::scoped(self.profiler, device, cmd, "uploads", || {
                // Earlier passes sampled these slots: their reads finish
                // before the copies overwrite them.
                record_copies(device, cmd, (staging, pool), copies, sync::COMPUTE_READ);
                for a in &pool.atlases {
                    sync::general_image(
                        device,
                        cmd,
                        a.raw,
                        sync::TRANSFER_WRITE,
                        sync::COMPUTE_READ,
                    );
                }
            });
        }
        if !dispatch {
            return Ok(());
        }
        self.gradients(cmd, p)?;
        if !first {
            // The previous pass's rays are read and extended, and the
            // liveness before this pass decided its groups.
            let t = self.targets;
            sync::general_image(device, cmd, t.accum.raw, sync::COMPUTE_RW, sync::COMPUTE_RW);
            sync::general_image(
                device,
                cmd,
                t.resume.raw,
                sync::COMPUTE_RW,
                sync::COMPUTE_RW,
            );
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
        }
        let (pipeline, set) = (self.pipeline, self.work.sets[p]);
        let args = (&self.host.dispatch, p as u64 * 16);
        Profiler::scoped(self.profiler, device, cmd, "raycast pass", || {
            BrickedPass::record_indirect(device, cmd, pipeline, set, args);
        });
        if p < self.work.sets.len() - 1 {
            self.liveness(cmd, p)?;
        }
        Ok(())
    }

    /// Gradients of the bricks pass `p` uploaded, when they are precomputed.
    fn gradients(&mut self, cmd: vk::CommandBuffer, p: usize) -> Result<()> {
        let (device, pool, host) = (self.device, self.pool, self.host);
        let Some((off, list)) = self.work.grad_lists.get(p) else {
            return Ok(());
        };
        if list.is_empty() || pool.gradients.is_empty() {
            return Ok(());
        }
        // Earlier passes sampled the slots being rewritten; the ray cast
        // reads the result.
        for g in &pool.gradients {
            sync::general_image(device, cmd, g.raw, sync::COMPUTE_READ, sync::COMPUTE_RW);
        }
        let (pass, pools) = (self.pass, self.work.pools);
        Profiler::scoped(self.profiler, device, cmd, "gradients", || {
            pass.record_gradients(
                device,
                cmd,
                &host.bricks,
                (&pool.atlases, &pool.gradients),
                &host.grad_slots,
                *off,
                list.len() as u32,
                pool.side,
                &mut pools.borrow_mut(),
            )
        })?;
        for g in &pool.gradients {
            sync::general_image(device, cmd, g.raw, sync::COMPUTE_RW, sync::COMPUTE_READ);
        }
        Ok(())
    }

    /// Which cells still hold live rays after pass `p`: whether pass
    /// `p + 1` runs (its indirect dispatch), and the host's decision two
    /// passes on when the bits are back by then.
    fn liveness(&mut self, cmd: vk::CommandBuffer, p: usize) -> Result<()> {
        let (device, t) = (self.device, self.targets);
        let (live_stride, live_words) = live_layout(t.size);
        sync::general_image(
            device,
            cmd,
            t.resume.raw,
            sync::COMPUTE_RW,
            sync::COMPUTE_READ,
        );
        let (pass, host, pools) = (self.pass, self.host, self.work.pools);
        let next = (&host.pages, (p as u64 + 1) * PASS_HEADER);
        Profiler::scoped(self.profiler, device, cmd, "liveness", || {
            pass.record_liveness(
                device,
                cmd,
                &t.resume,
                &host.live,
                p as u64 * live_stride,
                live_words,
                t.size,
                (next, &host.dispatch),
                &mut pools.borrow_mut(),
            )
        })?;
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::HOST_READ);
        Ok(())
    }

    /// Copies the accumulation (or, for a region, its rectangle into the
    /// region's image) and the counters into frame slot `slot`'s readback.
    fn readback(&self, cmd: vk::CommandBuffer, slot: usize) {
        let (device, t) = (self.device, self.targets);
        let (accum, counters, readback) = (t.accum.raw, t.counters.raw, t.readback[slot].raw);
        let (w, h) = t.size;
        let pixel_bytes = u64::from(w) * u64::from(h) * 16;
        let counts = vk::BufferCopy::default()
            .dst_offset(pixel_bytes)
            .size(counter_bytes(h));
        sync::general_image(device, cmd, accum, sync::COMPUTE_RW, sync::TRANSFER_READ);
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
        let general = vk::ImageLayout::GENERAL;
        if let Some((dst, r)) = self.work.into {
            // A new image: nothing to wait for; the compositor reads it.
            sync::discard_to_general(device, cmd, dst, sync::NONE, sync::TRANSFER_WRITE);
            let copy = crate::memory::rect_copy(r);
            // SAFETY: recording; the rectangle lies inside both images.
            unsafe {
                device
                    .raw
                    .cmd_copy_image(cmd, accum, general, dst, general, &[copy]);
                device
                    .raw
                    .cmd_copy_buffer(cmd, counters, readback, &[counts]);
            }
            sync::general_image(device, cmd, dst, sync::TRANSFER_WRITE, sync::COMPUTE_READ);
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
            return;
        }
        let region = crate::memory::whole_image_copy(w, h);
        device.count_image_readback(pixel_bytes);
        // SAFETY: recording; sizes match the targets.
        unsafe {
            device
                .raw
                .cmd_copy_image_to_buffer(cmd, accum, general, readback, &[region]);
            device
                .raw
                .cmd_copy_buffer(cmd, counters, readback, &[counts]);
        }
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
    }
}

/// Records the copies of staged bricks into their atlas slots, after
/// `earlier` (what last touched those slots on this queue).
pub(crate) fn record_copies(
    device: &Device,
    cmd: vk::CommandBuffer,
    (staging, pool): (vk::Buffer, &BrickPool),
    copies: &[SlotCopy],
    earlier: sync::Scope,
) {
    for (a, atlas) in pool.atlases.iter().enumerate() {
        let mine: Vec<vk::BufferImageCopy> =
            copies.iter().filter(|c| c.0 == a).map(|c| c.1).collect();
        if mine.is_empty() {
            continue;
        }
        sync::general_image(device, cmd, atlas.raw, earlier, sync::TRANSFER_WRITE);
        // SAFETY: recording; staging holds the converted records at the
        // copies' offsets, and the slots lie inside this atlas.
        unsafe {
            device.raw.cmd_copy_buffer_to_image(
                cmd,
                staging,
                atlas.raw,
                vk::ImageLayout::GENERAL,
                &mine,
            )
        };
    }
}

/// A staged brick's copy into its slot, and the atlas that holds the slot.
pub(crate) type SlotCopy = (usize, vk::BufferImageCopy);
