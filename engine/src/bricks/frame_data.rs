//! The host-written buffers of one frame in flight ([`FrameBuffers`]):
//! parameters, the transfer function and its table, block and macro skip
//! bits, one page table per pass with its screen rectangle, the liveness
//! bitmaps the GPU writes back, the gradient slot lists and the render
//! region. A frame's buffers are written only after the earlier frame that
//! read them has completed (`last_use`, checked on the timeline).

use super::planner::PlannedFrame;
use super::pool::BrickPool;
use super::schedule::{block_skip_bits, macro_skip_bits, Classifier, TfTable, TileClass};
use crate::conv::VoxelFormat;
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc};
use crate::raycast::{frame_params, tf_points, write_mapped};
use crate::renderer::Frame;
use ash::vk;
use flexblock_partition::{BlockRanges, BrickLayout};
use flexblock_raytrace::VolumeGeometry;
use flexblock_shaders::{page, BrickParams, LIVE_CELL};

/// Host-written buffers of one frame in flight.
#[derive(Debug)]
pub(super) struct FrameBuffers {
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
    /// Per pass, its ray cast's indirect dispatch (x, y, z, pad): the
    /// first and the last pass's written here, the others 0 until the
    /// liveness after the pass before finds a live ray in their rectangle.
    pub(super) dispatch: Buffer,
    /// Per pass: its dispatch is the GPU's to decide (a middle pass over
    /// pixels, recorded, not turned on by the host).
    gpu_decided: Vec<bool>,
    /// Per pass, the slots whose gradients to compute (aligned lists).
    pub(super) grad_slots: Buffer,
    /// The render's region boxes (a count, then `lo, hi` pairs).
    pub(super) region: Buffer,
    /// The last submission that read these buffers.
    pub(super) last_use: Submission,
    /// Bytes the last frame wrote into `pages` (headers and table).
    pub(super) page_bytes_written: u64,
}

/// What a frame's buffers are written from: the frame, the volume, the
/// pool and the frame's plan.
#[derive(Clone, Copy, Debug)]
pub(super) struct FrameData<'a> {
    pub frame: &'a Frame<'a>,
    pub geometry: &'a VolumeGeometry,
    pub layout: &'a BrickLayout,
    pub format: &'a VoxelFormat,
    pub ranges: &'a BlockRanges,
    pub pool: &'a BrickPool,
    pub table: Option<&'a TfTable>,
    pub block_skipping: bool,
    pub planned: &'a PlannedFrame<'a>,
}

/// Bytes of one pass's header in the page buffer (its screen rectangle
/// and its index), aligned for a buffer binding at each header: the
/// largest `minStorageBufferOffsetAlignment` the spec allows.
pub(super) const PASS_HEADER: u64 = 256;

/// Bytes of a frame's page buffer for `passes` passes over `tiles` tiles:
/// every pass's header, then one table of 8-byte entries, O(tiles + passes).
pub(super) fn page_bytes(tiles: usize, passes: usize) -> u64 {
    passes as u64 * PASS_HEADER + tiles as u64 * 8
}

/// Pass `p`'s header: its rectangle, its index and where the table starts,
/// in entries after the header's own 32 bytes (the shader's `pages[]`).
/// Its ray cast's workgroups follow (what the liveness shader turns on).
fn pass_header(rect: [u32; 4], p: usize, passes: usize) -> [u32; 8] {
    let table_from_header = (passes - p) as u64 * PASS_HEADER - 32;
    let g = super::pass::groups(rect);
    [
        rect[0],
        rect[1],
        rect[2],
        rect[3],
        p as u32,
        (table_from_header / 8) as u32,
        g[0],
        g[1],
    ]
}

/// Bytes per pass and words of one liveness bitmap for an image of `size`.
pub(super) fn live_layout(size: (u32, u32)) -> (u64, u64) {
    let cells = u64::from(size.0.div_ceil(LIVE_CELL)) * u64::from(size.1.div_ceil(LIVE_CELL));
    let words = cells.div_ceil(32);
    ((words * 4).next_multiple_of(256), words)
}

