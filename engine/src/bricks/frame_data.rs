//! The host-written data of one frame: parameters, the transfer-function
//! table, block skip bits, one page table per pass with its screen
//! rectangle, and the gradient slot lists. Written only after the previous
//! frame that read them has completed (checked on the timeline).

use super::region::Region;
use super::renderer::BrickRenderer;
use super::schedule::{
    block_skip_bits, macro_skip_bits, Classifier, FramePlan, TfTable, TileClass,
};
use super::screen::{box_rect, intersect, tile_world_box, union};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc};
use crate::raycast::{frame_params, tf_points, write_mapped};
use crate::renderer::Frame;
use flexblock_shaders::{page, BrickParams};

impl BrickRenderer {
    pub(super) fn page_stride(&self) -> u64 {
        let bytes = 16 + self.layout.tile_count() as u64 * 8;
        bytes.next_multiple_of(256)
    }

    /// Screen rectangle of each batch within `within` (the image, or a
    /// region's rectangle), then `within` itself (the final pass).
    pub(super) fn pass_rects(
        &self,
        plan: &FramePlan,
        rays: &flexblock_raytrace::RayGenerator,
        within: [u32; 4],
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
            .map(|r| intersect(r, within))
            .collect();
        rects.push(within);
        rects
    }

    #[allow(
        clippy::too_many_arguments,
        reason = "the pieces of one frame's host data"
    )]
    pub(super) fn write_frame_buffers(
        &mut self,
        device: &Device,
        frame: &Frame<'_>,
        plan: &FramePlan,
        assignments: &[super::pool::Assignment],
        batch_of: &[usize],
        rects: &[[u32; 4]],
        grad_lists: &[(u64, Vec<u32>)],
        table: Option<&TfTable>,
        (cut, region): (&[bool], Option<&Region>),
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
        write_mapped(
            &mut self.slots[self.cur].params,
            bytemuck::bytes_of(&params),
        )?;
        write_mapped(
            &mut self.slots[self.cur].tf,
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
            blocks: [
                g[0],
                g[1],
                g[2],
                table.map_or(0, |t| t.entries.len() as u32),
            ],
            extent: [extent[0], extent[1], extent[2], 0.0],
            table: [
                table.map_or(0.0, |t| t.v0),
                table.map_or(0.0, |t| t.per_unit),
                0.0,
                0.0,
            ],
        };
        write_mapped(&mut self.slots[self.cur].bricks, bytemuck::bytes_of(&bp))?;
        if let Some(t) = table {
            grow(
                device,
                &mut self.slots[self.cur].table,
                t.entries.len() as u64 * 16,
                "transfer-function table",
            )?;
            write_mapped(
                &mut self.slots[self.cur].table,
                bytemuck::cast_slice(&t.entries),
            )?;
        }
        if self.pool.gradients.is_some() {
            let bytes: u64 = grad_lists
                .iter()
                .map(|(o, l)| o + l.len() as u64 * 4)
                .max()
                .unwrap_or(0);
            grow(
                device,
                &mut self.slots[self.cur].grad_slots,
                bytes.max(4),
                "gradient slot lists",
            )?;
            let mem = self.slots[self.cur]
                .grad_slots
                .allocation
                .mapped_slice_mut()
                .ok_or_else(|| {
                    Error::Unsupported("gradient slot lists are not host-visible".into())
                })?;
            for (off, list) in grad_lists {
                let at = *off as usize;
                mem[at..at + list.len() * 4].copy_from_slice(bytemuck::cast_slice(list));
            }
        }
        let classifier = match table {
            Some(t) => Classifier::Table(t),
            None => Classifier::Exact(frame.tf),
        };
        let bits = block_skip_bits(
            ranges,
            classifier,
            if self.block_skipping() {
                &plan.order
            } else {
                &[]
            },
        );
        grow(
            device,
            &mut self.slots[self.cur].bits,
            bits.len() as u64 * 4,
            "block skip bits",
        )?;
        write_mapped(&mut self.slots[self.cur].bits, bytemuck::cast_slice(&bits))?;

        // One page table per pass (+ the final pass), each after a header
        // holding the pass's screen rectangle.
        let macro_bits = macro_skip_bits(&self.layout, &plan.classes);
        grow(
            device,
            &mut self.slots[self.cur].macro_bits,
            macro_bits.len() as u64 * 4,
            "macro skip bits",
        )?;
        write_mapped(
            &mut self.slots[self.cur].macro_bits,
            bytemuck::cast_slice(&macro_bits),
        )?;
        // Liveness bitmaps, one region per pass, zeroed (the previous frame,
        // which last wrote them, has completed).
        let (live_stride, _) = Self::live_layout((frame.width, frame.height));
        let live_bytes = live_stride * (plan.batches.len() as u64 + 1);
        grow(
            device,
            &mut self.slots[self.cur].live,
            live_bytes,
            "liveness bitmaps",
        )?;
        self.slots[self.cur]
            .live
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("liveness bitmaps are not host-visible".into()))?
            [..live_bytes as usize]
            .fill(0);
        // The region's boxes (none: no tile is cut, so none is read).
        let boxes = region.map_or(Vec::new(), |r| r.gpu_boxes(self.layout.dims));
        let mut words: Vec<[f32; 4]> = vec![[0.0; 4]];
        words[0][0] = f32::from_bits(boxes.len() as u32 / 2);
        words.extend(boxes);
        grow(
            device,
            &mut self.slots[self.cur].region,
            words.len() as u64 * 16,
            "render region",
        )?;
        write_mapped(
            &mut self.slots[self.cur].region,
            bytemuck::cast_slice(&words),
        )?;
        let stride = self.page_stride();
        let passes = plan.batches.len() + 1;
        grow(
            device,
            &mut self.slots[self.cur].pages,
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
        let mem = self.slots[self.cur]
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
            for (entry, _) in table.iter_mut().zip(cut).filter(|(_, &c)| c) {
                entry[0] |= page::CUT;
            }
        }
        Ok(())
    }

    /// Per pass: the byte offset (aligned for a storage-buffer binding) and
    /// the slots of the bricks it uploads.
    pub(super) fn gradient_lists(
        &self,
        assignments: &[super::pool::Assignment],
    ) -> Vec<(u64, Vec<u32>)> {
        let align = 256u64;
        let mut at = 0u64;
        assignments
            .iter()
            .map(|a| {
                let list: Vec<u32> = a.uploads.iter().map(|&(_, s)| s).collect();
                let off = at;
                at = (at + list.len() as u64 * 4).next_multiple_of(align);
                (off, list)
            })
            .collect()
    }
}

/// Replaces host-visible `buffer` by a larger one when it holds fewer than
/// `size` bytes (the old one is released after the last submission).
pub(super) fn grow(device: &Device, buffer: &mut Buffer, size: u64, name: &str) -> Result<()> {
    if buffer.desc.size >= size {
        return Ok(());
    }
    let desc = BufferDesc {
        size: size.next_power_of_two(),
        ..buffer.desc
    };
    let new = device.create_buffer(name, desc)?;
    let old = std::mem::replace(buffer, new);
    device.release_buffer_after(old, device.last_submission());
    Ok(())
}
