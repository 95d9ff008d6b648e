//! A frame scheduled on the GPU: the host records the start batch and then
//! chunks of iterations ([`CHUNK`] first, doubling while the frame runs
//! on, [`FETCH_CHUNK`] after a fetch) — the scheduler stage
//! (`glsl/trace_schedule.comp`: it reads the queue lengths, advances the
//! free ray-slot ring, drains the outside region and the picked cell, then
//! picks the next cell under max-work or the planned schedule, ties broken
//! as on the CPU, and keeps the LRU of resident cells) followed by one batch
//! for the cell it chose, every dispatch of it indirect — and submits each
//! chunk once. The host reads the scheduler's state back once per chunk
//! (most frames need one), plus once per fetched cell whose data must come
//! from the host (the stage halts; the host uploads the cell into the slot
//! the LRU gives it, reads the next planned cell ahead, and resumes). A
//! fetched cell whose slot still holds it from an earlier frame
//! (`kept.rs`) is not a stop: the stage finds it among the slots' cells.
//! Schedulers only the host can run keep the host loop.

use super::buffers::{check_overflow, write_mapped, write_params, Buffers};
use super::{assemble, GpuWalker, Pool, Walk, WalkFrame, WalkOptions, Walked, QUEUES_BYTES};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::Buffer;
use crate::pipeline::ComputePipeline;
use crate::sync;
use crate::Wait;
use ash::vk;
use flexblock_raytrace::residency::Lru;
use flexblock_shaders::trace::consts::{MAX_CELLS, ROOT};
use flexblock_shaders::trace::TraceParams;

/// Scheduler iterations (a pick or a drain, and its batch) of the first
/// submission (at least; as many as the walker's last frame ran, up to
/// [`FIRST_CHUNK_CAP`]), and of one after a fetch; a submission that ends
/// with the frame still running doubles it for the next, up to
/// [`MAX_CHUNK`] (iterations past the frame's end do nothing but cost a
/// little).
const CHUNK: usize = 128;
const FETCH_CHUNK: usize = 8;
const MAX_CHUNK: usize = 512;
/// Most iterations of a frame's first submission, sized from the frame
/// before it.
const FIRST_CHUNK_CAP: usize = 4096;
/// Most resident cells the stage's LRU holds (larger capacities keep the
/// host loop).
pub(super) const MAX_LRU: usize = 64;
/// Most planned cells and most picks of a frame on the GPU (as in
/// `glsl/trace_schedule.comp`).
pub(super) const LIST_CAP: u32 = 1 << 16;
pub(super) const PICKS_CAP: u32 = 1 << 16;
/// Word offsets in the schedule data buffer: the list, the picks, the
/// cells' regions.
const PICKS_AT: usize = LIST_CAP as usize;
const REGIONS_AT: usize = PICKS_AT + PICKS_CAP as usize;

/// Bytes of the schedule data buffer for `cells` cells.
pub(super) fn data_bytes(cells: usize) -> u64 {
    (REGIONS_AT as u64 + cells as u64 * 4 * 2 * 4) * 4
}

/// Word offsets of the stage's state (`Sched` in the shader).
mod word {
    pub const STATUS: usize = 0;
    pub const CUR: usize = 1;
    pub const POS: usize = 2;
    pub const LIST_LEN: usize = 3;
    pub const PEELED: usize = 4;
    pub const PICKS: usize = 5;
    pub const FETCHES: usize = 6;
    pub const BATCHES: usize = 7;
    pub const CAPACITY: usize = 9;
    pub const RING: usize = 11;
    pub const NEEDS_DATA: usize = 12;
    pub const VOLUMES: usize = 13;
    pub const PICKS_CAP: usize = 14;
    pub const WANT: usize = 15;
    pub const STRIDE: usize = 16;
    pub const SLOT_OF: usize = 20 + super::MAX_LRU;
    pub const HELD: usize = SLOT_OF + super::MAX_CELLS as usize;
    pub const KEPT: usize = HELD + super::MAX_LRU;
}
/// Words of the state.
pub(super) const STATE_WORDS: usize = word::KEPT + 1;
/// "No cell" in the state's arrays.
const NONE: u32 = u32::MAX;

/// The stage's statuses.
const RUNNING: u32 = 0;
const DONE: u32 = 1;
const FETCH: u32 = 2;
const OVERFLOWED: u32 = 3;
const PICKS_FULL: u32 = 4;

/// "No cell": the scheduler halted or is done.
const IDLE: u32 = 0xffff_fffe;

/// What a frame's batches are recorded with.
pub(super) struct Run<'a> {
    pub b: &'a Buffers,
    pub sets: &'a [vk::DescriptorSet],
    pub readback: &'a Buffer,
    pub variant: Walk,
    pub stages: (&'a ComputePipeline, &'a ComputePipeline),
    /// Scheduler iterations of the walker's last GPU-scheduled frame (in,
    /// and this frame's, out).
    pub iterations: &'a mut u32,
}