impl FrameBuffers {
    /// Buffers of the smallest sizes; `write` grows them as frames need.
    pub(super) fn new(device: &Device) -> Result<Self> {
        let host = |name: &str, size: u64, usage| {
            device.create_buffer(name, BufferDesc::host_to_gpu(size, usage))
        };
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let uniform = vk::BufferUsageFlags::UNIFORM_BUFFER;
        let tf_bytes = flexblock_raytrace::MAX_CONTROL_POINTS
            * std::mem::size_of::<flexblock_shaders::TfPoint>();
        Ok(Self {
            params: host(
                "bricked params",
                std::mem::size_of::<flexblock_shaders::RaycastParams>() as u64,
                uniform,
            )?,
            bricks: host(
                "brick params",
                std::mem::size_of::<BrickParams>() as u64,
                uniform,
            )?,
            tf: host("bricked transfer function", tf_bytes as u64, storage)?,
            pages: host("page tables", 1 << 16, storage)?,
            bits: host("block skip bits", 1 << 12, storage)?,
            table: host("transfer-function table", 1 << 12, storage)?,
            macro_bits: host("macro skip bits", 1 << 12, storage)?,
            live: device.create_buffer(
                "liveness bitmaps",
                BufferDesc {
                    size: 1 << 12,
                    usage: storage,
                    location: gpu_allocator::MemoryLocation::GpuToCpu,
                },
            )?,
            dispatch: host(
                "indirect ray casts",
                1 << 10,
                storage | vk::BufferUsageFlags::INDIRECT_BUFFER,
            )?,
            gpu_decided: Vec::new(),
            grad_slots: host("gradient slot lists", 1 << 12, storage)?,
            region: host("render region", 1 << 10, storage)?,
            last_use: Submission(0),
            page_bytes_written: 0,
        })
    }

    /// Destroys the buffers (the device is idle).
    pub(super) fn destroy(self, device: &Device) {
        for b in [
            self.params,
            self.bricks,
            self.tf,
            self.pages,
            self.bits,
            self.table,
            self.grad_slots,
            self.live,
            self.dispatch,
            self.macro_bits,
            self.region,
        ] {
            device.destroy_buffer(b);
        }
    }

    /// Writes every buffer of the frame `d` describes.
    pub(super) fn write(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        self.write_params(d)?;
        self.write_tables(device, d)?;
        self.write_skip_bits(device, d)?;
        self.clear_liveness(device, d)?;
        self.write_dispatch(device, d)?;
        self.write_region(device, d)?;
        self.write_pages(device, d)
    }

    /// The ray-cast parameters, the transfer function and the brick
    /// parameters (tile and atlas grids, blocks, the TF table's mapping).
    fn write_params(&mut self, d: &FrameData<'_>) -> Result<()> {
        let f = d.frame;
        let params = frame_params(
            d.geometry,
            d.format,
            &f.camera,
            f.tf,
            &f.settings,
            f.width,
            f.height,
        )?;
        write_mapped(&mut self.params, bytemuck::bytes_of(&params))?;
        write_mapped(&mut self.tf, bytemuck::cast_slice(&tf_points(f.tf)))?;
        let (tiles, g, pool) = (d.layout.tiles(), d.ranges.block_grid(), d.pool);
        let extent = pool.grid.map(|v| (v * pool.side) as f32);
        let entries = d.table.map_or(0, |t| t.entries.len() as u32);
        let bp = BrickParams {
            tiles: [tiles[0], tiles[1], tiles[2], d.layout.tile],
            atlas: [pool.grid[0], pool.grid[1], pool.grid[2], pool.side],
            blocks: [g[0], g[1], g[2], entries],
            extent: [extent[0], extent[1], extent[2], 0.0],
            table: [
                d.table.map_or(0.0, |t| t.v0),
                d.table.map_or(0.0, |t| t.per_unit),
                0.0,
                0.0,
            ],
        };
        write_mapped(&mut self.bricks, bytemuck::bytes_of(&bp))
    }

