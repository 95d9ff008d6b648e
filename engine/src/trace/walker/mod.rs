//! The fixed-path kernel of the GPU tracer (docs/algorithms.md §14, contract
//! (a)): the wavefront frame loop with a march stage that walks rays from
//! cell to cell and takes no samples.
//!
//! A frame: the rays (placed in their first cells on the host, as the CPU
//! tracer places its eye rays) are uploaded in structure-of-arrays streams;
//! a *start* batch tags each with the root's child of its cell in the GPU
//! cell-tree and queues it. Then, as the CPU tracer does, a cell is picked
//! from the queue lengths after each batch (a fetch when the cell is not
//! among the `K` resident, least recently used evicted) and one batch runs
//! for it — picked on the GPU for max-work and planned schedules
//! (`gpu_schedule.rs`: chunks of batches per submission, the host back
//! only for cells whose voxels it uploads), on the host for any other
//! [`Scheduler`] (the queue lengths read back after each batch):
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
//! The tracer proper ([`GpuWalker::march`]) runs the same loop with the
//! march stage of the scene's variant (`glsl/trace_walk.comp` with VOLUME
//! on): rays take their samples, meet surfaces and spawn new rays into
//! free ray slots, and every ray that finishes adds what it carries into
//! its pixel (a 64-bit fixed-point sum per channel, by integer atomics, so
//! the image does not depend on the order invocations ran in). As on the
//! CPU, the outside region's queue (after the cells' queues) is drained
//! after the start batch and after every cell batch; the image is read
//! back at the end.
//!
//! Every dependency between stages has its barrier; no stage waits for
//! itself; a batch records, [`GpuWalker::walk`] submits. The device
//! buffers are in `buffers.rs`; a frame leaves them, and the cells in its
//! pool, to the next (`kept.rs`). Overflow of the
//! page pool, the exit records or the cell-tree hash is an error naming
//! what to enlarge, never a lost ray.

mod buffers;
mod gpu_schedule;
mod kept;

use super::cells::{CellBricks, CellRegions, Slots};
use super::rays::RayStreams;
use super::scene::{SceneJob, Variant};
use super::tree::CanonicalTree;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::memory::{Buffer, BufferDesc};
use crate::pipeline::{pool_with_sets, ComputePipeline};
use crate::sync;
use crate::Wait;
use ash::vk;
use buffers::{binding_sizes, check_overflow, write_mapped, write_params, Buffers};
use flexblock_raytrace::cells::{CellGrid, Place};
use flexblock_raytrace::residency::Lru;
use flexblock_raytrace::schedule::Scheduler;
use flexblock_raytrace::tracer::{RayCounts, TraceRay};
use flexblock_raytrace::world::World;
use flexblock_shaders::trace::consts::{
    ADMIN, ARGS_NEWRAY, ARGS_SCATTER, ARGS_WALK, GROUP, MAX_CELLS, ROOT, SCATTER,
};
use flexblock_shaders::trace::{TraceParams, TRACE_QUEUE_SPV, TRACE_SCHEDULE_SPV, TRACE_WALK_SPV};
use kept::{Kept, KeptCells};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Storage buffers bound by every stage (bindings 0‥14 of
/// `glsl/trace_common.glsl`, 15, 16 and 21‥28 of `glsl/trace_scene.glsl`,
/// 17‥20 and 29 of `glsl/trace_volume.glsl`, 30 and 31 of
/// `glsl/trace_schedule.comp`): 32, as many as a stage may bind on many
/// devices (`maxPerStageDescriptorStorageBuffers`).
const BINDINGS: usize = 32;
/// Pipelines, each with its own descriptor set: the eight fixed stages,
/// the frame's march variant and its new-ray stage, the scheduler.
const STAGES: usize = 11;
/// Bytes read back after each batch: queue lengths, pages and incoming
/// counts, the control words, the free-slot counters.
const READBACK_BYTES: u64 = QUEUES_BYTES + 32;
/// Shadow requests per batch (one wave of volume-sample shadow rays).
const WAVE: u32 = 1 << 16;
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
    /// eye ray can take, at least 4096).
    pub tree_capacity: Option<u32>,
    /// Ray slots of a traced frame, eye rays included (default: the eye
    /// rays where the scene spawns no others, else room for every eye ray
    /// to spawn a shadow ray per light and a secondary ray at each bounce;
    /// at most 2²²).
    pub ray_slots: Option<u32>,
    /// Shadow rays volume samples may ask for per batch (one wave; default
    /// 2¹⁶): a ray whose sample would exceed it stops there and resumes
    /// in the cell's next batch.
    pub wave: Option<u32>,
    /// Host memory per volume for brick records read ahead of the cells
    /// that need them (default 256 MiB).
    pub host_memory: u64,
}

