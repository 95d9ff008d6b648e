//! The fixed-path kernel of the GPU tracer (ALGORITHMS.md §14, contract
//! (a)): the wavefront frame loop with a march stage that walks rays from
//! cell to cell and takes no samples.
//!
//! A frame: the rays (placed in their first cells on the host, as the CPU
//! tracer places its eye rays) are uploaded in structure-of-arrays streams;
//! a *start* batch tags each with the root's child of its cell in the GPU
//! cell-tree and queues it. Then, as the CPU tracer does, the host picks a
//! cell from the queue lengths read back after each batch (any
//! [`Scheduler`]; a fetch when the cell is not among the `K` resident,
//! least recently used evicted) and submits one batch for it:
//!
//! 1. *args*: the walk's group count from the cell's queue length;
//! 2. *walk* (indirect): each queued ray takes one step of the cell walk —
//!    entering another cell it gets that cell's cell-tree node and leaves an
//!    exit record, leaving the box it finishes;
//! 3. *admin* (one workgroup): the cell's queue pages go back to the free
//!    stack, and each cell receiving rays gets the pages it needs;
//! 4. *args*, then *scatter* (indirect): exit records appended to queues;
//! 5. the queue lengths and control words copied for the host.
//!
//! Every dependency between stages has its barrier; no stage waits for
//! itself; a batch records, [`GpuWalker::walk`] submits. The device
//! buffers are in `buffers.rs`. Overflow of the
//! page pool, the exit records or the cell-tree hash is an error naming
//! what to enlarge, never a lost ray.

mod buffers;

use super::rays::RayStreams;
use super::tree::CanonicalTree;
use super::volume::VolumeJob;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc};
use crate::pipeline::{pool_with_sets, ComputePipeline};
use crate::sync;
use ash::vk;
use buffers::{check_overflow, write_params, Buffers};
use flexblock_raytrace::cells::{CellGrid, Place};
use flexblock_raytrace::residency::Lru;
use flexblock_raytrace::schedule::Scheduler;
use flexblock_raytrace::tracer::TraceRay;
use flexblock_raytrace::world::World;
use flexblock_shaders::trace::consts::{
    ADMIN, ARGS_SCATTER, ARGS_WALK, GROUP, MAX_CELLS, ROOT, SCATTER,
};
use flexblock_shaders::trace::{TraceParams, TRACE_QUEUE_SPV, TRACE_WALK_SPV};
use std::time::Instant;

/// Storage buffers bound by every stage (bindings 0‥14 of
/// `glsl/trace_common.glsl`, 15‥20 of `glsl/trace_volume.glsl`).
const BINDINGS: usize = 21;
/// Pipelines, each with its own descriptor set.
const STAGES: usize = 9;
/// Bytes of the `Queues` block: lengths, pages and incoming counts.
const QUEUES_BYTES: u64 = 3 * MAX_CELLS as u64 * 4;

/// Sizes of a walk's device structures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WalkOptions {
    /// Cells resident at once.
    pub capacity: usize,
    /// Ray slots per queue page.
    pub page_size: u32,
    /// Pages in the pool (default: enough for every ray plus a partial
    /// page per cell).
    pub max_pages: Option<u32>,
    /// Cell-tree hash slots, a power of two (default: 4 per ray step any
    /// ray can take, at least 4096).
    pub tree_capacity: Option<u32>,
}

impl Default for WalkOptions {
    fn default() -> Self {
        Self {
            capacity: 1,
            page_size: 256,
            max_pages: None,
            tree_capacity: None,
        }
    }
}

/// What a walked frame did.
#[derive(Clone, Debug)]
pub struct WalkFrame {
    /// Cells processed, in order, and loads of non-resident ones.
    pub picks: Vec<u32>,
    pub fetches: u64,
    /// Rays given and rays finished (left the box, or never in it).
    pub created: u64,
    pub finished: u64,
    /// Ray steps the walk took.
    pub steps: u64,
    pub tree: CanonicalTree,
    /// Batches submitted (the start batch included).
    pub batches: u32,
    pub seconds: f64,
    /// The rays' final state (where each left the box).
    pub rays: RayStreams,
}

