//! The per-cell queue tracer (docs/algorithms.md §10): eye rays are queued in
//! the place they start; a scheduler picks the cell to make resident; a
//! resident cell runs every ray in its queue, and the rays spawned there
//! that stay there, before it can be replaced. Rays leaving go to the
//! queue of the place they enter. The outside region (where the mirrors
//! live) is always resident: its queue is drained after every batch, so a
//! ray that leaves a cell, meets a mirror and comes back is served in the
//! same residency — and keeps its cell-tree node (only a change of cell
//! makes a new node). Loading a cell that is not resident is a fetch;
//! with a capacity above one cell the least recently used cell is evicted
//! ([`Lru`]).
//!
//! Rays in one batch run in parallel (rayon); their outputs are merged in
//! batch order, so a frame is deterministic for a given scheduler.

use super::kernel::{advance, Out, Tally};
use super::ray::{RayCounts, RayKind, TraceRay};
use crate::cells::{CellGrid, Place};
use crate::celltree::{CellTree, ROOT};
use crate::celltree_ranks::PartTree;
use crate::residency::Lru;
use crate::schedule::Scheduler;
use crate::world::World;
use crate::{Camera, Image, Result};
use glam::Vec3;
use rayon::prelude::*;
use std::time::Instant;

/// Rays per parallel work item.
const CHUNK: usize = 256;

/// How a frame is traced.
#[derive(Clone, Copy, Debug)]
pub struct TraceOptions {
    /// Cells resident at once (1 as in the original model).
    pub capacity: usize,
    /// Build the cell-tree while tracing.
    pub build_tree: bool,
    /// Record every ray id created and finished (tests).
    pub audit: bool,
}

impl Default for TraceOptions {
    fn default() -> Self {
        Self {
            capacity: 1,
            build_tree: true,
            audit: false,
        }
    }
}

/// One traced frame.
#[derive(Debug)]
pub struct Frame {
    pub image: Image,
    pub created: RayCounts,
    pub finished: RayCounts,
    /// Loads of non-resident cells.
    pub fetches: u64,
    /// Cells processed (picked with work), resident or not.
    pub cells_processed: u64,
    /// The cells processed, in order.
    pub picks: Vec<u32>,
    /// Picks made by max-work after a peeled schedule ran out.
    pub leftover_picks: u32,
    pub tree: CellTree,
    /// Seconds spent building the cell-tree, and tracing in all.
    pub tree_seconds: f64,
    pub seconds: f64,
    /// Ray ids created and finished, with [`TraceOptions::audit`].
    pub audit: Option<(Vec<u64>, Vec<u64>)>,
}

/// The queue tracer over a world and a grid of cells.
#[derive(Debug)]
pub struct QueueTracer<'w> {
    pub world: &'w World,
    pub grid: CellGrid,
    pub options: TraceOptions,
    /// Image width and height (the scene's by default).
    pub size: (u32, u32),
}

/// A frame in progress: queues, tallies, residency. A whole frame's, or
/// one rank's share of a frame traced across ranks (see [`Part`]).
pub(super) struct State {
    queues: Vec<Vec<TraceRay>>,
    outside: Vec<TraceRay>,
    tally: Tally,
    tree: TreeBuild,
    tree_seconds: f64,
    /// Cells this rank owns (`None`: all); a ray entering another cell
    /// goes to `outbox` instead of a queue.
    owned: Option<Vec<bool>>,
    pub(super) outbox: Vec<(u32, TraceRay)>,
    lru: Lru,
    fetches: u64,
    processed: u64,
    picks: Vec<u32>,
    start: Instant,
}

/// The cell-tree a frame builds: none, one process's, or one rank's part.
enum TreeBuild {
    Off,
    Whole(CellTree),
    Part(PartTree),
}

impl State {
    fn owns(&self, c: u32) -> bool {
        self.owned.as_ref().is_none_or(|o| o[c as usize])
    }

    /// Queues a ray that rank `from` sent into owned cell `c`: its tag is
    /// `from`'s, so its node here is the child of that rank's node.
    pub(super) fn receive(&mut self, from: usize, c: u32, mut r: TraceRay) {
        if let TreeBuild::Part(p) = &mut self.tree {
            let clock = Instant::now();
            r.tag = p.enter(PartTree::sender(from, r.tag), c);
            self.tree_seconds += clock.elapsed().as_secs_f64();
        }
        self.queues[c as usize].push(r);
    }

    /// This rank's part of the cell-tree, when one is built.
    pub(super) fn part_tree(&self) -> Option<&PartTree> {
        match &self.tree {
            TreeBuild::Part(p) => Some(p),
            _ => None,
        }
    }

    /// Rays created and finished so far.
    pub(super) fn counts(&self) -> (&RayCounts, &RayCounts) {
        (&self.tally.created, &self.tally.finished)
    }

    /// Takes a batch's output in: deposits, counts, and each ray that goes
    /// on into the queue of its place, with its cell-tree tag.
    fn merge(&mut self, outs: Vec<Out>) {
        for o in outs {
            let mut next = self.tally.absorb(o);
            // Only a change of cell makes a node (see the module note);
            // across ranks, the owner of the cell entered makes it.
            let clock = Instant::now();
            for (place, r) in &mut next {
                let Place::Cell(c) = *place else { continue };
                match &mut self.tree {
                    TreeBuild::Off => break,
                    TreeBuild::Whole(t) => {
                        if r.tag == ROOT || t.node(r.tag).0 != c {
                            r.tag = t.enter(r.tag, c);
                        }
                    }
                    TreeBuild::Part(p) => {
                        let owned = self.owned.as_ref().is_none_or(|o| o[c as usize]);
                        if owned && (r.tag == ROOT || p.cell(r.tag) != c) {
                            r.tag = p.enter(p.global(r.tag), c);
                        }
                    }
                }
            }
            self.tree_seconds += clock.elapsed().as_secs_f64();
            for (place, r) in next {
                match place {
                    Place::Cell(c) if !self.owns(c) => self.outbox.push((c, r)),
                    Place::Cell(c) => self.queues[c as usize].push(r),
                    Place::Outside => self.outside.push(r),
                }
            }
        }
    }
}

