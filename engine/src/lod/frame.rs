//! One level-of-detail frame: answer the previous frame's requests, read
//! and stage the chosen bricks, write the frame's parameters, record and
//! submit the updates, the ray cast and the gathering, then read back the
//! image, the counters, the used slots and the new requests.

use super::cache::{Changes, Entry, Request};
use super::gpu::{Targets, Variant, COUNTER_BYTES};
use super::{block_bits, class_of, level_tables, sync_after_previous, LodRenderer, LodStats};
use crate::bricks::record::{record_copies, SlotCopy};
use crate::bricks::schedule::{Classifier, TfTable};
use crate::bricks::stream::to_texels;
use crate::bricks::Region;
use crate::device::{Device, SubmitSync};
use crate::error::{Error, Result};
use crate::memory::{GpuImage, ImageDesc};
use crate::profiler::Profiler;
use crate::raycast::{frame_params, tf_points, write_mapped};
use crate::renderer::{fill_metadata, Frame, Rendered};
use crate::{sync, Wait};
use ash::vk;
use flexblock_raytrace::{Filter, Image};
use flexblock_shaders::{LodLevel, LodParams};
use std::collections::HashMap;
use std::time::Instant;

/// A slot and the block bits of the brick it takes.
type SlotBits = (u32, Vec<u32>);

/// Where a frame goes: the pixels rendered (`[x0, y0, x1, y1)`), the
/// image they are copied into (else read back whole), and the region of
/// the volume sampled (else all of it).
#[derive(Clone, Copy, Debug)]
struct Output<'a> {
    into: Option<vk::Image>,
    rect: [u32; 4],
    region: Option<&'a Region>,
}

impl LodRenderer {
    /// Renders `frame` in one pass from what the pool holds and waits for
    /// its image; the bricks it missed are requested for the next frame.
    pub fn render(&mut self, device: &Device, frame: &Frame<'_>) -> Result<(Rendered, LodStats)> {
        let out = Output {
            into: None,
            rect: [0, 0, frame.width, frame.height],
            region: None,
        };
        self.guarded(device, frame, out)
    }

    /// Renders the samples of `frame` inside `region` (a render node's run
    /// of cells) into a new image of the region's screen rectangle, left on
    /// the GPU for compositing (premultiplied, transparent outside the
    /// region); `None` when the region projects off screen. Its requests
    /// are the region's only.
    pub fn render_region(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        region: &Region,
    ) -> Result<Option<(GpuImage, [u32; 4], LodStats)>> {
        let rays = frame.camera.rays(frame.width, frame.height)?;
        let rect = region.screen_rect(&self.geometry, &rays);
        if rect[2] <= rect[0] || rect[3] <= rect[1] {
            return Ok(None);
        }
        let image = device.create_image(
            "lod region image",
            ImageDesc::storage_rgba32f(rect[2] - rect[0], rect[3] - rect[1]),
        )?;
        let out = Output {
            into: Some(image.raw),
            rect,
            region: Some(region),
        };
        match self.guarded(device, frame, out) {
            Ok((_, stats)) => Ok(Some((image, rect, stats))),
            Err(e) => {
                device.release_image_after(image, device.last_submission());
                Err(e)
            }
        }
    }

    /// Renders `frame` into a new image left on the GPU (for a caller
    /// that shows it without a readback: the viewer); only the figures
    /// and the requests come back to the host.
    pub fn render_on_gpu(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
    ) -> Result<(GpuImage, LodStats)> {
        let image = device.create_image(
            "lod frame image",
            ImageDesc::storage_rgba32f(frame.width, frame.height),
        )?;
        let out = Output {
            into: Some(image.raw),
            rect: [0, 0, frame.width, frame.height],
            region: None,
        };
        match self.guarded(device, frame, out) {
            Ok((_, stats)) => Ok((image, stats)),
            Err(e) => {
                device.release_image_after(image, device.last_submission());
                Err(e)
            }
        }
    }