/// The pipelines of the fixed-path kernel.
#[derive(Debug)]
pub struct GpuWalker {
    start: ComputePipeline,
    walk: ComputePipeline,
    walk_paths: ComputePipeline,
    args_walk: ComputePipeline,
    admin: ComputePipeline,
    scatter: ComputePipeline,
    args_scatter: ComputePipeline,
    /// The walk taking the volume's samples, unshaded and shaded.
    march: ComputePipeline,
    march_shaded: ComputePipeline,
}

/// What one frame walks: rays, the grid, and fixed paths if any.
struct Job {
    streams: RayStreams,
    /// Rays that start outside every cell (finished at once).
    outside: u64,
    lo: [f32; 4],
    hi: [f32; 4],
    n: [u32; 3],
    /// Most cells a ray may enter (sizes the cell-tree hash).
    longest: u32,
    /// Cells of all paths back to back, and each ray's (start, length).
    paths: Option<(Vec<u32>, Vec<[u32; 4]>)>,
    /// The volume the march samples, if any.
    volume: Option<VolumeJob>,
}

impl Job {
    /// `rays` (each in the place it starts) walking `grid`, sampling
    /// `volume` if given.
    fn grid(grid: &CellGrid, rays: &[(Place, TraceRay)], volume: Option<VolumeJob>) -> Self {
        Job {
            streams: RayStreams::pack(rays),
            outside: rays.iter().filter(|r| r.0 == Place::Outside).count() as u64,
            lo: grid.bounds.lo.extend(0.0).to_array(),
            hi: grid.bounds.hi.extend(0.0).to_array(),
            n: grid.n,
            longest: grid.n.iter().sum::<u32>() + 1,
            paths: None,
            volume,
        }
    }
}

impl GpuWalker {
    /// Builds the stages; needs 64-bit buffer atomics (the cell-tree hash).
    pub fn new(device: &Device) -> Result<Self> {
        if !device.info().int64_atomics {
            return Err(Error::Unsupported(format!(
                "{}: the GPU tracer needs shaderInt64 and shaderBufferInt64Atomics",
                device.info().name
            )));
        }
        let ty = [vk::DescriptorType::STORAGE_BUFFER; BINDINGS];
        let q = |name: &str, mode: u32| {
            ComputePipeline::new(device, name, TRACE_QUEUE_SPV, &ty, &[mode])
        };
        Ok(Self {
            start: ComputePipeline::new(device, "trace-start", TRACE_WALK_SPV, &ty, &[1, 0])?,
            walk: ComputePipeline::new(device, "trace-walk", TRACE_WALK_SPV, &ty, &[0, 0])?,
            walk_paths: ComputePipeline::new(
                device,
                "trace-walk-paths",
                TRACE_WALK_SPV,
                &ty,
                &[0, 1],
            )?,
            args_walk: q("trace-args-walk", ARGS_WALK)?,
            admin: q("trace-admin", ADMIN)?,
            scatter: q("trace-scatter", SCATTER)?,
            args_scatter: q("trace-args-scatter", ARGS_SCATTER)?,
            march: ComputePipeline::new(device, "trace-march", TRACE_WALK_SPV, &ty, &[0, 0, 1, 0])?,
            march_shaded: ComputePipeline::new(
                device,
                "trace-march-shaded",
                TRACE_WALK_SPV,
                &ty,
                &[0, 0, 1, 1],
            )?,
        })
    }

    fn pipelines(&self) -> [&ComputePipeline; STAGES] {
        [
            &self.start,
            &self.walk,
            &self.args_walk,
            &self.admin,
            &self.scatter,
            &self.args_scatter,
            &self.walk_paths,
            &self.march,
            &self.march_shaded,
        ]
    }

