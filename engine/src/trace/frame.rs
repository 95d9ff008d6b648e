//! One GPU-traced frame, end to end: the CPU tracer's eye rays, each in
//! the place it starts (a cell, or the outside region), traced on the GPU
//! under a scheduler — samples, surfaces, and the shadow, reflection and
//! refraction rays they spawn — each finished ray adding what it carries
//! into its pixel on the GPU, in fixed point, so a frame's image does not
//! depend on the order the GPU's invocations ran in. What `flexblock trace
//! --gpu` renders per frame.

use super::walker::{GpuWalker, WalkFrame, WalkOptions};
use crate::device::Device;
use crate::error::Result;
use flexblock_raytrace::cells::{CellGrid, Place};
use flexblock_raytrace::schedule::Scheduler;
use flexblock_raytrace::tracer::kernel::{advance, Out};
use flexblock_raytrace::tracer::{eye_ray, TraceRay};
use flexblock_raytrace::world::World;
use flexblock_raytrace::{Camera, Image};

/// A frame the GPU traced.
#[derive(Debug)]
pub struct GpuTraced {
    pub image: Image,
    /// The trace: picks, fetches, ray counts, batches, time.
    pub walk: WalkFrame,
    /// Its submissions and host waits.
    pub host: crate::HostCounters,
}

/// Traces `world` seen by `camera` on the GPU over `grid` (see the module
/// note); worlds the GPU cannot trace yet are an error naming why.
pub fn trace_frame(
    walker: &GpuWalker,
    device: &Device,
    world: &World,
    grid: &CellGrid,
    camera: &Camera,
    scheduler: &mut dyn Scheduler,
    options: WalkOptions,
) -> Result<GpuTraced> {
    let counted = device.counters();
    let (width, height) = world.image_size();
    let gen = camera.rays(width, height)?;
    let mut rays = Vec::with_capacity((width * height) as usize);
    for y in 0..height {
        for x in 0..width {
            rays.push(eye_ray(world, grid, gen.ray(x, y), y * width + x));
        }
    }
    let mut walk = walker.march(device, world, grid, &rays, scheduler, options)?;
    let mut image = Image::new(width, height);
    image.pixels = std::mem::take(&mut walk.pixels);
    let host = device.counters().since(&counted);
    Ok(GpuTraced { image, walk, host })
}

/// Eye rays in the places they start, the count of those that missed the
/// box, and what the missed ones deposited.
pub type PlacedRays = (Vec<(Place, TraceRay)>, u64, Out);

/// The CPU tracer's eye rays for `camera`, each moved into the first cell
/// it enters (as the CPU's outside region does); those that miss the box
/// finish there: their count and their deposits. What the fixed-path
/// kernel ([`GpuWalker::walk`]) walks; [`trace_frame`] hands the GPU the
/// eye rays as they start instead.
pub fn placed_eye_rays(world: &World, grid: &CellGrid, camera: &Camera) -> Result<PlacedRays> {
    let (width, height) = world.image_size();
    let gen = camera.rays(width, height)?;
    let mut rays = Vec::new();
    let mut missed = 0;
    let mut at_once = Out::new(false);
    for y in 0..height {
        for x in 0..width {
            let (place, r) = eye_ray(world, grid, gen.ray(x, y), y * width + x);
            if place != Place::Outside {
                rays.push((place, r));
                continue;
            }
            let mut out = Out::new(false);
            advance(world, grid, r, Place::Outside, &mut out);
            match out.next.pop() {
                Some(placed) => rays.push(placed),
                None => {
                    missed += 1;
                    at_once.deposits.append(&mut out.deposits);
                }
            }
        }
    }
    Ok((rays, missed, at_once))
}
