//! Empty-space skipping for marching: a volume is cut into blocks of 8³
//! voxels, and a block is *empty* when no sample in it can be visible —
//! the transfer function is transparent over the block's whole value range
//! (taken over the block and a one-voxel apron, so trilinear samples near
//! its faces are covered, whatever the rounding), no voxel is missing
//! (NaN), and a declared iso-surface value lies outside the range (no
//! crossing inside). A ray in empty blocks of every volume it is in jumps
//! to the first sample past them; samples skipped are exactly those that
//! add nothing, so images do not change (the tracer is tested against the
//! ray caster, which does not skip). The same test lets a ray pass through
//! a cell in which all its samples are empty without being queued there
//! ([`pass_empty`]).

use super::kernel::{inside, leave_cell, tolerant};
use super::ray::{first_sample_from, sample_t, RayKind, TraceRay};
use crate::cells::{CellGrid, Place};
use crate::world::{SceneVolume, World};
use crate::{Aabb, Ray};
use glam::Vec3;

/// Voxels per block edge.
pub const BLOCK: u32 = 8;

/// The empty blocks of one volume.
#[derive(Clone, Debug, Default)]
pub struct EmptyBlocks {
    n: [u32; 3],
    empty: Vec<bool>,
}

impl EmptyBlocks {
    /// Finds the empty blocks of `v`.
    pub fn new(v: &SceneVolume) -> Self {
        if let Some(cache) = v.data.bricks() {
            return Self::of_ranges(v, cache.source().ranges());
        }
        let d = v.data.geometry().dims;
        let values = v.data.values();
        let n = d.map(|x| x.div_ceil(BLOCK));
        let mut empty = Vec::with_capacity((n[0] * n[1] * n[2]) as usize);
        for bz in 0..n[2] {
            for by in 0..n[1] {
                for bx in 0..n[0] {
                    let range = |b: u32, a: usize| {
                        let lo = (b * BLOCK).saturating_sub(1);
                        let hi = ((b + 1) * BLOCK + 1).min(d[a] - 1);
                        lo..=hi
                    };
                    let (mut lo, mut hi, mut nan) = (f32::INFINITY, f32::NEG_INFINITY, false);
                    for z in range(bz, 2) {
                        for y in range(by, 1) {
                            let row = ((z * d[1] + y) * d[0]) as usize;
                            for x in range(bx, 0) {
                                let val = values[row + x as usize];
                                nan |= val.is_nan();
                                lo = lo.min(val);
                                hi = hi.max(val);
                            }
                        }
                    }
                    let iso_inside = v.iso.is_some_and(|(iso, _)| iso >= lo && iso <= hi);
                    empty.push(!nan && !iso_inside && v.tf.max_alpha(lo, hi) <= 0.0);
                }
            }
        }
        Self { n, empty }
    }

    /// The empty blocks of a volume read through bricks, from its source's
    /// block ranges (no voxel is read): a block's grown range covers it and
    /// its neighbours, more than the one voxel around it a sample there can
    /// read, so a block found empty is empty; missing data (an infinite
    /// range) is never empty.
    fn of_ranges(v: &SceneVolume, ranges: &flexblock_partition::BlockRanges) -> Self {
        debug_assert_eq!(BLOCK, flexblock_partition::bricksrc::BLOCK);
        let n = ranges.block_grid();
        let mut empty = Vec::with_capacity((n[0] * n[1] * n[2]) as usize);
        for bz in 0..n[2] {
            for by in 0..n[1] {
                for bx in 0..n[0] {
                    let r = ranges.grown_block_now([bx, by, bz]);
                    let (lo, hi) = if r.is_empty() {
                        (0.0, 0.0)
                    } else {
                        (r.lo, r.hi)
                    };
                    let finite = lo.is_finite() && hi.is_finite();
                    let iso_inside = v.iso.is_some_and(|(iso, _)| iso >= lo && iso <= hi);
                    empty.push(finite && !iso_inside && v.tf.max_alpha(lo, hi) <= 0.0);
                }
            }
        }
        Self { n, empty }
    }

    /// Blocks per axis and, x fastest, whether each is empty (no blocks:
    /// skipping is off for the volume).
    pub fn grid(&self) -> ([u32; 3], &[bool]) {
        (self.n, &self.empty)
    }

