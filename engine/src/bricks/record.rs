//! Recording and submitting one frame's passes: per pass, stage and copy
//! the batch's missing bricks, precompute their gradients when asked, and
//! dispatch the ray cast over the batch's screen rectangle; then read the
//! accumulation and the counters back. Every barrier names its hazard.

use super::options::FrameStats;
use super::pass::{BrickedPass, Variant};
use super::renderer::BrickRenderer;
use super::stream::to_texels;
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::color_layers;
use crate::profiler::Profiler;
use crate::renderer::Rendered;
use crate::sync;
use ash::vk;
use flexblock_raytrace::Image;
use flexblock_shaders::{page, LIVE_CELL};
use std::time::Instant;

/// What the passes of one frame use, decided before recording.
#[derive(Clone, Copy, Debug)]
pub(super) struct FrameWork<'a> {
    pub variant: Variant,
    pub assignments: &'a [super::pool::Assignment],
    /// One descriptor set per pass, from `pool`.
    pub sets: &'a [vk::DescriptorSet],
    /// Each pass's screen rectangle.
    pub rects: &'a [[u32; 4]],
    /// Each pass's gradient slot list and its offset (see `gradient_lists`).
    pub grad_lists: &'a [(u64, Vec<u32>)],
    pub pool: vk::DescriptorPool,
    /// A region render: the image its rectangle of the accumulation is
    /// copied into (instead of reading the whole image back).
    pub into: Option<(vk::Image, [u32; 4])>,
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

