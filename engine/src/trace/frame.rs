//! One GPU-traced frame of a volume scene, end to end: the CPU tracer's
//! eye rays placed in their first cells (rays that miss the box finish
//! where the CPU's outside region finishes them), the march stage over the
//! cells under a scheduler, and every ray's end deposited in ray order
//! into the image — what `flexblock trace --gpu` renders per frame.

use super::volume::finish_marched;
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
    /// The march: picks, fetches, ray steps, batches, time.
    pub walk: WalkFrame,
    /// Eye rays that missed the volume box (finished on the host).
    pub missed: u64,
}

/// Traces `world` seen by `camera` on the GPU over `grid` (see the module
/// note); worlds the march stage cannot trace yet are an error naming why.
pub fn trace_frame(
    walker: &GpuWalker,
    device: &Device,
    world: &World,
    grid: &CellGrid,
    camera: &Camera,
    scheduler: &mut dyn Scheduler,
    options: WalkOptions,
) -> Result<GpuTraced> {
    let (width, height) = world.image_size();
    let mut image = Image::new(width, height);
    let (rays, missed, at_once) = placed_eye_rays(world, grid, camera)?;
    let walk = walker.march(device, world, grid, &rays, scheduler, options)?;
    let marched = finish_marched(world, &walk.rays);
    for (pixel, d) in at_once.deposits.into_iter().chain(marched.deposits) {
        let px = &mut image.pixels[pixel as usize];
        for c in 0..4 {
            px[c] += d[c];
        }
    }
    Ok(GpuTraced {
        image,
        walk,
        missed,
    })
}

/// Eye rays in the places they start, the count of those that missed the
/// box, and what the missed ones deposited.
pub type PlacedRays = (Vec<(Place, TraceRay)>, u64, Out);

/// The CPU tracer's eye rays for `camera`, each moved into the first cell
/// it enters (as the CPU's outside region does); those that miss the box
/// finish there: their count and their deposits.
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
