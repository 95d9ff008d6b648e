//! Recording one frame's GPU work as a list of steps ([`Step`]): the
//! frame's start (targets cleared), per pass the copies of its missing
//! bricks (inline, or on the upload lane) and its dispatches (gradients of
//! the new bricks, the ray cast over the batch's screen rectangle, the
//! liveness of its rays), and the readback. Each step records into one
//! command buffer; [`BrickRenderer::submit_step`] is the one place a frame
//! submits. Every barrier names its hazard.

use super::descriptors::FramePools;
use super::frame_data::{live_layout, FrameBuffers};
use super::options::FrameStats;
use super::pass::{BrickedPass, Variant};
use super::pool::{Assignment, BrickPool};
use super::renderer::BrickRenderer;
use super::stream::to_texels;
use super::targets::{counter_bytes, Targets};
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::color_layers;
use crate::pipeline::ComputePipeline;
use crate::profiler::Profiler;
use crate::sync;
use crate::Wait;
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

/// One submission of a frame.
#[derive(Clone, Copy, Debug)]
pub(super) enum Step<'a> {
    /// Timers reset, accumulation, resume image and counters cleared.
    Start,
    /// Staged bricks copied on the upload lane, after `after` (the passes
    /// that last sampled the slots they overwrite).
    LaneCopies {
        copies: &'a [vk::BufferImageCopy],
        after: Submission,
    },
    /// Pass `p`: staged bricks copied inline (`copies`), then, when
    /// `dispatch`, its gradients, ray cast and liveness; `first` when no
    /// earlier step of the frame's passes was submitted.
    Pass {
        p: usize,
        copies: &'a [vk::BufferImageCopy],
        dispatch: bool,
        first: bool,
    },
    /// The image (or the region's rectangle) and the counters copied back.
    Readback,
}

/// Which timeline a step's submission is on.
#[derive(Clone, Copy, Debug)]
pub(super) enum Submitted {
    Compute(Submission),
    Lane(crate::lane::UploadSubmission),
}

impl Submitted {
    fn compute(self) -> Result<Submission> {
        match self {
            Self::Compute(s) => Ok(s),
            Self::Lane(_) => Err(Error::Unsupported(
                "a compute step was submitted on the upload lane".into(),
            )),
        }
    }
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
    /// Submits `step` of the frame `work` describes: the one place a frame
    /// submits (the compute queue, or the upload lane for its copies).
    pub(super) fn submit_step(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        step: Step<'_>,
    ) -> Result<Submitted> {
        let lane = self.uses_upload_lane(device);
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
        match step {
            Step::Start => device
                .submit("bricked frame start", |cmd| r.start(cmd))
                .map(Submitted::Compute),
            Step::LaneCopies { copies, after } => device
                .submit_upload("brick uploads (lane)", after, |cmd| {
                    // After earlier lane copies (other slots, or this slot
                    // before a pass that has since been waited for).
                    r.copies(cmd, copies, sync::TRANSFER_WRITE);
                    Ok(())
                })
                .map(Submitted::Lane),
            Step::Pass {
                p,
                copies,
                dispatch,
                first,
            } => {
                let name = if dispatch {
                    "bricked pass"
                } else {
                    "brick uploads"
                };
                // On the lane, a pass waits for every copy so far: its own
                // batch's, and those of earlier passes and frames that
                // uploaded the bricks it finds resident.
                device
                    .submit_pass(name, (lane, lane && dispatch), |cmd| {
                        r.pass(cmd, p, copies, dispatch, first)
                    })
                    .map(Submitted::Compute)
            }
            Step::Readback => device
                .submit("bricked readback", |cmd| {
                    r.readback(cmd, self.cur);
                    Ok(())
                })
                .map(Submitted::Compute),
        }
    }