    /// The TF table's entries and the passes' gradient slot lists.
    fn write_tables(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        if let Some(t) = d.table {
            let bytes = t.entries.len() as u64 * 16;
            grow(device, &mut self.table, bytes, "transfer-function table")?;
            write_mapped(&mut self.table, bytemuck::cast_slice(&t.entries))?;
        }
        if d.pool.gradients.is_empty() {
            return Ok(());
        }
        let lists = &d.planned.grad_lists;
        let bytes: u64 = lists
            .iter()
            .map(|(o, l)| o + l.len() as u64 * 4)
            .max()
            .unwrap_or(0);
        grow(
            device,
            &mut self.grad_slots,
            bytes.max(4),
            "gradient slot lists",
        )?;
        let mem = self
            .grad_slots
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("gradient slot lists are not host-visible".into()))?;
        for (off, list) in lists {
            let at = *off as usize;
            // Slots as the gradient pass reads them: atlas and slot in it.
            let encoded: Vec<u32> = list.iter().map(|&s| d.pool.encoded(s)).collect();
            mem[at..at + list.len() * 4].copy_from_slice(bytemuck::cast_slice(&encoded));
        }
        Ok(())
    }

    /// Block skip bits of the bricked tiles, macro skip bits of skipped ones.
    fn write_skip_bits(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        let classifier = match d.table {
            Some(t) => Classifier::Table(t),
            None => Classifier::Exact(d.frame.tf),
        };
        let plan = &d.planned.plan;
        let order: &[usize] = if d.block_skipping { &plan.order } else { &[] };
        let bits = block_skip_bits(d.ranges, classifier, order);
        grow(
            device,
            &mut self.bits,
            bits.len() as u64 * 4,
            "block skip bits",
        )?;
        write_mapped(&mut self.bits, bytemuck::cast_slice(&bits))?;
        let macro_bits = macro_skip_bits(d.layout, &plan.classes);
        let bytes = macro_bits.len() as u64 * 4;
        grow(device, &mut self.macro_bits, bytes, "macro skip bits")?;
        write_mapped(&mut self.macro_bits, bytemuck::cast_slice(&macro_bits))
    }

    /// Liveness bitmaps, one region per pass, zeroed (the previous frame,
    /// which last wrote them, has completed).
    /// The indirect dispatches: the first and last pass's on, the others
    /// off until the GPU finds live rays for them.
    fn write_dispatch(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        let rects = &d.planned.rects;
        grow(
            device,
            &mut self.dispatch,
            rects.len() as u64 * 16,
            "indirect ray casts",
        )?;
        let mem =
            self.dispatch.allocation.mapped_slice_mut().ok_or_else(|| {
                Error::Unsupported("indirect ray casts are not host-visible".into())
            })?;
        let args: &mut [[u32; 4]] = bytemuck::cast_slice_mut(&mut mem[..rects.len() * 16]);
        self.gpu_decided.clear();
        for (p, (a, &r)) in args.iter_mut().zip(rects).enumerate() {
            let g = super::pass::groups(r);
            let host = p == 0 || p + 1 == rects.len();
            *a = match host {
                true => [g[0], g[1], g[2], 0],
                false => [0; 4],
            };
            self.gpu_decided.push(!host && g[0] * g[1] * g[2] > 0);
        }
        Ok(())
    }

    /// Turns pass `p`'s ray cast on from the host (the pass before it was
    /// left out, so no liveness dispatch will). Only before the submission
    /// that holds pass `p`.
    pub(super) fn dispatch_on(&mut self, p: usize, rect: [u32; 4]) -> Result<()> {
        let mem =
            self.dispatch.allocation.mapped_slice_mut().ok_or_else(|| {
                Error::Unsupported("indirect ray casts are not host-visible".into())
            })?;
        let g = super::pass::groups(rect);
        mem[p * 16..p * 16 + 16].copy_from_slice(bytemuck::cast_slice(&[g[0], g[1], g[2], 0]));
        self.gpu_decided[p] = false;
        Ok(())
    }

    /// Pass `p` was left out by the host (its dispatch is not recorded).
    pub(super) fn left_out(&mut self, p: usize) {
        self.gpu_decided[p] = false;
    }

    /// Passes of the last frame (read once it completed) whose ray cast
    /// the GPU left off: no live ray reached their rectangle.
    pub(super) fn skipped_on_gpu(&self) -> Result<usize> {
        let mem =
            self.dispatch.allocation.mapped_slice().ok_or_else(|| {
                Error::Unsupported("indirect ray casts are not host-visible".into())
            })?;
        let passes = self.gpu_decided.len();
        let args: &[[u32; 4]] = bytemuck::cast_slice(&mem[..passes * 16]);
        Ok(args
            .iter()
            .zip(&self.gpu_decided)
            .filter(|(a, &decided)| decided && a[0] * a[1] * a[2] == 0)
            .count())
    }

    fn clear_liveness(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        let (stride, _) = live_layout((d.frame.width, d.frame.height));
        let bytes = stride * (d.planned.plan.batches.len() as u64 + 1);
        grow(device, &mut self.live, bytes, "liveness bitmaps")?;
        self.live
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("liveness bitmaps are not host-visible".into()))?
            [..bytes as usize]
            .fill(0);
        Ok(())
    }

    /// The region's boxes (none: no tile is cut, so none is read).
    fn write_region(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        let boxes = d
            .planned
            .region
            .map_or(Vec::new(), |r| r.gpu_boxes(d.layout.dims));
        let mut words: Vec<[f32; 4]> = vec![[0.0; 4]];
        words[0][0] = f32::from_bits(boxes.len() as u32 / 2);
        words.extend(boxes);
        grow(
            device,
            &mut self.region,
            words.len() as u64 * 16,
            "render region",
        )?;
        write_mapped(&mut self.region, bytemuck::cast_slice(&words))
    }

    /// Every pass's header (+ the final pass's), then the frame's one page
    /// table: a tile sampled in batch b is resident "in pass b", and the
    /// shader reads it as earlier or later in the other passes.
    fn write_pages(&mut self, device: &Device, d: &FrameData<'_>) -> Result<()> {
        let (planned, format) = (d.planned, d.format);
        let plan = &planned.plan;
        let passes = plan.batches.len() + 1;
        let tiles = d.layout.tile_count();
        grow(
            device,
            &mut self.pages,
            page_bytes(tiles, passes),
            "page tables",
        )?;
        let mut slot_of = vec![0u32; tiles];
        for a in &planned.assignments {
            for &(t, s) in &a.slots {
                slot_of[t] = s;
            }
        }
        let mut table: Vec<[u32; 2]> = plan
            .classes
            .iter()
            .map(|c| match *c {
                TileClass::Skip => [page::SKIP << 28, 0],
                TileClass::Constant(v) => [
                    page::CONSTANT << 28,
                    ((v - format.bias) / format.scale).to_bits(),
                ],
                TileClass::Upload => [page::LATER << 28, 0],
            })
            .collect();
        for &t in &plan.order {
            table[t] = [
                page::RESIDENT << 28 | d.pool.encoded(slot_of[t]),
                planned.batch_of[t] as u32,
            ];
        }
        for (entry, _) in table.iter_mut().zip(&planned.cut).filter(|(_, &c)| c) {
            entry[0] |= page::CUT;
        }
        let mem = self
            .pages
            .allocation
            .mapped_slice_mut()
            .ok_or_else(|| Error::Unsupported("page tables are not host-visible".into()))?;
        for (p, &rect) in planned.rects.iter().enumerate().take(passes) {
            let at = p * PASS_HEADER as usize;
            let header = pass_header(rect, p, passes);
            mem[at..at + 32].copy_from_slice(bytemuck::cast_slice(&header));
        }
        let at = passes * PASS_HEADER as usize;
        mem[at..at + tiles * 8].copy_from_slice(bytemuck::cast_slice(&table));
        self.page_bytes_written = (at + tiles * 8) as u64;
        Ok(())
    }

    /// True when liveness bitmap `region` of an image of `size` (written
    /// by a pass that has completed) has no live ray in a cell that `rect`
    /// touches.
    pub(super) fn no_live_ray(
        &self,
        size: (u32, u32),
        rect: [u32; 4],
        region: usize,
    ) -> Result<bool> {
        let (stride, words) = live_layout(size);
        let mem =
            self.live.allocation.mapped_slice().ok_or_else(|| {
                Error::Unsupported("liveness bitmaps are not host-visible".into())
            })?;
        let at = region * stride as usize;
        let bits: &[u32] = bytemuck::cast_slice(&mem[at..at + words as usize * 4]);
        let cells_x = size.0.div_ceil(LIVE_CELL);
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
}

/// Replaces host-visible `buffer` by a larger one when it holds fewer than
/// `size` bytes (the old one is released after the last submission).
fn grow(device: &Device, buffer: &mut Buffer, size: u64, name: &str) -> Result<()> {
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