impl Default for WalkOptions {
    fn default() -> Self {
        Self {
            capacity: 1,
            page_size: 256,
            max_pages: None,
            tree_capacity: None,
            ray_slots: None,
            wave: None,
            host_memory: 256 << 20,
        }
    }
}

/// What a walked frame did.
#[derive(Clone, Debug)]
pub struct WalkFrame {
    /// Cells processed, in order, and loads of non-resident ones.
    pub picks: Vec<u32>,
    pub fetches: u64,
    /// Rays given (and, traced, created) and rays finished (left the box,
    /// or never in it; traced: every finished ray).
    pub created: u64,
    pub finished: u64,
    /// A traced frame's rays created and finished, per kind.
    pub created_kinds: RayCounts,
    pub finished_kinds: RayCounts,
    /// A traced frame's image: what its rays deposited, per pixel.
    pub pixels: Vec<[f32; 4]>,
    /// The march variant a traced frame ran.
    pub variant: Option<Variant>,
    /// Ray slots a traced frame used, of those it had.
    pub ray_slots: (u32, u32),
    /// Bytes of cell regions copied into the device pool (traced frames),
    /// and voxel reads outside the resident cell's region (must be 0).
    pub uploaded_bytes: u64,
    /// Fetches whose cell was still in its pool slot from an earlier
    /// frame of the same walker and volumes (nothing uploaded for them).
    pub fetches_kept: u64,
    pub pool_misses: u64,
    /// Brick records read for the cells fetched, and seconds the frame
    /// waited for them (reads ahead of need hide the rest).
    pub bricks_read: u64,
    pub brick_wait_s: f64,
    /// Ray steps the walk took.
    pub steps: u64,
    pub tree: CanonicalTree,
    /// Batches submitted (the start batch included).
    pub batches: u32,
    pub seconds: f64,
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
    args_newray: ComputePipeline,
    /// The scheduler of GPU-scheduled frames (`glsl/trace_schedule.comp`).
    schedule: ComputePipeline,
    /// The march variants (and new-ray stages: `true`) built so far, on
    /// first use.
    variants: Mutex<Vec<Built>>,
    /// The last frame's buffers, sets and cell pool, for the next
    /// (`kept.rs`).
    kept: Mutex<Option<Kept>>,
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
    /// The world the march traces, if any.
    scene: Option<SceneJob>,
    /// Ray slots (the rays given, or room for those a traced frame spawns).
    slots: u32,
    /// Each cell's voxel regions (traced frames).
    regions: Option<CellRegions>,
}

