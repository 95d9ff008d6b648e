//! The direct reference tracer: every eye ray traced depth first to its
//! end, and what it spawns recursively — no queues, no cells, no
//! cell-tree. It runs the same per-ray kernel as the queue tracer, in
//! another order; the two must make the same image and the same rays.

use super::kernel::{run_whole, Out, Tally};
use super::queues::{eye_ray, Frame};
use super::ray::TraceRay;
use crate::cells::CellGrid;
use crate::celltree::CellTree;
use crate::world::World;
use crate::{Camera, Image, Result};
use rayon::prelude::*;
use std::time::Instant;

/// The direct reference: every eye ray traced depth-first to the end, its
/// spawned rays recursively, with no queues, cells or tree.
pub fn trace_recursive(
    world: &World,
    grid: &CellGrid,
    camera: &Camera,
    audit: bool,
) -> Result<Frame> {
    let start = Instant::now();
    let (w, h) = world.image_size();
    let gen = camera.rays(w, h)?;
    let rows: Vec<Out> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = Out::new(audit);
            for x in 0..w {
                let (_, r) = eye_ray(world, grid, gen.ray(x, y), y * w + x);
                out.created(&r);
                recurse(world, grid, r, &mut out);
            }
            out
        })
        .collect();
    let mut tally = Tally::new((w * h) as usize, audit);
    for o in rows {
        tally.absorb(o);
    }
    let mut image = Image::new(w, h);
    image.pixels = tally.pixels;
    Ok(Frame {
        image,
        created: tally.created,
        finished: tally.finished,
        fetches: 0,
        cells_processed: 0,
        picks: Vec::new(),
        leftover_picks: 0,
        tree: CellTree::new(),
        tree_seconds: 0.0,
        seconds: start.elapsed().as_secs_f64(),
        audit: tally.audit,
    })
}

/// One ray and, depth first, everything it spawns.
fn recurse(world: &World, grid: &CellGrid, r: TraceRay, out: &mut Out) {
    let before = out.next.len();
    run_whole(world, grid, r, out);
    let spawned: Vec<TraceRay> = out.next.drain(before..).map(|(_, r)| r).collect();
    for child in spawned {
        recurse(world, grid, child, out);
    }
}