    /// Walks `rays` (each in the place it starts) over `grid`, picking
    /// cells with `scheduler`.
    pub fn walk(
        &self,
        device: &Device,
        grid: &CellGrid,
        rays: &[(Place, TraceRay)],
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
    ) -> Result<WalkFrame> {
        self.execute(device, Job::grid(grid, rays, None), scheduler, options)
    }

    /// Marches `rays` (each in the place it starts) through `world`'s
    /// volume over `grid`, cell by cell as the CPU tracer does, picking
    /// cells with `scheduler`; the frame's rays hold what each gathered
    /// ([`super::finish_marched`] deposits them). Worlds the stage cannot
    /// trace yet are an error ([`VolumeJob::of`]).
    pub fn march(
        &self,
        device: &Device,
        world: &World,
        grid: &CellGrid,
        rays: &[(Place, TraceRay)],
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
    ) -> Result<WalkFrame> {
        let job = Job::grid(grid, rays, Some(VolumeJob::of(world)?));
        self.execute(device, job, scheduler, options)
    }

    /// Walks one ray along each of `paths` (cell ids among `cells`, no
    /// cell twice in a row; a path may come back to a cell), picking cells
    /// with `scheduler` — the fixed-path kernel of contract (a), whose
    /// picks, fetches and cell-tree follow from the paths alone
    /// ([`flexblock_raytrace::schedule::simulate`] and
    /// [`flexblock_raytrace::celltree::CellTree::record_path`]).
    pub fn walk_paths(
        &self,
        device: &Device,
        cells: u32,
        paths: &[Vec<u32>],
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
    ) -> Result<WalkFrame> {
        if let Some(bad) = paths.iter().flatten().find(|&&c| c >= cells) {
            return Err(Error::Unsupported(format!(
                "path cell {bad} of {cells} cells"
            )));
        }
        let mut streams = RayStreams::default();
        let (mut flat, mut spans) = (Vec::new(), Vec::new());
        let mut outside = 0;
        for p in paths {
            let Some(&first) = p.first() else {
                outside += 1; // nowhere to go: finished at once
                continue;
            };
            spans.push([flat.len() as u32, p.len() as u32, 0, 0]);
            flat.extend_from_slice(p);
            streams.walk.push(Default::default());
            streams.ids.push(flexblock_shaders::trace::RayIds {
                a: [ROOT, 0, 0, u32::MAX],
                b: [0; 4],
            });
            streams.origin.push(Default::default());
            streams.shade.push(Default::default());
            streams.place.push(first);
        }
        let job = Job {
            streams,
            outside,
            lo: [0.0; 4],
            hi: [1.0; 4],
            n: [cells, 1, 1],
            longest: paths.iter().map(|p| p.len() as u32).max().unwrap_or(1),
            paths: Some((flat, spans)),
            volume: None,
        };
        let mut frame = self.execute(device, job, scheduler, options)?;
        frame.created += outside;
        Ok(frame)
    }