impl GpuWalker {
    /// The frame loop of a scheduler with a device plan (`plan`: the
    /// cells to name first, and whether picks past them are leftovers).
    pub(super) fn frame_on_gpu(
        &self,
        device: &Device,
        run: &mut Run<'_>,
        params: &mut TraceParams,
        (list, peeled): (Vec<u32>, bool),
        options: WalkOptions,
        mut pool: Option<Pool>,
    ) -> Result<WalkFrame> {
        let b = run.b;
        let cells = params.n[3] as usize;
        let mut state = vec![0u32; STATE_WORDS];
        state[word::CUR] = u32::MAX;
        state[word::LIST_LEN] = list.len() as u32;
        state[word::PEELED] = u32::from(peeled);
        state[word::CAPACITY] = options.capacity.max(1) as u32;
        state[word::RING] = b.slots;
        state[word::PICKS_CAP] = PICKS_CAP;
        state[word::HELD..word::KEPT].fill(NONE);
        if let Some(pool) = &pool {
            // Which cell each pool slot still holds from earlier frames.
            for (i, h) in pool.slots.held().iter().enumerate().take(MAX_LRU) {
                state[word::HELD + i] = h.unwrap_or(NONE);
            }
            state[word::NEEDS_DATA] = 1;
            state[word::VOLUMES] = pool.regions.slot_voxels.len() as u32;
            for (v, &s) in pool.regions.slot_voxels.iter().enumerate().take(4) {
                state[word::STRIDE + v] = s as u32;
            }
        }
        write_mapped(&b.all[30], bytemuck::cast_slice(&state))?;
        // The list at the start, the picks after it, then the regions.
        let mut data = vec![0u32; REGIONS_AT];
        data[..list.len()].copy_from_slice(&list);
        if let Some(pool) = &pool {
            data.extend(cell_regions(pool, cells).iter().flatten());
        }
        write_mapped(&b.all[31], bytemuck::cast_slice(&data))?;
        write_params(&b.all[0], params)?;
        // The start batch leads the first chunk; a resumed fetch's batch
        // leads the chunk after it.
        let mut lead = Some(*params);
        let mut lru = Lru::new(options.capacity);
        let mut seen = 0usize;
        let (mut uploaded, mut chunks) = (0u64, 0u32);
        // Enough iterations for a frame like the last one, if it ran here.
        let mut size = (*run.iterations as usize + 2).clamp(CHUNK, FIRST_CHUNK_CAP);
        loop {
            self.submit_chunk(device, run, lead.take(), size)?;
            chunks += 1;
            let st = read_words(&b.all[30], STATE_WORDS)?;
            match st[word::STATUS] {
                RUNNING => size = (size * 2).min(MAX_CHUNK),
                DONE => break,
                FETCH => {
                    let Some(pool) = pool.as_mut() else {
                        return Err(Error::Unsupported(
                            "GPU scheduler: a fetch without cell data".into(),
                        ));
                    };
                    // The host's LRU follows the picks made so far.
                    let picks = read_picks(&b.all[31], st[word::PICKS] as usize)?;
                    for &c in &picks[seen..] {
                        lru.touch(c);
                    }
                    seen = picks.len();
                    let c = st[word::WANT];
                    let (bytes, slot, _) =
                        pool.make_resident(device, b, c, lru.resident(), true)?;
                    uploaded += bytes;
                    if let Some(&next) = list.get(st[word::POS] as usize) {
                        if !lru.resident().contains(&next) {
                            pool.read_ahead(next);
                        }
                    }
                    // Resume with the fetched cell's batch.
                    let mut resume = st.clone();
                    resume[word::STATUS] = RUNNING;
                    resume[word::BATCHES] += 1;
                    resume[word::SLOT_OF + c as usize] = slot as u32;
                    resume[word::HELD + slot] = c;
                    write_mapped(&b.all[30], bytemuck::cast_slice(&resume))?;
                    let mut p = read_params(&b.all[0])?;
                    p.cell = c;
                    write_params(&b.all[0], &p)?;
                    lead = Some(p);
                    // Once every cell is resident none can be fetched
                    // again: the rest of the frame in one submission, as
                    // long as four times the frame so far, or the rest of
                    // the last frame.
                    size = if lru.resident().len() >= cells {
                        let done = resume[word::BATCHES] as usize;
                        let rest = (*run.iterations as usize).saturating_sub(done) + 8;
                        (4 * done).max(rest).clamp(4 * FETCH_CHUNK, MAX_CHUNK)
                    } else {
                        FETCH_CHUNK
                    };
                }
                OVERFLOWED => {
                    check_overflow(st[word::WANT], params)?;
                    return Err(Error::Unsupported("GPU tracer overflow".into()));
                }
                PICKS_FULL => {
                    return Err(Error::Unsupported(format!(
                        "GPU scheduler: more than {PICKS_CAP} picks in a frame"
                    )))
                }
                s => return Err(Error::Unsupported(format!("GPU scheduler status {s}"))),
            }
        }
        let st = read_words(&b.all[30], STATE_WORDS)?;
        let picks = read_picks(&b.all[31], st[word::PICKS] as usize)?;
        let words = read_words(run.readback, (QUEUES_BYTES / 4) as usize + 4)?;
        let control: [u32; 4] = words[(QUEUES_BYTES / 4) as usize..][..4]
            .try_into()
            .map_err(|_| Error::Unsupported("control words".into()))?;
        check_overflow(control[0], params)?;
        *run.iterations = 1 + st[word::BATCHES];
        let done = Walked {
            picks,
            fetches: u64::from(st[word::FETCHES]),
            kept: u64::from(st[word::KEPT]),
            control,
            uploaded,
            // The start batch, then every batch the stage (or a resume) ran.
            batches: 1 + st[word::BATCHES],
        };
        log::debug!("GPU-scheduled frame: {chunks} submissions of batches");
        assemble(device, b, params, run.variant, pool.as_ref(), done)
    }

