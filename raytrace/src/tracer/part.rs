//! One rank's share of a frame traced across ranks (docs/algorithms.md §15):
//! the cells are dealt to ranks in contiguous runs of their index
//! ([`cell_owner`]); a rank creates the eye rays of its pixels, runs the
//! queues of its own cells (the outside region, geometry only, is resident
//! on every rank) and hands back every ray that enters another rank's cell
//! ([`Part::run`]), to be sent — bit for bit ([`encode_rays`]) — to that
//! cell's owner. Run the rounds until the global created and finished
//! counts agree, then sum the ranks' images: the single-process frame, to
//! the rounding of that sum, with the same ray counts. A ray's work does
//! not depend on where or when it runs, so only deposit order differs.
//!
//! The first round only places the eye rays (and runs the outside region
//! they start in), so every ray of one of the root's cell-tree children is
//! on its cell's owner before any cell is processed — and, by induction,
//! every node's rays are queued together. Each rank builds the nodes of
//! its own cells ([`crate::celltree_ranks`]); gathered, they are the tree
//! one process builds, and a schedule planned from it is followed by every
//! rank with [`crate::schedule::PlanShare`].

use super::queues::{QueueTracer, State};
use super::ray::{RayCounts, RayKind, TraceRay};
use crate::celltree_ranks::PartTree;
use crate::error::Error;
use crate::geometry::Ray;
use crate::schedule::Scheduler;
use crate::world::MAX_VOLUMES;
use crate::{Camera, Result};
use glam::Vec3;

/// The rank owning cell `cell` of `cells` when `ranks` share them: cells
/// in index order, dealt in contiguous runs of (nearly) equal length.
pub fn cell_owner(cell: u32, cells: usize, ranks: usize) -> usize {
    (cell as usize * ranks) / cells.max(1)
}

/// One rank's frame in progress.
pub struct Part {
    st: State,
    /// The eye rays are placed (the first [`Part::run`] did it).
    placed: bool,
}

impl std::fmt::Debug for Part {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (c, d) = self.st.counts();
        write!(
            f,
            "Part {{ created: {}, finished: {} }}",
            c.total(),
            d.total()
        )
    }
}

impl QueueTracer<'_> {
    /// Rank `rank` of `ranks`' share of the frame seen by `camera`: it owns
    /// the cells [`cell_owner`] gives it and creates the eye rays of pixels
    /// `p` with `p mod ranks == rank`.
    pub fn part(&self, camera: &Camera, rank: usize, ranks: usize) -> Result<Part> {
        if rank >= ranks {
            return Err(Error::invalid("rank", format!("{rank} of {ranks} ranks")));
        }
        let n = self.grid.len();
        let owned = (0..n as u32)
            .map(|c| cell_owner(c, n, ranks) == rank)
            .collect();
        let r = rank as u32;
        let k = ranks as u32;
        let st = self.begin(camera, Some(rank), Some(owned), &|p| p % k == r)?;
        Ok(Part { st, placed: false })
    }
}

impl Part {
    /// One round: queues `incoming[r]` (the rays rank `r` sent into this
    /// rank's cells, with those cells), then runs every queue dry — in the
    /// first round, only the outside region the eye rays start in —;
    /// returns the rays that entered other ranks' cells, with those cells.
    pub fn run(
        &mut self,
        tracer: &QueueTracer<'_>,
        scheduler: &mut dyn Scheduler,
        incoming: Vec<Vec<(u32, TraceRay)>>,
    ) -> Result<Vec<(u32, TraceRay)>> {
        for (from, rays) in incoming.into_iter().enumerate() {
            for (c, r) in rays {
                if c as usize >= tracer.grid.len() {
                    return Err(Error::invalid(
                        "ray cell",
                        format!("cell {c} of {} from rank {from}", tracer.grid.len()),
                    ));
                }
                self.st.receive(from, c, r);
            }
        }
        if self.placed {
            tracer.work(&mut self.st, scheduler);
        } else {
            tracer.drain_outside(&mut self.st);
            self.placed = true;
        }
        Ok(std::mem::take(&mut self.st.outbox))
    }

    /// This rank's part of the frame's cell-tree so far (`None` when the
    /// tracer builds none): gather the ranks' parts and
    /// [`crate::celltree_ranks::merge`] them for the frame's tree.
    pub fn tree(&self) -> Option<&PartTree> {
        self.st.part_tree()
    }

    /// Rays created and finished on this rank so far.
    pub fn counts(&self) -> (RayCounts, RayCounts) {
        let (c, f) = self.st.counts();
        (*c, *f)
    }