    /// A frame (into `into` when given); a failed one leaves the renderer
    /// to start over.
    fn guarded(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        out: Output<'_>,
    ) -> Result<(Rendered, LodStats)> {
        if self.broken {
            self.start_over(device)?;
        }
        // Refusals before anything changes leave the renderer as it was.
        self.prepare(device, frame)?;
        let result = self.render_frame(device, frame, out);
        if result.is_err() {
            // What the pool and the page table hold is unknown, and staging
            // chunks may have been handed out for copies never submitted.
            self.broken = true;
            self.ring.abandon_open(device.last_submission());
        }
        result
    }

    /// Checks the frame and makes the targets for its size.
    fn prepare(&mut self, device: &Device, frame: &Frame<'_>) -> Result<()> {
        self.check(frame)?;
        let (w, h) = (frame.width, frame.height);
        let used_bytes = (self.pool.capacity() as u64).div_ceil(32) * 4;
        if self.targets.as_ref().is_none_or(|t| t.size != (w, h)) {
            if let Some(old) = self.targets.take() {
                old.release_after(device, device.last_submission());
            }
            self.targets_made += 1;
            self.targets = Some(Targets::new(device, (w, h), used_bytes, self.targets_made)?);
        }
        Ok(())
    }

    fn check(&self, frame: &Frame<'_>) -> Result<()> {
        let s = &frame.settings;
        s.validate()?;
        s.check_range(&self.geometry, frame.camera.eye)?;
        frame.tf.validate()?;
        if s.filter == Filter::Hardware {
            return Err(Error::Unsupported(
                "--lod auto samples with exact filtering (--filter exact)".into(),
            ));
        }
        Ok(())
    }

    fn render_frame(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        out: Output<'_>,
    ) -> Result<(Rendered, LodStats)> {
        let start = Instant::now();
        let counted = device.counters();
        if !self.shared_frames {
            self.frame_id += 1;
        }
        self.cache.begin_frame(self.frame_id);
        let s = frame.settings;
        let exponent0 = s.step / s.step_ref;
        let tables = self
            .options
            .tf_table
            .map(|n| level_tables(frame.tf, n, exponent0, self.levels.len()));
        let classifier = match &tables {
            Some(t) => Classifier::Table(&t[0]),
            None => Classifier::Exact(frame.tf),
        };
        let mut stats = LodStats::default();
        let changes = self.answer(frame, classifier)?;
        stats.lod_budget_limited = changes.limited;
        stats.lod_uploads = changes.uploads.len();
        stats.lod_classified = changes.classified;
        stats.lod_deferred = changes.deferred;
        stats.lod_evicted = changes.evicted;
        let rays = frame.camera.rays(frame.width, frame.height)?;
        let top = (self.levels.len() - 1) as u32;
        let bias = self.options.bias + self.extra_bias as f32;
        let bands = super::bands(&rays, self.geometry.min_spacing(), s.step, bias, top);
        stats.lod_bias = bias;
        stats.lod_band = bands.m;
        stats.lod_levels = [bands.finest, bands.coarsest];
        self.write_params(device, frame, (&bands, tables.as_deref()), out)?;
        self.write_region(device, out)?;
        let (entries, bits) = self.updates(&changes, classifier);
        stats.page_entries_written = entries.len();
        let t_stage = Instant::now();
        let copies = self.stage(device, &changes.uploads)?;
        stats.stage_ms = t_stage.elapsed().as_secs_f64() * 1e3;
        stats.lod_bytes_uploaded = changes.uploads.len() as u64 * self.ring_chunk();
        let variant = Variant {
            shading: s.shading.is_some(),
            block_skip: self.options.skipping,
            tf_table: tables.is_some(),
            atlases: self.pool.atlases.len() as u32,
            gradient: match self.options.gradient {
                crate::bricks::Gradient::Filtered => flexblock_shaders::gradient::FILTERED,
                _ => flexblock_shaders::gradient::EXACT,
            },
        };
        let update_regions = self.write_updates(device, &entries, &bits)?;
        let Some(targets) = self.targets.as_ref() else {
            return Err(Error::Unsupported("lod targets missing".into()));
        };
        self.passes
            .ensure(device, variant, &self.buffers, &self.pool, targets)?;
        let sub = self.record_and_submit(device, &copies, &update_regions, out)?;
        self.clear_requests = false;
        stats.submit_ms = start.elapsed().as_secs_f64() * 1e3;
        device.wait(sub, Wait::Readback)?;
        let rendered = self.read_back(&mut stats, start, out.into.is_none())?;
        stats.lod_bytes_wanted = stats.lod_requests * self.ring_chunk();
        if let Some(p) = &self.profiler {
            stats.gpu_ms = Some(p.read(device)?.iter().map(|t| t.ms).sum());
        }
        let now = Instant::now();
        stats.frame_ms = (now - start).as_secs_f64() * 1e3;
        let from = self.last_finish.filter(|&t| t > start).unwrap_or(start);
        stats.interval_ms = (now - from).as_secs_f64() * 1e3;
        self.last_finish = Some(now);
        stats.read_ms = self
            .readers
            .iter_mut()
            .map(|r| std::mem::take(&mut r.read_s))
            .sum::<f64>()
            * 1e3;
        stats.resident = self.cache.resident();
        stats.pool_slots = self.pool.capacity();
        stats.pool_bytes = self.pool.bytes;
        stats.device_bytes = self.pool.bytes + self.buffers.bytes();
        stats.host = device.counters().since(&counted);
        let mut rendered = rendered;
        rendered.gpu_ms = stats.gpu_ms;
        self.metadata(device, frame, &mut rendered, &stats);
        Ok((rendered, stats))
    }