impl<'w> QueueTracer<'w> {
    /// A tracer for `world` with cells `grid`.
    pub fn new(world: &'w World, grid: CellGrid, options: TraceOptions) -> Self {
        Self {
            world,
            grid,
            options,
            size: world.image_size(),
        }
    }

    fn run(&self, batch: Vec<TraceRay>, place: Place) -> Vec<Out> {
        let (world, grid, audit) = (self.world, &self.grid, self.options.audit);
        batch
            .par_chunks(CHUNK)
            .map(|chunk| {
                let mut out = Out::new(audit);
                for &r in chunk {
                    advance(world, grid, r, place, &mut out);
                }
                out
            })
            .collect()
    }

    pub(super) fn drain_outside(&self, st: &mut State) {
        while !st.outside.is_empty() {
            let batch = std::mem::take(&mut st.outside);
            let outs = self.run(batch, Place::Outside);
            st.merge(outs);
        }
    }

    /// Traces one frame seen by `camera`, picking cells with `scheduler`.
    pub fn trace(&self, camera: &Camera, scheduler: &mut dyn Scheduler) -> Result<Frame> {
        let mut st = self.begin(camera, None, None, &|_| true)?;
        self.work(&mut st, scheduler);
        Ok(self.finish(st, camera, scheduler))
    }

    /// A frame's state with the eye rays of the pixels `mine` accepts
    /// queued (in the cells of `owned`, or every cell when `None`); `rank`
    /// names the rank of a share traced across ranks.
    pub(super) fn begin(
        &self,
        camera: &Camera,
        rank: Option<usize>,
        owned: Option<Vec<bool>>,
        mine: &dyn Fn(u32) -> bool,
    ) -> Result<State> {
        let start = Instant::now();
        let (w, h) = self.size;
        let gen = camera.rays(w, h)?;
        let mut st = State {
            queues: vec![Vec::new(); self.grid.len()],
            outside: Vec::new(),
            tally: Tally::new((w * h) as usize, self.options.audit),
            tree: match (self.options.build_tree, rank) {
                (false, _) => TreeBuild::Off,
                (true, None) => TreeBuild::Whole(CellTree::new()),
                (true, Some(r)) => TreeBuild::Part(PartTree::new(r)),
            },
            tree_seconds: 0.0,
            owned,
            outbox: Vec::new(),
            lru: Lru::new(self.options.capacity),
            fetches: 0,
            processed: 0,
            picks: Vec::new(),
            start,
        };
        let mut first = Out::new(self.options.audit);
        for y in 0..h {
            for x in 0..w {
                let pixel = y * w + x;
                if !mine(pixel) {
                    continue;
                }
                let (place, r) = eye_ray(self.world, &self.grid, gen.ray(x, y), pixel);
                first.created(&r);
                first.next.push((place, r));
            }
        }
        st.merge(vec![first]);
        Ok(st)
    }

    /// Runs every queued ray (and all they spawn) to its end or out of the
    /// owned cells, picking cells with `scheduler`.
    pub(super) fn work(&self, st: &mut State, scheduler: &mut dyn Scheduler) {
        loop {
            self.drain_outside(st);
            let lens: Vec<usize> = st.queues.iter().map(Vec::len).collect();
            let Some(c) = scheduler.next_cell(&lens, st.lru.resident()) else {
                break;
            };
            if st.queues[c as usize].is_empty() {
                continue; // a scheduler may name an empty cell: skipped
            }
            st.fetches += u64::from(st.lru.touch(c));
            st.processed += 1;
            st.picks.push(c);
            while !st.queues[c as usize].is_empty() {
                let batch = std::mem::take(&mut st.queues[c as usize]);
                let outs = self.run(batch, Place::Cell(c));
                st.merge(outs);
                self.drain_outside(st);
            }
        }
    }

    /// The frame `st` traced.
    pub(super) fn finish(&self, st: State, camera: &Camera, scheduler: &dyn Scheduler) -> Frame {
        let (w, h) = self.size;
        let mut image = Image::new(w, h);
        image.pixels = st.tally.pixels;
        let m = &mut image.metadata;
        m.set("renderer", "flexblock queue tracer (CPU)");
        m.set("camera", camera.describe());
        m.set("effects", self.world.effects.names().join(","));
        m.set(
            "cells",
            format!("{}x{}x{}", self.grid.n[0], self.grid.n[1], self.grid.n[2]),
        );
        m.set("step", self.world.step);
        Frame {
            image,
            created: st.tally.created,
            finished: st.tally.finished,
            fetches: st.fetches,
            cells_processed: st.processed,
            picks: st.picks,
            leftover_picks: scheduler.leftover_picks(),
            tree: match st.tree {
                TreeBuild::Whole(t) => t,
                _ => CellTree::new(),
            },
            tree_seconds: st.tree_seconds,
            seconds: st.start.elapsed().as_secs_f64(),
            audit: st.tally.audit,
        }
    }
}

/// The eye ray of `pixel`, with the place it starts in.
pub fn eye_ray(world: &World, grid: &CellGrid, ray: crate::Ray, pixel: u32) -> (Place, TraceRay) {
    TraceRay::new(
        world,
        grid,
        ray,
        RayKind::Eye,
        0,
        pixel,
        super::ray::child_id(0x00e7_e000, u64::from(pixel)),
        Vec3::ONE,
        0.0,
    )
}