impl Job {
    /// `rays` (each in the place it starts) walking `grid`, tracing
    /// `scene` if given.
    fn grid(grid: &CellGrid, rays: &[(Place, TraceRay)], scene: Option<SceneJob>) -> Self {
        Job {
            slots: rays.len() as u32,
            regions: None,
            streams: RayStreams::pack(rays),
            outside: rays.iter().filter(|r| r.0 == Place::Outside).count() as u64,
            lo: grid.bounds.lo.extend(0.0).to_array(),
            hi: grid.bounds.hi.extend(0.0).to_array(),
            n: grid.n,
            longest: grid.n.iter().sum::<u32>() + 1,
            paths: None,
            scene,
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
        let q = |name: &str, mode: u32| {
            ComputePipeline::new(device, name, TRACE_QUEUE_SPV, &TYPES, &[mode])
        };
        let w = |name: &str, consts: &[u32]| {
            ComputePipeline::new(device, name, TRACE_WALK_SPV, &TYPES, consts)
        };
        Ok(Self {
            start: w("trace-start", &[1, 0])?,
            walk: w("trace-walk", &[0, 0])?,
            walk_paths: w("trace-walk-paths", &[0, 1])?,
            args_walk: q("trace-args-walk", ARGS_WALK)?,
            admin: q("trace-admin", ADMIN)?,
            scatter: q("trace-scatter", SCATTER)?,
            args_scatter: q("trace-args-scatter", ARGS_SCATTER)?,
            args_newray: q("trace-args-newray", ARGS_NEWRAY)?,
            schedule: ComputePipeline::new(
                device,
                "trace-schedule",
                TRACE_SCHEDULE_SPV,
                &TYPES,
                &[],
            )?,
            variants: Mutex::new(Vec::new()),
            kept: Mutex::new(None),
        })
    }

    /// The march pipeline of `variant` (or its new-ray stage), built on
    /// first use.
    fn variant_pipeline(
        &self,
        device: &Device,
        variant: Variant,
        new_rays: bool,
    ) -> Result<Arc<ComputePipeline>> {
        let mut built = self.variants.lock().expect("variants lock");
        if let Some((_, p)) = built.iter().find(|(v, _)| *v == (variant, new_rays)) {
            return Ok(Arc::clone(p));
        }
        let (stage, constants) = if new_rays {
            ("new-rays", variant.new_ray_constants())
        } else {
            ("march", variant.constants())
        };
        let name = format!("trace-{stage}[{}]", variant.names().join(","));
        let p = Arc::new(ComputePipeline::new(
            device,
            &name,
            TRACE_WALK_SPV,
            &TYPES,
            &constants,
        )?);
        built.push(((variant, new_rays), Arc::clone(&p)));
        Ok(p)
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

    /// Traces `rays` (eye rays, each in the place it starts, the outside
    /// region included) through `world` over `grid`, cell by cell as the
    /// CPU tracer does, picking cells with `scheduler`: samples, surfaces
    /// and the rays they spawn, all on the GPU, into the frame's
    /// `pixels`. Worlds the GPU cannot trace yet are an error
    /// ([`SceneJob::of`]).
    pub fn march(
        &self,
        device: &Device,
        world: &World,
        grid: &CellGrid,
        rays: &[(Place, TraceRay)],
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
    ) -> Result<WalkFrame> {
        let scene = SceneJob::of(world)?;
        let mut job = Job::grid(grid, rays, Some(scene));
        job.regions = Some(CellRegions::of(world, grid));
        job.slots = options.ray_slots.unwrap_or_else(|| {
            // A scene of eye rays only spawns none; volume shadows ask for
            // a shadow ray per light at every sample along the box.
            let lights = world.lights.len() as u64;
            let per_eye = if world.effects.eye_rays_only() {
                1
            } else {
                (2 + lights) * (u64::from(world.scene.image.max_depth) + 1)
            };
            let per_eye = if world.effects.volume_shadows {
                let b = world.bounds;
                let samples = ((b.hi - b.lo).length() / world.step).ceil() as u64;
                per_eye + lights * samples.min(4096)
            } else {
                per_eye
            };
            (rays.len() as u64 * per_eye).clamp(1024, 1 << 22) as u32
        });
        if (job.slots as usize) < rays.len() {
            return Err(Error::Unsupported(format!(
                "{} ray slots for {} eye rays (WalkOptions::ray_slots)",
                job.slots,
                rays.len()
            )));
        }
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
            slots: streams.len() as u32,
            regions: None,
            streams,
            outside,
            lo: [0.0; 4],
            hi: [1.0; 4],
            n: [cells, 1, 1],
            longest: paths.iter().map(|p| p.len() as u32).max().unwrap_or(1),
            paths: Some((flat, spans)),
            scene: None,
        };
        let mut frame = self.execute(device, job, scheduler, options)?;
        frame.created += outside;
        Ok(frame)
    }

    fn execute(
        &self,
        device: &Device,
        mut job: Job,
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
    ) -> Result<WalkFrame> {
        let clock = Instant::now();
        let cells = job.n.iter().product::<u32>() as usize;
        // The outside region's queue comes after the cells'.
        if cells >= MAX_CELLS as usize {
            return Err(Error::Unsupported(format!(
                "{cells} cells: the GPU tracer holds at most {}",
                MAX_CELLS - 1
            )));
        }
        let n = job.streams.len() as u32;
        let slots = job.slots.max(n);
        let page = options.page_size.max(1);
        let max_pages = options
            .max_pages
            .unwrap_or(slots.div_ceil(page) + cells as u32 + 2)
            .max(1);
        let tree_capacity = options
            .tree_capacity
            .unwrap_or(
                (4 * u64::from(n) * u64::from(job.longest))
                    .clamp(4096, 1 << 22)
                    .next_power_of_two() as u32,
            )
            .next_power_of_two();
        let mut params = TraceParams {
            lo: job.lo,
            hi: job.hi,
            n: [job.n[0], job.n[1], job.n[2], cells as u32],
            cell: ROOT,
            rays: n,
            page_size: page,
            max_pages,
            tree_capacity,
            exit_capacity: slots.max(1),
            free_head: 0,
            free_avail: 0,
        };
        let variant = match (&job.paths, &mut job.scene) {
            (Some(_), _) => Walk::Paths,
            (None, Some(scene)) => {
                let wave = options.wave.unwrap_or(WAVE).clamp(1, slots);
                // A sample's requests must fit in a wave, or no ray could
                // move on.
                let wave = wave.max(scene.header.misc[3] as u32);
                let pixels = scene.header.slots[2];
                scene.header.slots = [cells as u32, slots, pixels, wave];
                Walk::March(scene.variant)
            }
            (None, None) => Walk::Grid,
        };
        let extra = match variant {
            Walk::March(v) => Some(self.variant_pipeline(device, v, false)?),
            _ => None,
        };
        let new_rays = match variant {
            Walk::March(v) if v.volume_shadows => Some(self.variant_pipeline(device, v, true)?),
            _ => None,
        };
        // The cell pool: per volume, `K` slots of its largest region.
        let k = options.capacity.max(1) as u64;
        let mut pool = None;
        if let (Some(scene), Some(regions)) = (&mut job.scene, &job.regions) {
            let mut bases = Vec::new();
            let mut floats = 0u64;
            for (v, &voxels) in regions.slot_voxels.iter().enumerate() {
                scene.spans[v].off[1] = floats as u32;
                bases.push(floats);
                floats += k * voxels;
            }
            if floats > u64::from(u32::MAX) {
                return Err(Error::Unsupported(format!(
                    "a cell pool of {floats} voxels: use more cells or a smaller capacity"
                )));
            }
            pool = Some((bases, floats));
        }
        let pool_floats = pool.as_ref().map_or(1, |p| p.1);
        let sizes = binding_sizes(
            slots,
            &params,
            job.paths.as_ref(),
            job.scene.as_ref(),
            pool_floats,
        );
        let extra = extra.as_deref().unwrap_or(&self.walk);
        let stages = (extra, new_rays.as_deref().unwrap_or(&self.walk));
        let result = self.run_kept(
            device,
            &job,
            &mut params,
            &sizes,
            scheduler,
            options,
            (variant, stages),
            pool,
        );
        let mut frame = result?;
        if matches!(variant, Walk::March(_)) {
            // The eye rays were made on the host; the GPU counts the rest.
            frame.created_kinds.eye += u64::from(n);
            frame.created = frame.created_kinds.total();
            frame.finished = frame.finished_kinds.total();
        } else {
            frame.created = u64::from(n);
            frame.finished += job.outside;
        }
        frame.seconds = clock.elapsed().as_secs_f64();
        Ok(frame)
    }

    /// Runs the frame on the last frame's buffers, sets and cell pool when
    /// they fit it (new ones otherwise), and keeps them for the next.
    #[allow(clippy::too_many_arguments)]
    fn run_kept(
        &self,
        device: &Device,
        job: &Job,
        params: &mut TraceParams,
        sizes: &[(&'static str, u64); BINDINGS],
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
        (variant, stages): (Walk, (&ComputePipeline, &ComputePipeline)),
        pool: Option<(Vec<u64>, u64)>,
    ) -> Result<WalkFrame> {
        let slots = job.slots.max(job.streams.len() as u32);
        // The last frame's buffers and sets when they fit this one.
        let mut held = self.kept.lock().unwrap_or_else(|p| p.into_inner());
        let mut kept = match held.take() {
            Some(k) if k.fits(sizes, variant) => k,
            old => {
                if let Some(k) = old {
                    k.release(device);
                }
                self.keep(device, sizes, slots, variant, stages)?
            }
        };
        let result = (|| {
            let Kept {
                buffers,
                sets,
                readback,
                cells,
                iterations,
                ..
            } = &mut kept;
            buffers.upload(
                device,
                &job.streams,
                params,
                job.paths.as_ref(),
                job.scene.as_ref(),
            )?;
            let pool = match (&job.scene, &job.regions, pool) {
                (Some(scene), Some(regions), Some((bases, _))) => {
                    let k = options.capacity.max(1);
                    // The pool's contents serve this frame only if they are
                    // this frame's volumes, cut the same way.
                    let fresh = !cells.as_ref().is_some_and(|c| c.holds(scene, regions, k));
                    if fresh {
                        *cells = Some(KeptCells::new(scene, regions, k));
                    }
                    cells.as_mut().map(|kept| Pool {
                        bricks: CellBricks::new(&scene.sources, regions, options.host_memory),
                        scene,
                        regions,
                        bases,
                        slots: &mut kept.slots,
                    })
                }
                _ => {
                    *cells = None;
                    None
                }
            };
            self.frame(
                device,
                buffers,
                sets,
                readback,
                params,
                scheduler,
                options,
                (variant, stages),
                pool,
                iterations,
            )
        })();
        match &result {
            Ok(_) => *held = Some(kept),
            // What the pool holds is not known after a failed frame.
            Err(_) => kept.release(device),
        }
        drop(held);
        result
    }

    /// New buffers of `sizes`, every stage's set bound to them, and the
    /// queue readback: a frame's device state.
    fn keep(
        &self,
        device: &Device,
        sizes: &[(&'static str, u64); BINDINGS],
        slots: u32,
        variant: Walk,
        stages: (&ComputePipeline, &ComputePipeline),
    ) -> Result<Kept> {
        let counts = [vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::STORAGE_BUFFER)
            .descriptor_count((BINDINGS * STAGES) as u32)];
        // The last sets serve the frame's march variant and new-ray stage.
        let mut layouts: Vec<_> = self.fixed().iter().map(|p| p.set_layout).collect();
        layouts.extend([
            stages.0.set_layout,
            stages.1.set_layout,
            self.schedule.set_layout,
        ]);
        let buffers = Buffers::allocate(device, sizes, slots)?;
        let (dpool, sets) = match pool_with_sets(device, &counts, &layouts) {
            Ok(x) => x,
            Err(e) => {
                buffers.release(device);
                return Err(e);
            }
        };
        buffers.bind(device, &sets);
        let readback =
            device.create_buffer("trace queue readback", BufferDesc::readback(READBACK_BYTES));
        let readback = match readback {
            Ok(r) => r,
            Err(e) => {
                buffers.release(device);
                device.release_descriptor_pool_after(dpool, device.last_submission());
                return Err(e);
            }
        };
        Ok(Kept {
            sizes: *sizes,
            variant,
            buffers,
            dpool,
            sets,
            readback,
            cells: None,
            iterations: 0,
        })
    }

    /// Frees what the last frame kept for the next (its buffers and cell
    /// pool): the next frame starts from nothing resident. Frames of other
    /// volumes or sizes do this themselves.
    pub fn forget(&self, device: &Device) {
        let mut held = self.kept.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(k) = held.take() {
            k.release(device);
        }
    }

    fn fixed(&self) -> [&ComputePipeline; STAGES - 3] {
        [
            &self.start,
            &self.walk,
            &self.args_walk,
            &self.admin,
            &self.scatter,
            &self.args_scatter,
            &self.walk_paths,
            &self.args_newray,
        ]
    }

    #[allow(clippy::too_many_arguments)]
    fn frame(
        &self,
        device: &Device,
        b: &Buffers,
        sets: &[vk::DescriptorSet],
        readback: &Buffer,
        params: &mut TraceParams,
        scheduler: &mut dyn Scheduler,
        options: WalkOptions,
        (variant, stages): (Walk, (&ComputePipeline, &ComputePipeline)),
        mut pool: Option<Pool>,
        iterations: &mut u32,
    ) -> Result<WalkFrame> {
        if let Some(plan) = scheduler.as_plan().filter(|(l, _)| {
            options.capacity <= gpu_schedule::MAX_LRU && l.len() <= gpu_schedule::LIST_CAP as usize
        }) {
            let mut run = gpu_schedule::Run {
                b,
                sets,
                readback,
                variant,
                stages,
                iterations,
            };
            return self.frame_on_gpu(device, &mut run, params, plan, options, pool);
        }
        let cells = params.n[3] as usize;
        let mut uploaded = 0u64;
        let mut batches = 0u32;
        let mut one = |params: &mut TraceParams| -> Result<(Vec<usize>, [u32; 4])> {
            write_params(&b.all[0], params)?;
            let sub = device.submit("trace batch", |cmd| {
                self.record(
                    device,
                    cmd,
                    b,
                    sets,
                    Some(readback),
                    params,
                    variant,
                    stages,
                );
                Ok(())
            })?;
            device.wait(sub, Wait::TraceBatch)?;
            batches += 1;
            let bytes = readback
                .allocation
                .mapped_slice()
                .ok_or_else(|| Error::Unsupported("readback memory is not host-visible".into()))?;
            let words: &[u32] = bytemuck::cast_slice(&bytes[..READBACK_BYTES as usize]);
            // The cells' queue lengths, then the outside region's.
            let lens = words[..=cells].iter().map(|&l| l as usize).collect();
            let control: [u32; 4] = words[3 * MAX_CELLS as usize..][..4]
                .try_into()
                .expect("four words");
            check_overflow(control[0], params)?;
            // The free ray slots' ring: those taken leave its head, those
            // freed join its tail.
            let (freed, taken) = (
                words[3 * MAX_CELLS as usize + 4],
                words[3 * MAX_CELLS as usize + 5],
            );
            let taken = taken.min(params.free_avail);
            if b.slots > 0 {
                params.free_head =
                    ((u64::from(params.free_head) + u64::from(taken)) % u64::from(b.slots)) as u32;
            }
            params.free_avail = params.free_avail - taken + freed;
            Ok((lens, control))
        };
        // A batch, then the outside region drained, as the CPU tracer does
        // (walks never queue rays there).
        let mut batch = |params: &mut TraceParams| -> Result<(Vec<usize>, [u32; 4])> {
            let (mut lens, mut control) = one(params)?;
            let cell = params.cell;
            while lens[cells] > 0 {
                params.cell = cells as u32;
                (lens, control) = one(params)?;
            }
            params.cell = cell;
            Ok((lens, control))
        };
        let (mut lens, mut control) = batch(params)?;
        let mut lru = Lru::new(options.capacity);
        let (mut picks, mut fetches, mut kept) = (Vec::new(), 0u64, 0u64);
        while let Some(c) = scheduler.next_cell(&lens[..cells], lru.resident()) {
            if lens.get(c as usize).is_none_or(|&l| l == 0) || c as usize >= cells {
                continue; // a scheduler may name an empty cell: skipped
            }
            let fetched = lru.touch(c);
            fetches += u64::from(fetched);
            picks.push(c);
            params.cell = c;
            if let Some(pool) = &mut pool {
                let (bytes, _, loaded) =
                    pool.make_resident(device, b, c, lru.resident(), fetched)?;
                uploaded += bytes;
                kept += u64::from(fetched && !loaded);
                if let Some(n) = scheduler.upcoming() {
                    if !lru.resident().contains(&n) {
                        pool.read_ahead(n);
                    }
                }
            }
            while lens[c as usize] > 0 {
                (lens, control) = batch(params)?;
            }
        }
        let done = Walked {
            picks,
            fetches,
            kept,
            control,
            uploaded,
            batches,
        };
        assemble(device, b, params, variant, pool.as_ref(), done)
    }

    /// Records one batch: the start batch (`params.cell` is ROOT), the
    /// resident cell's, or (traced frames) the outside region's.
    #[allow(clippy::too_many_arguments)]
    fn record(
        &self,
        device: &Device,
        cmd: vk::CommandBuffer,
        b: &Buffers,
        sets: &[vk::DescriptorSet],
        readback: Option<&Buffer>,
        params: &TraceParams,
        variant: Walk,
        (extra, new_rays): (&ComputePipeline, &ComputePipeline),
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
                for binding in [5, 6, 11, 25] {
                    d.cmd_fill_buffer(cmd, b.raw(binding), 0, vk::WHOLE_SIZE, 0);
                }
            }
            d.cmd_fill_buffer(cmd, b.raw(10), 0, 16, 0); // exit count
            d.cmd_fill_buffer(cmd, b.raw(27), 0, 16, 0); // shadow requests
            d.cmd_fill_buffer(cmd, b.raw(28), 0, 16, 0); // slots freed and taken
            if !start {
                // Incoming counts (the start batch cleared all queues).
                let cells = u64::from(MAX_CELLS) * 4;
                d.cmd_fill_buffer(cmd, b.raw(6), 2 * cells, cells, 0);
            }
        }
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::COMPUTE_RW);
        if start {
            match variant {
                Walk::March(_) => {
                    let groups = params.rays.div_ceil(GROUP).clamp(1, 65_535);
                    extra.dispatch(device, cmd, sets[8], [groups, 1, 1]);
                }
                _ => {
                    let groups = params.rays.div_ceil(GROUP).clamp(1, 65_535);
                    self.start.dispatch(device, cmd, sets[0], [groups, 1, 1]);
                }
            }
        } else {
            self.args_walk.dispatch(device, cmd, sets[2], [1, 1, 1]);
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
            match variant {
                Walk::Grid => self.walk.dispatch_indirect(device, cmd, sets[1], args, 0),
                Walk::Paths => self
                    .walk_paths
                    .dispatch_indirect(device, cmd, sets[6], args, 0),
                Walk::March(_) => extra.dispatch_indirect(device, cmd, sets[8], args, 0),
            }
        }
        if matches!(variant, Walk::March(v) if v.volume_shadows) {
            // The wave of shadow rays the march asked for.
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
            self.args_newray.dispatch(device, cmd, sets[7], [1, 1, 1]);
            sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
            new_rays.dispatch_indirect(device, cmd, sets[9], args, 32);
        }
        // Exit records and incoming counts, then pages for them.
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
        self.admin.dispatch(device, cmd, sets[3], [1, 1, 1]);
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::COMPUTE_RW);
        self.args_scatter.dispatch(device, cmd, sets[5], [1, 1, 1]);
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::INDIRECT_AND_COMPUTE);
        self.scatter
            .dispatch_indirect(device, cmd, sets[4], args, 16);
        let Some(readback) = readback else {
            return;
        };
        sync::memory(device, cmd, sync::COMPUTE_RW, sync::TRANSFER_READ);
        let copies = [
            vk::BufferCopy::default().size(u64::from(MAX_CELLS) * 4),
            vk::BufferCopy::default().dst_offset(QUEUES_BYTES).size(16),
            vk::BufferCopy::default()
                .dst_offset(QUEUES_BYTES + 16)
                .size(16),
        ];
        unsafe {
            d.cmd_copy_buffer(cmd, b.raw(6), readback.raw, &copies[..1]);
            d.cmd_copy_buffer(cmd, b.raw(11), readback.raw, &copies[1..2]);
            d.cmd_copy_buffer(cmd, b.raw(28), readback.raw, &copies[2..]);
        }
        sync::memory(device, cmd, sync::TRANSFER_WRITE, sync::HOST_READ);
    }

    /// Destroys the pipelines; the caller guarantees no pending work.
    pub fn destroy(self, device: &Device) {
        if let Some(k) = self.kept.into_inner().unwrap_or_else(|p| p.into_inner()) {
            k.release(device);
        }
        for p in [
            self.start,
            self.walk,
            self.walk_paths,
            self.args_walk,
            self.admin,
            self.scatter,
            self.args_scatter,
            self.args_newray,
            self.schedule,
        ] {
            p.destroy(device);
        }
        for (_, p) in self.variants.into_inner().expect("variants lock") {
            // Frames hold their variant only while they run.
            if let Ok(p) = Arc::try_unwrap(p) {
                p.destroy(device);
            }
        }
    }
}