    /// Bytes of one staged brick.
    fn ring_chunk(&self) -> u64 {
        (self.layout().record_voxels() * self.format.bytes) as u64
    }

    /// This frame's changes: the pinned level on the first frame, every
    /// entry again under a new transfer function, then the previous
    /// frame's requests. Raises the bias when they did not fit.
    fn answer(&mut self, frame: &Frame<'_>, classifier: Classifier<'_>) -> Result<Changes> {
        let mut out = Changes::default();
        let (levels, first, format, skipping) = (
            &self.levels,
            &self.first,
            &self.format,
            self.options.skipping,
        );
        let class = |e: u32| class_of(levels, first, format, skipping, e, classifier);
        if self.classified_under.as_ref() != Some(frame.tf) {
            if self.classified_under.is_some() {
                let ch = self.cache.reclassify(|e| class(e).0);
                out.entries.extend(ch.entries);
            }
            self.classified_under = Some(frame.tf.clone());
            // Requests made under the old function are made again.
            self.requests.clear();
        }
        if !self.pinned {
            let entries = self.first[self.pinned_level]..self.first[self.levels.len()];
            let ch = self.cache.pin(entries, class).map_err(Error::Unsupported)?;
            out.entries.extend(ch.entries);
            out.uploads.extend(ch.uploads);
            self.pinned = true;
        }
        let view = (frame.camera, frame.width, frame.height);
        if self.last_view != Some(view) {
            self.extra_bias = 0;
            self.last_view = Some(view);
        }
        let max_uploads = (self.options.stream_bytes / self.ring_chunk()).max(1) as usize;
        let mut requests = std::mem::take(&mut self.requests);
        if !self.options.wait_for_reads {
            for r in &mut self.readers {
                r.poll()?;
            }
        }
        let (wait, readers) = (self.options.wait_for_reads, &self.readers);
        let ready = |e: u32| {
            let (l, i) = Self::locate(first, e);
            wait || readers[l].is_ready(i)
        };
        let ch = self
            .cache
            .plan(&mut requests, |e| class(e).0, max_uploads, ready);
        if !ch.reading.is_empty() {
            // Read ahead for the next frames; records read for bricks no
            // longer wanted give their buffers back.
            let n = self.levels.len();
            let (mut want, mut keep) = (vec![Vec::new(); n], vec![Vec::new(); n]);
            for &e in &ch.reading {
                let (l, i) = Self::locate(first, e);
                want[l].push(i);
                keep[l].push(i);
            }
            for &(e, _) in &ch.uploads {
                let (l, i) = Self::locate(first, e);
                keep[l].push(i);
            }
            for ((r, want), keep) in self.readers.iter_mut().zip(want).zip(keep) {
                r.discard_except(&keep);
                r.want(want);
            }
        }
        if ch.limited
            && self.options.bias + (self.extra_bias as f32) < (self.levels.len() - 1) as f32
        {
            self.extra_bias += 1;
        }
        out.entries.extend(ch.entries);
        out.uploads.extend(ch.uploads);
        out.evicted += ch.evicted;
        out.classified += ch.classified;
        out.deferred += ch.deferred;
        out.limited |= ch.limited;
        Ok(out)
    }