    /// Submits every step of the frame; returns the last submission.
    pub(super) fn record_passes(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        stats: &mut FrameStats,
    ) -> Result<Submission> {
        self.submit_step(device, work, Step::Start)?;
        let last_pass = work.sets.len() - 1;
        let lane = self.uses_upload_lane(device);
        // Per pass: its last submission, and which liveness region holds
        // the rays' state after it (a left-out pass changes nothing).
        let mut pass_sub: Vec<Submission> = Vec::with_capacity(work.sets.len());
        let mut live_after: Vec<Option<usize>> = Vec::with_capacity(work.sets.len());
        for p in 0..work.sets.len() {
            let uploads: &[(usize, u32)] = work.assignments.get(p).map_or(&[], |a| &a.uploads);
            // The host stays at most two passes ahead of the GPU: the GPU
            // always has the previous pass queued, and the rays' state two
            // passes back is known.
            if p >= 2 && device.completed()? < pass_sub[p - 2].0 {
                let t = Instant::now();
                device.wait(pass_sub[p - 2], Wait::EarlierPass)?;
                stats.staging_wait_ms += t.elapsed().as_secs_f64() * 1e3;
            }
            if p >= 2
                && p < last_pass
                && self.no_live_ray(device, work.rects[p], pass_sub[p - 2], live_after[p - 2])?
            {
                // No ray alive two passes ago reaches this batch's
                // rectangle: its bricks are neither uploaded nor sampled.
                for &(tile, _) in uploads {
                    let record = self.readers.take(tile)?;
                    self.readers.recycle(record);
                    self.pool.residency.forget(tile);
                }
                stats.batches_left_out += 1;
                stats.uploads_left_out += uploads.len();
                pass_sub.push(pass_sub[p - 1]);
                live_after.push(live_after[p - 1]);
                continue;
            }
            let sub = self.submit_pass_steps(device, work, p, (uploads, lane), stats)?;
            if let Some(a) = work.assignments.get(p) {
                for &(_, slot) in &a.slots {
                    self.pool.read_by[slot as usize] = sub;
                }
            }
            pass_sub.push(sub);
            live_after.push((p < last_pass).then_some(p));
        }
        self.submit_step(device, work, Step::Readback)?.compute()
    }