/// What a frame's loop (on the host or the GPU) did, before the read-back.
struct Walked {
    picks: Vec<u32>,
    fetches: u64,
    kept: u64,
    /// The control words: overflow, finished, tree nodes, steps.
    control: [u32; 4],
    uploaded: u64,
    batches: u32,
}

/// The frame's figures: the loop's, with the cell-tree and (traced
/// frames) the ray counts and the image read back.
fn assemble(
    device: &Device,
    b: &Buffers,
    params: &TraceParams,
    variant: Walk,
    pool: Option<&Pool>,
    w: Walked,
) -> Result<WalkFrame> {
    let (tree, traced) = b.read_back(device, params, variant)?;
    let mut frame = WalkFrame {
        picks: w.picks,
        fetches: w.fetches,
        created: 0,
        finished: u64::from(w.control[1]),
        created_kinds: RayCounts::default(),
        finished_kinds: RayCounts::default(),
        pixels: Vec::new(),
        variant: None,
        ray_slots: (0, 0),
        uploaded_bytes: w.uploaded,
        fetches_kept: w.kept,
        pool_misses: 0,
        bricks_read: pool.map_or(0, |p| p.bricks.bricks_read),
        brick_wait_s: pool.map_or(0.0, |p| p.bricks.wait_s),
        steps: u64::from(w.control[3]),
        tree,
        batches: w.batches,
        seconds: 0.0,
    };
    if let (Some(t), Walk::March(v)) = (traced, variant) {
        frame.created_kinds = t.created;
        frame.finished_kinds = t.finished;
        frame.pixels = t.pixels;
        frame.variant = Some(v);
        frame.ray_slots = (t.slots_used, b.slots);
        frame.pool_misses = u64::from(t.pool_misses);
    }
    Ok(frame)
}