    /// The entries to write (the last write of each) and the block bits of
    /// every slot that takes a brick (all resident ones under a new TF).
    fn updates(
        &self,
        changes: &Changes,
        classifier: Classifier<'_>,
    ) -> (Vec<(u32, Entry)>, Vec<SlotBits>) {
        let mut last: HashMap<u32, Entry> = HashMap::with_capacity(changes.entries.len());
        for &(e, x) in &changes.entries {
            last.insert(e, x);
        }
        let mut entries: Vec<(u32, Entry)> = last.into_iter().collect();
        entries.sort_unstable_by_key(|&(e, _)| e);
        let words = self.words as usize;
        let mut slots: Vec<u32> = changes.uploads.iter().map(|&(_, s)| s).collect();
        if !self.options.skipping {
            return (entries, Vec::new());
        }
        // Resident bricks whose entry was rewritten (a new TF) get new bits.
        slots.extend(entries.iter().filter_map(|&(e, _)| self.cache.slot_of(e)));
        slots.sort_unstable();
        slots.dedup();
        let bits = slots
            .into_iter()
            .filter_map(|slot| {
                let e = self.cache.entry_in(slot)?;
                let (l, i) = Self::locate(&self.first, e);
                let src = self.levels[l].as_ref();
                let t = src.layout().tile_at(i);
                Some((slot, block_bits(src, t, classifier, words)))
            })
            .collect();
        (entries, bits)
    }

    /// Reads and converts the bricks of `uploads` into staging; all but
    /// the last ring-full are copied by submissions of their own.
    fn stage(&mut self, device: &Device, uploads: &[(u32, u32)]) -> Result<Vec<SlotCopy>> {
        let mut per_level: Vec<Vec<usize>> = vec![Vec::new(); self.levels.len()];
        for &(e, _) in uploads {
            let (l, i) = Self::locate(&self.first, e);
            per_level[l].push(i);
        }
        // Without waiting, every upload's record is already held: asking
        // for them would replace the read-ahead queue of later frames.
        if self.options.wait_for_reads {
            for (r, tiles) in self.readers.iter_mut().zip(per_level) {
                if !tiles.is_empty() {
                    r.want(tiles);
                }
            }
        }
        let chunks = self.ring.chunks();
        let groups: Vec<&[(u32, u32)]> = uploads.chunks(chunks).collect();
        let mut last = Vec::new();
        for (g, group) in groups.iter().enumerate() {
            let mut copies = Vec::with_capacity(group.len());
            for &(e, slot) in group.iter() {
                let (l, i) = Self::locate(&self.first, e);
                let record = self.readers[l].take(i)?;
                let voxel = self.levels[l].layout().voxel;
                let (offset, dst) = self.ring.acquire(device)?;
                let r = to_texels(voxel, &self.format, &record, dst);
                self.readers[l].recycle(record);
                r?;
                copies.push(self.pool.slot_copy(slot, offset));
            }
            if g + 1 == groups.len() {
                last = copies;
                break;
            }
            let (staging, pool) = (self.ring.buffer.raw, &self.pool);
            let sub = device.submit("lod uploads", |cmd| {
                record_copies(device, cmd, (staging, pool), &copies, sync::COMPUTE_READ);
                Ok(())
            })?;
            self.ring.submitted(sub);
        }
        Ok(last)
    }