    /// When world point `p` lies in an empty block of `v`: the parameter
    /// where `ray` leaves that block.
    pub fn empty_until(&self, v: &SceneVolume, ray: &Ray, p: Vec3) -> Option<f32> {
        if self.empty.is_empty() {
            return None;
        }
        let g = v.data.geometry();
        let u = g.to_voxel(p);
        let b: [u32; 3] =
            std::array::from_fn(|a| ((u[a].max(0.0) / BLOCK as f32) as u32).min(self.n[a] - 1));
        if !self.empty[((b[2] * self.n[1] + b[1]) * self.n[0] + b[0]) as usize] {
            return None;
        }
        let mut t_exit = f32::INFINITY;
        for (a, &ba) in b.iter().enumerate() {
            let d = ray.dir[a];
            if d == 0.0 {
                continue;
            }
            let face = if d > 0.0 {
                if ba + 1 == self.n[a] {
                    g.dims[a] as f32 - 0.5
                } else {
                    ((ba + 1) * BLOCK) as f32
                }
            } else if ba == 0 {
                -0.5
            } else {
                (ba * BLOCK) as f32
            };
            let world = g.origin[a] + face * g.spacing[a];
            t_exit = t_exit.min((world - ray.origin[a]) / d);
        }
        Some(t_exit)
    }
}

/// Where `ray` enters box `b` after parameter `t` (`None`: it does not).
pub fn entry_after(b: &Aabb, ray: &Ray, t: f32) -> Option<f32> {
    let (t0, t1) = b.clip(ray)?;
    (t0 > t && t0 <= t1).then_some(t0)
}

/// After the sample at `t` (point `p`): when every volume holding `p` is
/// in an empty block there, and no other volume's box starts before the
/// blocks end, jumps the sample index past those blocks (not past `end`),
/// keeping the iso-surface state as if the samples had been taken.
pub(super) fn skip_empty(world: &World, r: &mut TraceRay, t: f32, p: Vec3, end: f32) {
    let Some(run) = empty_run(world, &r.ray, t, p) else {
        return;
    };
    let run = run.min(end);
    let step = world.step;
    let next = first_sample_from(r.next_k, run, step);
    if next == r.next_k {
        return;
    }
    let k = next - 1; // the last sample skipped
    r.next_k = next;
    if r.kind == RayKind::Shadow {
        return;
    }
    let q = r.ray.origin + sample_t(k, step) * r.ray.dir;
    for (i, v) in world.volumes.iter().enumerate() {
        if v.iso.is_some() {
            r.prev[i] = if v.keeps(q) {
                v.data.sample(v.data.geometry().to_voxel(q))
            } else {
                f32::NAN
            };
        }
    }
}

/// When every volume holding `p` (at parameter `t` of `ray`) is in an
/// empty block there: the parameter up to which samples stay empty — the
/// nearest block exit, or a little before another volume's box begins.
fn empty_run(world: &World, ray: &Ray, t: f32, p: Vec3) -> Option<f32> {
    let margin = 1e-4 * t.abs() + 1e-3 * world.step;
    let mut run = f32::INFINITY;
    for v in &world.volumes {
        if inside(&v.bounds, p) {
            run = run.min(v.blocks.empty_until(v, ray, p)?);
        } else if let Some(t0) = entry_after(&tolerant(&v.bounds), ray, t) {
            run = run.min(t0 - margin);
        }
    }
    Some(run)
}

/// A ray entering `place` with no work there — no surface or light in its
/// segment, every sample of it in empty space — goes straight on: the cell
/// is not needed for it (block emptiness is metadata, always resident),
/// and the state it would have after the cell is set exactly. Repeats
/// until a place with work (or the outside region). Off in scenes with
/// iso-surfaces (their crossings need the values) and when
/// [`World::pass_empty_cells`] is off.
pub fn pass_empty(world: &World, grid: &CellGrid, r: &mut TraceRay, mut place: Place) -> Place {
    if !(world.pass_empty_cells && world.skip_empty)
        || world.volumes.iter().any(|v| v.iso.is_some())
    {
        return place;
    }
    let step = world.step;
    while let Place::Cell(c) = place {
        let (seg, t_exit, p_next, next) = leave_cell(grid, r, c);
        if r.t_end <= seg {
            return place;
        }
        let mut k = r.next_k;
        loop {
            let t = sample_t(k, step);
            if t >= seg {
                break;
            }
            if r.alpha >= r.alpha_stop {
                return place; // the march would stop here
            }
            let p = r.ray.origin + t * r.ray.dir;
            let Some(run) = empty_run(world, &r.ray, t, p) else {
                return place;
            };
            k = first_sample_from(k + 1, run.min(seg), step);
        }
        r.next_k = k;
        r.at = p_next;
        r.t_at = t_exit;
        place = next;
    }
    place
}