    fn execute(
        &self,
        device: &Device,
        job: Job,
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
    ) -> Result<WalkFrame> {
        let clock = Instant::now();
        let cells = job.n.iter().product::<u32>() as usize;
        if cells > MAX_CELLS as usize {
            return Err(Error::Unsupported(format!(
                "{cells} cells: the GPU tracer holds at most {MAX_CELLS}"
            )));
        }
        let n = job.streams.len() as u32;
        let page = options.page_size.max(1);
        let max_pages = options
            .max_pages
            .unwrap_or(n.div_ceil(page) + cells as u32 + 1)
            .max(1);
        let tree_capacity = options
            .tree_capacity
            .unwrap_or(
                (4 * u64::from(n) * u64::from(job.longest))
                    .clamp(4096, 1 << 24)
                    .next_power_of_two() as u32,
            )
            .next_power_of_two();
        let params = TraceParams {
            lo: job.lo,
            hi: job.hi,
            n: [job.n[0], job.n[1], job.n[2], cells as u32],
            cell: ROOT,
            rays: n,
            page_size: page,
            max_pages,
            tree_capacity,
            exit_capacity: n.max(1),
            pad: [0; 2],
        };
        let variant = match (&job.paths, &job.volume) {
            (Some(_), _) => Walk::Paths,
            (None, Some(v)) => Walk::March { shaded: v.shading },
            (None, None) => Walk::Grid,
        };
        let buffers = Buffers::create(
            device,
            &job.streams,
            &params,
            job.paths.as_ref(),
            job.volume.as_ref(),
        )?;
        let result = self.run(
            device,
            &buffers,
            job.streams,
            params,
            scheduler,
            options,
            variant,
        );
        let last = device.last_submission();
        for b in buffers.all {
            device.release_buffer_after(b, last);
        }
        let mut frame = result?;
        frame.created = u64::from(n);
        frame.finished += job.outside;
        frame.seconds = clock.elapsed().as_secs_f64();
        Ok(frame)
    }

    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        device: &Device,
        b: &Buffers,
        streams: RayStreams,
        mut params: TraceParams,
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
        variant: Walk,
    ) -> Result<WalkFrame> {
        let sizes = [vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::STORAGE_BUFFER)
            .descriptor_count((BINDINGS * STAGES) as u32)];
        let layouts: Vec<_> = self.pipelines().iter().map(|p| p.set_layout).collect();
        let (dpool, sets) = pool_with_sets(device, &sizes, &layouts)?;
        let out = (|| {
            b.bind(device, &sets);
            let readback = device.create_buffer(
                "trace queue readback",
                BufferDesc::readback(QUEUES_BYTES + 16),
            )?;
            let result = self.frame(
                device,
                b,
                &sets,
                &readback,
                streams,
                &mut params,
                scheduler,
                options,
                variant,
            );
            device.release_buffer_after(readback, device.last_submission());
            result
        })();
        device.release_descriptor_pool_after(dpool, device.last_submission());
        out
    }

    #[allow(clippy::too_many_arguments)]
    fn frame(
        &self,
        device: &Device,
        b: &Buffers,
        sets: &[vk::DescriptorSet],
        readback: &Buffer,
        mut streams: RayStreams,
        params: &mut TraceParams,
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
        variant: Walk,
    ) -> Result<WalkFrame> {
        let cells = params.n[3] as usize;
        let mut batches = 0u32;
        let mut batch = |params: &TraceParams| -> Result<(Vec<usize>, [u32; 4])> {
            write_params(&b.all[0], params)?;
            let sub = device.submit("trace batch", |cmd| {
                self.record(device, cmd, b, sets, readback, params, variant);
                Ok(())
            })?;
            device.wait(sub)?;
            batches += 1;
            let bytes = readback
                .allocation
                .mapped_slice()
                .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
            let words: &[u32] = bytemuck::cast_slice(&bytes[..(QUEUES_BYTES + 16) as usize]);
            let lens = words[..cells].iter().map(|&l| l as usize).collect();
            let control: [u32; 4] = words[3 * MAX_CELLS as usize..][..4]
                .try_into()
                .expect("four words");
            check_overflow(control[0], params)?;
            Ok((lens, control))
        };
        let (mut lens, mut control) = batch(params)?;
        let mut lru = Lru::new(options.capacity);
        let (mut picks, mut fetches) = (Vec::new(), 0u64);
        while let Some(c) = scheduler.next_cell(&lens, lru.resident()) {
            if lens.get(c as usize).is_none_or(|&l| l == 0) {
                continue; // a scheduler may name an empty cell: skipped
            }
            fetches += u64::from(lru.touch(c));
            picks.push(c);
            params.cell = c;
            while lens[c as usize] > 0 {
                (lens, control) = batch(params)?;
            }
        }
        let tree = b.read_back(device, &mut streams, params, variant)?;
        Ok(WalkFrame {
            picks,
            fetches,
            created: 0,
            finished: u64::from(control[1]),
            steps: u64::from(control[3]),
            tree,
            batches,
            seconds: 0.0,
            rays: streams,
        })
    }

    /// Records one batch: the start batch (`params.cell` is ROOT) or the
    /// resident cell's.
    #[allow(clippy::too_many_arguments)]
    fn record(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        b: &Buffers,
        sets: &[vk::DescriptorSet],
        readback: &Buffer,
        params: &TraceParams,
        variant: Walk,
    ) {
        let start = params.cell == ROOT;
        let d = &device.raw;
        let args = b.raw(12);
        // SAFETY (all blocks below): recording into `cmd`; every buffer is
        // live until the batch completes (waited for by the caller).
        // Earlier batches' reads and writes, and the uploads, before the
        // fills below.
        sync::memory(device, cmd, sync::PREVIOUS_FRAME, sync::TRANSFER_WRITE);
        unsafe {
            if start {
                d.cmd_fill_buffer(cmd, b.raw(4), 0, vk::WHOLE_SIZE, u32::MAX); // empty keys
                for binding in [5, 6, 11] {
                    d.cmd_fill_buffer(cmd, b.raw(binding), 0, vk::WHOLE_SIZE, 0);
                }
            }
            d.cmd_fill_buffer(cmd, b.raw(10), 0, 16, 0); // exit count
            if !start {
                // Incoming counts (the start batch cleared all queues).
                let cells = u64::from(MAX_CELLS) * 4;
                d.cmd_fill_buffer(cmd, b.raw(6), 2 * cells, cells, 0);
            }
        }
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
        if start {
            let groups = params.rays.div_ceil(GROUP).clamp(1, 65_535);
            self.start.dispatch(device, cmd, sets[0], [groups, 1, 1]);
        } else {
            self.args_walk.dispatch(device, cmd, sets[2], [1, 1, 1]);
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
            let (pipeline, set) = match variant {
                Walk::Grid => (&self.walk, sets[1]),
                Walk::Paths => (&self.walk_paths, sets[6]),
                Walk::March { shaded: false } => (&self.march, sets[7]),
                Walk::March { shaded: true } => (&self.march_shaded, sets[8]),
            };
            pipeline.dispatch_indirect(device, cmd, set, args, 0);
        }
        // Exit records and incoming counts, then pages for them.
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
        self.admin.dispatch(device, cmd, sets[3], [1, 1, 1]);
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
        self.args_scatter.dispatch(device, cmd, sets[5], [1, 1, 1]);
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
        self.scatter
            .dispatch_indirect(device, cmd, sets[4], args, 16);
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
        let copies = [
            vk::BufferCopy::default().size(u64::from(MAX_CELLS) * 4),
            vk::BufferCopy::default().dst_offset(QUEUES_BYTES).size(16),
        ];
        unsafe {
            d.cmd_copy_buffer(cmd, b.raw(6), readback.raw, &copies[..1]);
            d.cmd_copy_buffer(cmd, b.raw(11), readback.raw, &copies[1..]);
        }
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
    }

    /// Destroys the pipelines; the caller guarantees no pending work.
    pub fn destroy(self, device: &Device) {
        for p in [
            self.start,
            self.walk,
            self.walk_paths,
            self.args_walk,
            self.admin,
            self.scatter,
            self.args_scatter,
            self.march,
            self.march_shaded,
        ] {
            p.destroy(device);
        }
    }
}

/// Which walk a frame's resident cells run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Walk {
    /// One step of the cell walk per batch, no samples.
    Grid,
    /// The next cell of each ray's fixed path.
    Paths,
    /// The volume's samples in the cell, then the step.
    March { shaded: bool },
}