    /// Writes the entries and bits into the update staging; returns the
    /// copies into the page table and the slot bits.
    fn write_updates(
        &mut self,
        device: &Device,
        entries: &[(u32, Entry)],
        bits: &[SlotBits],
    ) -> Result<(Vec<vk::BufferCopy>, Vec<vk::BufferCopy>)> {
        let words = u64::from(self.words);
        let bytes = entries.len() as u64 * 8 + bits.len() as u64 * words * 4;
        self.buffers.ensure_updates(device, bytes.max(16))?;
        let mem = self
            .buffers
            .updates
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("lod updates are not host-visible".into()))?;
        let mut at = 0usize;
        let mut page_copies = Vec::with_capacity(entries.len());
        for &(e, x) in entries {
            mem[at..at + 8].copy_from_slice(bytemuck::cast_slice(&x));
            page_copies.push(
                vk::BufferCopy::default()
                    .src_offset(at as u64)
                    .dst_offset(u64::from(e) * 8)
                    .size(8),
            );
            at += 8;
        }
        let mut bit_copies = Vec::with_capacity(bits.len());
        for (slot, b) in bits {
            let n = b.len() * 4;
            mem[at..at + n].copy_from_slice(bytemuck::cast_slice(b));
            bit_copies.push(
                vk::BufferCopy::default()
                    .src_offset(at as u64)
                    .dst_offset(u64::from(*slot) * words * 4)
                    .size(n as u64),
            );
            at += n;
        }
        Ok((page_copies, bit_copies))
    }

    /// The region's boxes and the rectangle rendered.
    fn write_region(&mut self, device: &Device, out: Output<'_>) -> Result<()> {
        let boxes = out
            .region
            .map(|r| r.gpu_boxes(self.geometry.dims))
            .unwrap_or_default();
        let bytes = (boxes.len() * 16) as u64;
        self.buffers.ensure_region(device, bytes.max(16))?;
        if !boxes.is_empty() {
            write_mapped(&mut self.buffers.region, bytemuck::cast_slice(&boxes))?;
        }
        Ok(())
    }

    /// The frame's parameters: the camera's, every level's grid, the
    /// bands, the transfer function and its per-level tables.
    fn write_params(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        (bands, tables): (&super::Bands, Option<&[TfTable]>),
        out: Output<'_>,
    ) -> Result<()> {
        let s = frame.settings;
        let params = frame_params(
            &self.geometry,
            &self.format,
            &frame.camera,
            frame.tf,
            &s,
            frame.width,
            frame.height,
        )?;
        write_mapped(&mut self.buffers.params, bytemuck::bytes_of(&params))?;
        let layout = *self.layout();
        let mut lp = LodParams {
            bands: [
                bands.m,
                bands.finest,
                bands.coarsest,
                tables.map_or(0, |t| t[0].entries.len() as u32),
            ],
            atlas: [
                self.pool.grid[0],
                self.pool.grid[1],
                self.pool.grid[2],
                self.pool.side,
            ],
            bits: [
                self.words,
                layout.blocks_per_tile(),
                layout.tile,
                (self.levels.len() - 1) as u32,
            ],
            table: [
                tables.map_or(0.0, |t| t[0].v0),
                tables.map_or(0.0, |t| t[0].per_unit),
                self.pool.per_atlas() as f32,
                0.0,
            ],
            rect: out.rect,
            region: [out.region.map_or(0, |r| r.boxes().len() as u32), 0, 0, 0],
            ..Default::default()
        };
        for (l, src) in self.levels.iter().enumerate() {
            let ll = src.layout();
            let g = match l {
                0 => self.geometry,
                _ => self.geometry.coarser(l as u32, ll.dims),
            };
            let f = (1u64 << l) as f32;
            let tiles = ll.tiles();
            lp.levels[l] = LodLevel {
                dims: [ll.dims[0], ll.dims[1], ll.dims[2], self.first[l]],
                tiles: [tiles[0], tiles[1], tiles[2], 0],
                origin: [g.origin.x, g.origin.y, g.origin.z, s.step * f / s.step_ref],
                spacing: [g.spacing.x, g.spacing.y, g.spacing.z, s.step * f],
            };
        }
        // Level 0's exponent exactly as the bricked pass computes it.
        lp.levels[0].origin[3] = s.step / s.step_ref;
        write_mapped(&mut self.buffers.lod, bytemuck::bytes_of(&lp))?;
        let points = tf_points(frame.tf);
        let table: Vec<[f32; 4]> = tables
            .map(|t| t.iter().flat_map(|t| t.entries.iter().copied()).collect())
            .unwrap_or_default();
        let point_bytes = (points.len() * std::mem::size_of::<flexblock_shaders::TfPoint>()) as u64;
        self.buffers
            .ensure_tf(device, point_bytes, (table.len() * 16) as u64)?;
        write_mapped(&mut self.buffers.tf, bytemuck::cast_slice(&points))?;
        if !table.is_empty() {
            write_mapped(&mut self.buffers.tf_table, bytemuck::cast_slice(&table))?;
        }
        Ok(())
    }

    /// Records the frame (updates, uploads, ray cast, gathering,
    /// readbacks) and submits it.
    fn record_and_submit(
        &mut self,
        device: &Device,
        copies: &[SlotCopy],
        (page_copies, bit_copies): &(Vec<vk::BufferCopy>, Vec<vk::BufferCopy>),
        out: Output<'_>,
    ) -> Result<crate::device::Submission> {
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("lod targets missing".into()));
        };
        let rec = device.begin_recording("lod frame")?;
        let cmd = rec.cmd();
        let b = &self.buffers;
        let (staging, pool) = (self.ring.buffer.raw, &self.pool);
        let clear = self.clear_requests;
        let capacity = self.capacity;
        let rect_size = (out.rect[2] - out.rect[0], out.rect[3] - out.rect[1]);
        let profiler = &mut self.profiler;
        let passes = &self.passes;
        let recorded = (|| -> Result<()> {
            if let Some(p) = profiler.as_mut() {
                p.reset(device, cmd);
            }
            // The previous frame read and wrote what this one fills,
            // copies into and clears.
            sync_after_previous(device, cmd);
            // SAFETY: recording; every buffer is live and ordered above.
            unsafe {
                if clear {
                    b.record_clear_requests(device, cmd);
                }
                device
                    .raw
                    .cmd_fill_buffer(cmd, b.counters.raw, 0, vk::WHOLE_SIZE, 0);
                device
                    .raw
                    .cmd_fill_buffer(cmd, b.used.raw, 0, vk::WHOLE_SIZE, 0);
                if !page_copies.is_empty() {
                    device
                        .raw
                        .cmd_copy_buffer(cmd, b.updates.raw, b.pages.raw, page_copies);
                }
                if !bit_copies.is_empty() {
                    device
                        .raw
                        .cmd_copy_buffer(cmd, b.updates.raw, b.slot_bits.raw, bit_copies);
                }
            }
            Profiler::scoped(profiler, device, cmd, "lod uploads", || {
                record_copies(device, cmd, (staging, pool), copies, sync::COMPUTE_READ);
            });
            // Updates, uploads and clears before the ray cast reads them.
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
            for a in &pool.atlases {
                sync::general_image(device, cmd, a.raw, sync::TRANSFER_WRITE, sync::COMPUTE_READ);
            }
            // The previous frame copied the accumulation out.
            sync::discard_to_general(
                device,
                cmd,
                t.accum.raw,
                sync::TRANSFER_READ,
                sync::COMPUTE_RW,
            );
            Profiler::scoped(profiler, device, cmd, "lod ray cast", || {
                passes.record(device, cmd, rect_size, capacity)
            })?;
            record_readbacks(device, cmd, b, t, (out.into, out.rect));
            // The host reads the readback and the gathered requests.
            sync::memory(device, cmd, TRANSFER_AND_COMPUTE_WRITE, sync::HOST_READ);
            Ok(())
        })();
        if let Err(e) = recorded {
            device.abandon_recording(rec);
            return Err(e);
        }
        let sub = device.submit_recording(rec, SubmitSync::default())?;
        self.ring.submitted(sub);
        Ok(sub)
    }

    /// The image, the counters, the used slots and the new requests.
    fn read_back(
        &mut self,
        stats: &mut LodStats,
        start: Instant,
        pixels: bool,
    ) -> Result<Rendered> {
        let Some(t) = self.targets.as_ref() else {
            return Err(Error::Unsupported("lod targets missing".into()));
        };
        let bytes = t
            .readback
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
        let (w, h) = t.size;
        let n = w as usize * h as usize;
        let pixels: Vec<[f32; 4]> = match pixels {
            true => bytemuck::cast_slice::<u8, [f32; 4]>(&bytes[..n * 16]).to_vec(),
            false => Vec::new(),
        };
        let c: &[u32] = bytemuck::cast_slice(&bytes[n * 16..n * 16 + COUNTER_BYTES as usize]);
        stats.samples = u64::from(c[0]);
        stats.samples_fallback = u64::from(c[1]);
        stats.levels_sampled = c[4..4 + self.levels.len()]
            .iter()
            .map(|&v| u64::from(v))
            .collect();
        let used_at = n * 16 + COUNTER_BYTES as usize;
        let used: Vec<u32> =
            bytemuck::cast_slice(&bytes[used_at..used_at + self.pool.capacity().div_ceil(32) * 4])
                .to_vec();
        self.cache.mark_used(&used);
        let g = self
            .buffers
            .gathered
            .allocation
            .mapped_slice()
            .ok_or_else(|| Error::Unsupported("gathered requests are not host-visible".into()))?;
        let header: &[u32] = bytemuck::cast_slice(&g[..16]);
        let (made, listed) = (header[0], header[1].min(self.capacity));
        let list: &[[u32; 4]] = bytemuck::cast_slice(&g[16..16 + listed as usize * 16]);
        self.requests = list
            .iter()
            .map(|r| Request {
                entry: r[0],
                priority: r[1],
                rays: r[2],
            })
            .collect();
        stats.lod_requests = u64::from(made);
        stats.lod_requests_dropped = u64::from(made - listed);
        self.clear_requests = made > listed;
        stats.converged = made == 0;
        Ok(Rendered {
            image: Image {
                width: w,
                height: h,
                pixels,
                metadata: Default::default(),
            },
            gpu_ms: None,
            wall_ms: start.elapsed().as_secs_f64() * 1e3,
            samples: stats.samples,
        })
    }

    /// The EXR metadata of a frame: the common fields, the mode, the bias
    /// and the levels sampled.
    fn metadata(&self, device: &Device, frame: &Frame<'_>, r: &mut Rendered, stats: &LodStats) {
        let meta = &mut r.image.metadata;
        fill_metadata(
            meta,
            device,
            frame,
            stats.samples,
            stats.frame_ms,
            stats.gpu_ms,
        );
        let sampled: Vec<String> = stats.levels_sampled.iter().map(u64::to_string).collect();
        meta.set("bricks", self.levels[0].describe())
            .set("lod", "auto")
            .set("lod_bias", stats.lod_bias)
            .set("levels_sampled", sampled.join(","))
            .set("converged", stats.converged)
            .set("brick_size", self.layout().tile)
            .set("pool_slots", stats.pool_slots);
    }
}