/// A traced frame's cell pool: the scene's bricks and regions, where each
/// volume's slots start in the pool, and which cell each slot holds.
struct Pool<'a> {
    scene: &'a SceneJob,
    regions: &'a CellRegions,
    bricks: CellBricks,
    bases: Vec<u64>,
    /// Kept across frames: a slot may still hold a cell fetched again.
    slots: &'a mut Slots,
}

impl Pool<'_> {
    /// Makes cell `c` the resident one for the batches to come: its
    /// regions copied into a slot when it was fetched (`fetched`, as the
    /// LRU counted it; `resident` its resident set), and the table the
    /// march reads voxels through pointed at them (not copied when the
    /// slot still holds them). Returns bytes copied, the slot, and whether
    /// the cell was loaded.
    fn make_resident(
        &mut self,
        device: &Device,
        b: &Buffers,
        c: u32,
        resident: &[u32],
        fetched: bool,
    ) -> Result<(u64, usize, bool)> {
        let (slot, load) = self.slots.place(c, resident);
        // A cell the schedule fetches may still be in its slot from an
        // earlier frame; one it does not fetch always is.
        debug_assert!(fetched || !load, "slots follow the LRU");
        let mut table = [[0u32; 4]; 8];
        let mut bytes = 0;
        for (v, &(origin, size)) in self.regions.regions[c as usize].iter().enumerate() {
            let stride = self.regions.slot_voxels[v];
            let at = slot as u64 * stride;
            if load {
                let voxels = self.bricks.region(&self.scene.sources, v, (origin, size))?;
                let offset = (self.bases[v] + at) * 4;
                // Not waited for: the cell's next batch follows on the
                // queue and begins with a barrier from all earlier work.
                device.copy_through_staging(b.raw(19), offset, bytemuck::cast_slice(&voxels))?;
                bytes += voxels.len() as u64 * 4;
            }
            table[2 * v] = [origin[0], origin[1], origin[2], at as u32];
            table[2 * v + 1] = [size[0], size[1], size[2], 0];
        }
        write_mapped(&b.all[29], bytemuck::cast_slice(&table))?;
        Ok((bytes, slot, load))
    }

    /// Starts reading cell `c`'s bricks, which the scheduler expects to
    /// fetch next, while the GPU works on the resident cell.
    fn read_ahead(&mut self, c: u32) {
        if let Some(regions) = self.regions.regions.get(c as usize) {
            self.bricks.read_ahead(&self.scene.sources, regions);
        }
    }
}

/// A variant's pipeline: (variant, new-ray stage) and the pipeline.
type Built = ((Variant, bool), Arc<ComputePipeline>);

/// The storage-buffer bindings of every stage's set.
const TYPES: [vk::DescriptorType; BINDINGS] = [vk::DescriptorType::STORAGE_BUFFER; BINDINGS];

/// Which walk a frame's resident cells run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Walk {
    /// One step of the cell walk per batch, no samples.
    Grid,
    /// The next cell of each ray's fixed path.
    Paths,
    /// The tracer's march stage of this variant.
    March(Variant),
}