    /// This rank's frame: its deposits (sum the ranks' images for the
    /// frame), its counts, fetches and picks.
    pub fn finish(
        self,
        tracer: &QueueTracer<'_>,
        camera: &Camera,
        scheduler: &dyn Scheduler,
    ) -> super::Frame {
        tracer.finish(self.st, camera, scheduler)
    }
}

/// Bytes of one ray with its cell on the wire.
pub const RAY_BYTES: usize =
    4 + 24 + 2 + 4 + 8 + 12 + 4 + 12 + 4 + 8 + 8 + 1 + 4 + 4 + 12 + 12 + 4 + 4 * MAX_VOLUMES + 4;

/// Appends `rays` (each with the cell it enters), every field bit for bit.
pub fn encode_rays(rays: &[(u32, TraceRay)], out: &mut Vec<u8>) {
    out.reserve(rays.len() * RAY_BYTES);
    let v3 = |out: &mut Vec<u8>, v: Vec3| {
        for c in v.to_array() {
            out.extend_from_slice(&c.to_le_bytes());
        }
    };
    for (cell, r) in rays {
        out.extend_from_slice(&cell.to_le_bytes());
        v3(out, r.ray.origin);
        v3(out, r.ray.dir);
        out.push(match r.kind {
            RayKind::Eye => 0,
            RayKind::Shadow => 1,
            RayKind::Reflection => 2,
            RayKind::Refraction => 3,
        });
        out.push(r.depth);
        out.extend_from_slice(&r.pixel.to_le_bytes());
        out.extend_from_slice(&r.id.to_le_bytes());
        v3(out, r.weight);
        out.extend_from_slice(&r.alpha.to_le_bytes());
        v3(out, r.color);
        out.extend_from_slice(&r.alpha_stop.to_le_bytes());
        out.extend_from_slice(&r.next_k.to_le_bytes());
        out.extend_from_slice(&r.box_in.to_le_bytes());
        out.extend_from_slice(&r.box_out.to_le_bytes());
        out.push(u8::from(r.entered));
        out.extend_from_slice(&r.t_end.to_le_bytes());
        out.extend_from_slice(&r.hit.to_le_bytes());
        v3(out, r.hit_normal);
        v3(out, r.at);
        out.extend_from_slice(&r.t_at.to_le_bytes());
        for p in r.prev {
            out.extend_from_slice(&p.to_le_bytes());
        }
        out.extend_from_slice(&r.tag.to_le_bytes());
    }
}

/// Reads rays written by [`encode_rays`]; `pixels` bounds their pixels.
pub fn decode_rays(bytes: &[u8], pixels: u32) -> Result<Vec<(u32, TraceRay)>> {
    if !bytes.len().is_multiple_of(RAY_BYTES) {
        return Err(Error::invalid(
            "rays",
            format!(
                "{} bytes is not a whole number of {RAY_BYTES}-byte rays",
                bytes.len()
            ),
        ));
    }
    bytes
        .chunks_exact(RAY_BYTES)
        .map(|b| decode_one(&mut Cursor { b, at: 0 }, pixels))
        .collect()
}

/// Reads fixed-size fields of one ray (its length is checked first).
struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.b[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn v3(&mut self) -> Vec3 {
        Vec3::new(self.f32(), self.f32(), self.f32())
    }
}

fn decode_one(c: &mut Cursor<'_>, pixels: u32) -> Result<(u32, TraceRay)> {
    let cell = c.u32();
    let ray = Ray {
        origin: c.v3(),
        dir: c.v3(),
    };
    let kind = match c.u8() {
        0 => RayKind::Eye,
        1 => RayKind::Shadow,
        2 => RayKind::Reflection,
        3 => RayKind::Refraction,
        k => return Err(Error::invalid("ray kind", format!("{k} (0–3)"))),
    };
    let depth = c.u8();
    let pixel = c.u32();
    if pixel >= pixels {
        return Err(Error::invalid("ray pixel", format!("{pixel} of {pixels}")));
    }
    let r = TraceRay {
        ray,
        kind,
        depth,
        pixel,
        id: c.u64(),
        weight: c.v3(),
        alpha: c.f32(),
        color: c.v3(),
        alpha_stop: c.f32(),
        next_k: c.u64(),
        box_in: c.f32(),
        box_out: c.f32(),
        entered: c.u8() != 0,
        t_end: c.f32(),
        hit: c.u32(),
        hit_normal: c.v3(),
        at: c.v3(),
        t_at: c.f32(),
        prev: std::array::from_fn(|_| c.f32()),
        tag: c.u32(),
    };
    Ok((cell, r))
}