    /// Records and submits one chunk: `lead` (a batch of that cell, the
    /// start batch for ROOT), then `size` scheduler iterations; ends with
    /// the control words copied for the host.
    fn submit_chunk(
        &self,
        device: &Device,
        run: &Run<'_>,
        lead: Option<TraceParams>,
        size: usize,
    ) -> Result<()> {
        let b = run.b;
        let sub = device.submit("trace batches (GPU scheduled)", |cmd| {
            if let Some(p) = lead {
                // A host-chosen batch: the start batch, or a fetched cell's.
                let recorded = if p.cell == ROOT {
                    p
                } else {
                    TraceParams { cell: IDLE, ..p }
                };
                self.record(
                    device,
                    cmd,
                    b,
                    run.sets,
                    None,
                    &recorded,
                    run.variant,
                    run.stages,
                );
            }
            // Batches record with a cell other than ROOT; the stage wrote
            // the real one into the parameters.
            let later = TraceParams {
                cell: IDLE,
                ..bytemuck::Zeroable::zeroed()
            };
            for _ in 0..size {
                // The batch before, its queue lengths and counters, then
                // the cell chosen for the next.
                sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
                self.schedule.dispatch(device, cmd, run.sets[10], [1, 1, 1]);
                sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
                self.record(
                    device,
                    cmd,
                    b,
                    run.sets,
                    None,
                    &later,
                    run.variant,
                    run.stages,
                );
            }
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
            let copy = [vk::BufferCopy::default().dst_offset(QUEUES_BYTES).size(16)];
            // SAFETY: recording; both buffers are live and large enough.
            unsafe {
                device
                    .raw
                    .cmd_copy_buffer(cmd, b.raw(11), run.readback.raw, &copy)
            };
            sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::HOST_READ);
            Ok(())
        })?;
        device.wait(sub, Wait::TraceBatch)
    }
}

/// Per cell and volume of `pool`: its region's origin and size.
fn cell_regions(pool: &Pool, cells: usize) -> Vec<[u32; 4]> {
    let mut out = vec![[0u32; 4]; cells.max(1) * 4 * 2];
    for (c, regions) in pool.regions.regions.iter().enumerate().take(cells) {
        for (v, &(origin, size)) in regions.iter().enumerate().take(4) {
            out[(c * 4 + v) * 2] = [origin[0], origin[1], origin[2], 0];
            out[(c * 4 + v) * 2 + 1] = [size[0], size[1], size[2], 0];
        }
    }
    out
}

/// The first `n` words of a host-visible buffer the GPU wrote (after the
/// submission that wrote them was waited for).
fn read_words(buf: &Buffer, n: usize) -> Result<Vec<u32>> {
    let bytes = buf
        .allocation
        .mapped_slice()
        .ok_or_else(|| Error::Unsupported("GPU scheduler state is not host-visible".into()))?;
    Ok(bytemuck::cast_slice::<u8, u32>(&bytes[..n * 4]).to_vec())
}

/// The first `n` picks the stage recorded.
fn read_picks(buf: &Buffer, n: usize) -> Result<Vec<u32>> {
    Ok(read_words(buf, PICKS_AT + n)?.split_off(PICKS_AT))
}

/// The parameters as the stage left them (cell, free ring).
fn read_params(buf: &Buffer) -> Result<TraceParams> {
    let bytes = buf
        .allocation
        .mapped_slice()
        .ok_or_else(|| Error::Unsupported("trace parameters are not host-visible".into()))?;
    Ok(bytemuck::pod_read_unaligned(
        &bytes[..std::mem::size_of::<TraceParams>()],
    ))
}