const TRANSFER_RW: sync::Scope = (
    vk::PipelineStageFlags::TRANSFER,
    vk::AccessFlags::from_raw(
        vk::AccessFlags::TRANSFER_READ.as_raw() | vk::AccessFlags::TRANSFER_WRITE.as_raw(),
    ),
);

const TRANSFER_AND_COMPUTE_WRITE: sync::Scope = (
    vk::PipelineStageFlags::from_raw(
        vk::PipelineStageFlags::TRANSFER.as_raw() | vk::PipelineStageFlags::COMPUTE_SHADER.as_raw(),
    ),
    vk::AccessFlags::from_raw(
        vk::AccessFlags::TRANSFER_WRITE.as_raw() | vk::AccessFlags::SHADER_WRITE.as_raw(),
    ),
);

/// Records the copies of the frame's image (into `into`, or the readback),
/// its counters and used bits, after the ray cast and gathering, and the
/// reset of the request count.
fn record_readbacks(
    device: &Device,
    cmd: vk::CommandBuffer,
    b: &super::gpu::Buffers,
    t: &Targets,
    (into, rect): (Option<vk::Image>, [u32; 4]),
) {
    let size = t.size;
    // The ray cast's image and counters, the gathering's list
    // count, read and reset by transfers.
    sync::general_image(
        device,
        cmd,
        t.accum.raw,
        sync::COMPUTE_RW,
        sync::TRANSFER_READ,
    );
    sync::memory(device, cmd, sync::COMPUTE_RW, TRANSFER_RW);
    let pixel_bytes = Targets::pixel_bytes(size);
    let regions = [crate::memory::whole_image_copy(size.0, size.1)];
    if let Some(out) = into {
        // A new image: nothing to wait for; the caller reads it.
        sync::discard_to_general(device, cmd, out, sync::NONE, sync::TRANSFER_WRITE);
        let copy = crate::memory::rect_copy(rect);
        let general = vk::ImageLayout::GENERAL;
        // SAFETY: recording; the rectangle lies in the accumulation and
        // is the new image's size.
        unsafe {
            device
                .raw
                .cmd_copy_image(cmd, t.accum.raw, general, out, general, &[copy])
        };
        sync::general_image(device, cmd, out, sync::TRANSFER_WRITE, sync::COMPUTE_READ);
    } else {
        device.count_image_readback(pixel_bytes);
        // SAFETY: recording; the readback holds the image.
        unsafe {
            device.raw.cmd_copy_image_to_buffer(
                cmd,
                t.accum.raw,
                vk::ImageLayout::GENERAL,
                t.readback.raw,
                &regions,
            )
        };
    }
    // SAFETY: recording; sizes match the targets and buffers.
    unsafe {
        device.raw.cmd_fill_buffer(cmd, b.requests.raw, 0, 4, 0);
        device.raw.cmd_copy_buffer(
            cmd,
            b.counters.raw,
            t.readback.raw,
            &[vk::BufferCopy::default()
                .dst_offset(pixel_bytes)
                .size(COUNTER_BYTES)],
        );
        device.raw.cmd_copy_buffer(
            cmd,
            b.used.raw,
            t.readback.raw,
            &[vk::BufferCopy::default()
                .dst_offset(pixel_bytes + COUNTER_BYTES)
                .size(
                    b.used
                        .desc
                        .size
                        .min(t.readback.desc.size - pixel_bytes - COUNTER_BYTES),
                )],
        );
    }
}