    /// Stages pass `p`'s `uploads` a staging ring's worth at a time and
    /// submits their copies (on the lane, or inline before the pass's
    /// dispatch); returns the dispatch's submission.
    fn submit_pass_steps(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        p: usize,
        (uploads, lane): (&[(usize, u32)], bool),
        stats: &mut FrameStats,
    ) -> Result<Submission> {
        let mut chunks = uploads.chunks(self.ring.chunks()).peekable();
        let mut first = true;
        loop {
            let group = chunks.next().unwrap_or(&[]);
            let mut copies = self.stage(device, group, stats)?;
            let dispatch = chunks.peek().is_none();
            if lane && !copies.is_empty() {
                // The copies overwrite slots that earlier passes (or
                // frames) sampled: wait for the last of them.
                let after = group
                    .iter()
                    .map(|&(_, slot)| self.pool.read_by[slot as usize])
                    .max()
                    .unwrap_or(Submission(0));
                let step = Step::LaneCopies {
                    copies: &copies,
                    after,
                };
                if let Submitted::Lane(up) = self.submit_step(device, work, step)? {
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
                first: first && p == 0,
            };
            let sub = self.submit_step(device, work, step)?.compute()?;
            if !lane {
                self.ring.submitted(sub);
            }
            first = false;
            if dispatch {
                return Ok(sub);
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
    ) -> Result<Vec<vk::BufferImageCopy>> {
        let stage_start = Instant::now();
        let side = self.pool.side;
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
        Ok(copies)
    }

    /// True when the liveness bitmap `region` (written by submission
    /// `after`, already complete: nothing waits here) has no live ray in a
    /// cell that `rect` touches. Unknown (not complete, or no bitmap yet)
    /// counts as live.
    fn no_live_ray(
        &self,
        device: &Device,
        rect: [u32; 4],
        after: Submission,
        region: Option<usize>,
    ) -> Result<bool> {
        let (Some(region), Some(t)) = (region, self.targets.as_ref()) else {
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
    fn copies(&self, cmd: vk::CommandBuffer, copies: &[vk::BufferImageCopy], earlier: sync::Scope) {
        let to = (self.staging, self.pool.atlas.raw);
        record_copies(self.device, cmd, to, copies, earlier);
    }

    /// Pass `p`: inline `copies`, then (when `dispatch`) gradients of the
    /// new bricks, the ray cast and the liveness of its rays.
    fn pass(
        &mut self,
        cmd: vk::CommandBuffer,
        p: usize,
        copies: &[vk::BufferImageCopy],
        dispatch: bool,
        first: bool,
    ) -> Result<()> {
        let device = self.device;
        if !copies.is_empty() {
            let (staging, atlas) = (self.staging, self.pool.atlas.raw);
            Profiler::scoped(self.profiler, device, cmd, "uploads", || {
                // Earlier passes sampled these slots: their reads finish
                // before the copies overwrite them.
                record_copies(device, cmd, (staging, atlas), copies, sync::COMPUTE_READ);
                sync::general_image(device, cmd, atlas, sync::TRANSFER_WRITE, sync::COMPUTE_READ);
            });
        }
        if !dispatch {
            return Ok(());
        }
        self.gradients(cmd, p)?;
        if !first {
            // The previous pass's rays are read and extended.
            let t = self.targets;
            sync::general_image(device, cmd, t.accum.raw, sync::COMPUTE_RW, sync::COMPUTE_RW);
            sync::general_image(
                device,
                cmd,
                t.resume.raw,
                sync::COMPUTE_RW,
                sync::COMPUTE_RW,
            );
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
        }
        let (pipeline, set, rect) = (self.pipeline, self.work.sets[p], self.work.rects[p]);
        Profiler::scoped(self.profiler, device, cmd, "raycast pass", || {
            BrickedPass::record(device, cmd, pipeline, set, rect);
        });
        if p < self.work.sets.len() - 1 {
            self.liveness(cmd, p)?;
        }
        Ok(())
    }

    /// Gradients of the bricks pass `p` uploaded, when they are precomputed.
    fn gradients(&mut self, cmd: vk::CommandBuffer, p: usize) -> Result<()> {
        let (device, pool, host) = (self.device, self.pool, self.host);
        let (Some(grads), Some((off, list))) =
            (pool.gradients.as_ref(), self.work.grad_lists.get(p))
        else {
            return Ok(());
        };
        if list.is_empty() {
            return Ok(());
        }
        // Earlier passes sampled the slots being rewritten; the ray cast
        // reads the result.
        sync::general_image(device, cmd, grads.raw, sync::COMPUTE_READ, sync::COMPUTE_RW);
        let (pass, pools) = (self.pass, self.work.pools);
        Profiler::scoped(self.profiler, device, cmd, "gradients", || {
            pass.record_gradients(
                device,
                cmd,
                &host.bricks,
                &pool.atlas,
                grads,
                &host.grad_slots,
                *off,
                list.len() as u32,
                pool.side,
                &mut pools.borrow_mut(),
            )
        })?;
        sync::general_image(device, cmd, grads.raw, sync::COMPUTE_RW, sync::COMPUTE_READ);
        Ok(())
    }

    /// Which cells still hold live rays after pass `p`, for the decision
    /// two passes on.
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
        Profiler::scoped(self.profiler, device, cmd, "liveness", || {
            pass.record_liveness(
                device,
                cmd,
                &t.resume,
                &host.live,
                p as u64 * live_stride,
                live_words,
                t.size,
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
            let copy = vk::ImageCopy::default()
                .src_subresource(color_layers())
                .dst_subresource(color_layers())
                .src_offset(vk::Offset3D {
                    x: r[0] as i32,
                    y: r[1] as i32,
                    z: 0,
                })
                .extent(vk::Extent3D {
                    width: r[2] - r[0],
                    height: r[3] - r[1],
                    depth: 1,
                });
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
fn record_copies(
    device: &Device,
    cmd: vk::CommandBuffer,
    (staging, atlas): (vk::Buffer, vk::Image),
    copies: &[vk::BufferImageCopy],
    earlier: sync::Scope,
) {
    sync::general_image(device, cmd, atlas, earlier, sync::TRANSFER_WRITE);
    // SAFETY: recording; staging holds the converted records at the
    // copies' offsets, and the slots lie inside the atlas.
    unsafe {
        device
            .raw
            .cmd_copy_buffer_to_image(cmd, staging, atlas, vk::ImageLayout::GENERAL, copies)
    };
}