impl BrickRenderer {
    /// Records and submits every pass; returns the last submission.
    pub(super) fn record_passes(
        &mut self,
        device: &Device,
        work: &FrameWork<'_>,
        stats: &mut FrameStats,
    ) -> Result<Submission> {
        let FrameWork {
            variant,
            assignments,
            sets,
            rects,
            grad_lists,
            pool: dpool,
            into,
        } = *work;
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("bricked targets missing".into()));
        };
        let (accum, resume, counters) = (t.accum.raw, t.resume.raw, t.counters.raw);
        let (resume_image, size) = (&t.resume, t.size);
        let (live_stride, live_words) = Self::live_layout(size);
        let atlas = self.pool.atlas.raw;
        let pipeline = self.pass.get(variant)?;
        // Clear the accumulation (0), resume (not started) and counters.
        let profiler = &mut self.profilers[self.cur];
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
        let last_pass = sets.len() - 1;
        let lane = self.uses_upload_lane(device);
        // Per pass: its last submission, and which liveness region holds
        // the rays' state after it (a left-out pass changes nothing).
        let mut pass_sub: Vec<Submission> = Vec::with_capacity(sets.len());
        let mut live_after: Vec<Option<usize>> = Vec::with_capacity(sets.len());
        for (p, &set) in sets.iter().enumerate() {
            let uploads: &[(usize, u32)] = assignments.get(p).map_or(&[], |a| &a.uploads);
            // The host stays at most two passes ahead of the GPU: the GPU
            // always has the previous pass queued, and the rays' state two
            // passes back is known.
            if p >= 2 && device.completed()? < pass_sub[p - 2].0 {
                let t = Instant::now();
                device.wait(pass_sub[p - 2])?;
                stats.staging_wait_ms += t.elapsed().as_secs_f64() * 1e3;
            }
            if p >= 2
                && p < last_pass
                && self.no_live_ray(device, rects[p], pass_sub[p - 2], live_after[p - 2])?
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
                if lane && !copies.is_empty() {
                    // The copies overwrite slots that earlier passes (or
                    // frames) sampled: wait for the last of them.
                    let after = group
                        .iter()
                        .map(|&(_, slot)| self.pool.read_by[slot as usize])
                        .max()
                        .unwrap_or(Submission(0));
                    let up = device.submit_upload("brick uploads (lane)", after, |cmd| {
                        // After earlier lane copies (other slots, or this
                        // slot before a pass that has since been waited for).
                        let earlier = sync::TRANSFER_WRITE;
                        record_copies(device, cmd, (staging, atlas), &copies, earlier);
                        Ok(())
                    })?;
                    self.ring.submitted_upload(up);
                    copies.clear();
                    if !dispatch {
                        continue;
                    }
                }
                let profiler = &mut self.profilers[self.cur];
                let (pass, pool, host) = (&self.pass, &self.pool, &self.slots[self.cur]);
                let name = if dispatch {
                    "bricked pass"
                } else {
                    "brick uploads"
                };
                // On the lane, a pass waits for every copy so far: its own
                // batch's, and those of earlier passes and frames that
                // uploaded the bricks it finds resident.
                let sync = crate::device::SubmitSync {
                    after_uploads: lane,
                    signal_for_uploads: lane && dispatch,
                    ..Default::default()
                };
                let sub = device.submit_synced(name, sync, |cmd| {
                    if !copies.is_empty() {
                        Profiler::scoped(profiler, device, cmd, "uploads", || {
                            // Earlier passes sampled these slots: their reads
                            // finish before the copies overwrite them.
                            let earlier = sync::COMPUTE_READ;
                            record_copies(device, cmd, (staging, atlas), &copies, earlier);
                            sync::general_image(
                                device,
                                cmd,
                                atlas,
                                sync::TRANSFER_WRITE,
                                sync::COMPUTE_READ,
                            );
                        });
                    }
                    if dispatch {
                        if let (Some(grads), Some((off, list))) =
                            (pool.gradients.as_ref(), grad_lists.get(p))
                        {
                            if !list.is_empty() {
                                // Earlier passes sampled the slots being
                                // rewritten; the ray cast reads the result.
                                sync::general_image(
                                    device,
                                    cmd,
                                    grads.raw,
                                    sync::COMPUTE_READ,
                                    sync::COMPUTE_RW,
                                );
                                Profiler::scoped(profiler, device, cmd, "gradients", || {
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
                                        dpool,
                                    )
                                })?;
                                sync::general_image(
                                    device,
                                    cmd,
                                    grads.raw,
                                    sync::COMPUTE_RW,
                                    sync::COMPUTE_READ,
                                );
                            }
                        }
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
                        Profiler::scoped(profiler, device, cmd, "raycast pass", || {
                            BrickedPass::record(device, cmd, pipeline, set, rects[p]);
                        });
                        if p < last_pass {
                            // Which cells still hold live rays, for the
                            // decision two passes on.
                            sync::general_image(
                                device,
                                cmd,
                                resume_image.raw,
                                sync::COMPUTE_RW,
                                sync::COMPUTE_READ,
                            );
                            Profiler::scoped(profiler, device, cmd, "liveness", || {
                                pass.record_liveness(
                                    device,
                                    cmd,
                                    resume_image,
                                    &host.live,
                                    p as u64 * live_stride,
                                    live_words,
                                    size,
                                    dpool,
                                )
                            })?;
                            sync::memory(device, cmd, sync::COMPUTE_RW, sync::HOST_READ);
                        }
                    }
                    Ok(())
                })?;
                if !lane {
                    self.ring.submitted(sub);
                }
                first = false;
                if dispatch {
                    if let Some(a) = assignments.get(p) {
                        for &(_, slot) in &a.slots {
                            self.pool.read_by[slot as usize] = sub;
                        }
                    }
                    pass_sub.push(sub);
                    live_after.push((p < last_pass).then_some(p));
                    break;
                }
            }
        }
        // Read back the accumulation and the counters.
        let (readback, (w, h)) = (t.readback[self.cur].raw, t.size);
        device.submit("bricked readback", |cmd| {
            sync::general_image(device, cmd, accum, sync::COMPUTE_RW, sync::TRANSFER_READ);
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
            if let Some((dst, r)) = into {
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
                let counts = vk::BufferCopy::default()
                    .dst_offset(u64::from(w) * u64::from(h) * 16)
                    .size(16 + u64::from(h) * 4);
                // SAFETY: recording; the rectangle lies inside both images.
                unsafe {
                    device.raw.cmd_copy_image(
                        cmd,
                        accum,
                        vk::ImageLayout::GENERAL,
                        dst,
                        vk::ImageLayout::GENERAL,
                        &[copy],
                    );
                    device
                        .raw
                        .cmd_copy_buffer(cmd, counters, readback, &[counts]);
                }
                sync::general_image(device, cmd, dst, sync::TRANSFER_WRITE, sync::COMPUTE_READ);
                sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
                return Ok(());
            }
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

    /// Bytes per pass and words of one liveness bitmap for an image of `size`.
    pub(super) fn live_layout(size: (u32, u32)) -> (u64, u64) {
        let cells = u64::from(size.0.div_ceil(LIVE_CELL)) * u64::from(size.1.div_ceil(LIVE_CELL));
        let words = cells.div_ceil(32);
        ((words * 4).next_multiple_of(256), words)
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
        let Some(region) = region else {
            return Ok(false);
        };
        if device.completed()? < after.0 {
            return Ok(false);
        }
        let Some(t) = self.targets.as_ref() else {
            return Ok(false);
        };
        let (stride, words) = Self::live_layout(t.size);
        let mem = self.slots[self.cur]
            .live
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("liveness bitmaps are not host-visible".into()))?;
        let at = region * stride as usize;
        let bits: &[u32] = bytemuck::cast_slice(&mem[at..at + words as usize * 4]);
        let cells_x = t.size.0.div_ceil(LIVE_CELL);
        let (x0, y0) = (rect[0] / LIVE_CELL, rect[1] / LIVE_CELL);
        let (x1, y1) = (rect[2].div_ceil(LIVE_CELL), rect[3].div_ceil(LIVE_CELL));
        for cy in y0..y1 {
            for cx in x0..x1 {
                let c = (cy * cells_x + cx) as usize;
                if bits[c / 32] >> (c % 32) & 1 == 1 {
                    return Ok(false);
                }
            }
        }
        Ok(true)
    }

    /// The image and counters frame-in-flight `slot` copied back.
    pub(super) fn read_back(
        &self,
        slot: usize,
        (width, height): (u32, u32),
        start: Instant,
        pixels: bool,
    ) -> Result<(Rendered, u64, u32)> {
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("bricked targets missing".into()));
        };
        let bytes = t.readback[slot]
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
        let (w, h) = t.size;
        let n = w as usize * h as usize;
        let pixels: Vec<[f32; 4]> = if pixels {
            bytemuck::cast_slice::<u8, [f32; 4]>(&bytes[..n * 16]).to_vec()
        } else {
            Vec::new()
        };
        let counters: &[u32] = bytemuck::cast_slice(&bytes[n * 16..n * 16 + 16 + h as usize * 4]);
        let samples = counters[4..].iter().map(|&c| u64::from(c)).sum();
        let image = Image {
            width,
            height,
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
}
