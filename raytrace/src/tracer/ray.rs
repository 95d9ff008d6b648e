//! The state a traced ray carries between cells: enough to resume it in
//! any cell, in any order, and to add its contribution when it finishes.

use crate::cells::{CellGrid, Place};
use crate::celltree::{NodeId, ROOT};
use crate::world::{World, MAX_VOLUMES};
use crate::Ray;
use glam::Vec3;
use serde::Serialize;

/// The four ray types of a Whitted tracer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RayKind {
    Eye,
    Shadow,
    Reflection,
    Refraction,
}

/// Rays per type.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RayCounts {
    pub eye: u64,
    pub shadow: u64,
    pub reflection: u64,
    pub refraction: u64,
}

impl RayCounts {
    /// One more ray of `kind`.
    pub fn add(&mut self, kind: RayKind) {
        *self.get_mut(kind) += 1;
    }

    fn get_mut(&mut self, kind: RayKind) -> &mut u64 {
        match kind {
            RayKind::Eye => &mut self.eye,
            RayKind::Shadow => &mut self.shadow,
            RayKind::Reflection => &mut self.reflection,
            RayKind::Refraction => &mut self.refraction,
        }
    }

    /// Rays of all types.
    pub fn total(&self) -> u64 {
        self.eye + self.shadow + self.reflection + self.refraction
    }

    /// Adds `other` in.
    pub fn merge(&mut self, other: &RayCounts) {
        self.eye += other.eye;
        self.shadow += other.shadow;
        self.reflection += other.reflection;
        self.refraction += other.refraction;
    }
}

/// A ray in flight.
///
/// Its volume samples lie at `k·Δs` along it (`t = 0` at its origin); it
/// owns the samples in `[box_in, min(box_out, t_end))` and takes them in
/// order through `next_k`, so however its path is cut into cells, every
/// sample is taken once. Geometry is always resident, so the nearest
/// surface hit (`t_end`, `hit`) is found when the ray is made.
#[derive(Clone, Copy, Debug)]
pub struct TraceRay {
    pub ray: Ray,
    pub kind: RayKind,
    /// Bounces from the eye ray (eye and its shadow rays: 0).
    pub depth: u8,
    pub pixel: u32,
    /// Unique and schedule-independent: a hash of the parent's id and the
    /// child's index.
    pub id: u64,
    /// Throughput; for a shadow ray, the contribution it carries.
    pub weight: Vec3,
    /// Opacity gathered along this ray (transmittance is `1 − alpha`).
    pub alpha: f32,
    /// Premultiplied colour gathered along this ray, before `weight`.
    pub color: Vec3,
    /// Early termination once `alpha` reaches this.
    pub alpha_stop: f32,
    /// Index of the next sample (at `next_k·Δs`). An integer: an `f32`
    /// stops counting at 2²⁴.
    pub next_k: u64,
    pub box_in: f32,
    pub box_out: f32,
    /// Has been in the volume box (a straight ray enters a box once).
    pub entered: bool,
    /// Parameter of the nearest surface (or of the light, for a shadow
    /// ray); infinite when none.
    pub t_end: f32,
    /// Object hit at `t_end` (`u32::MAX`: none).
    pub hit: u32,
    pub hit_normal: Vec3,
    /// Where the walk is: point (snapped onto cell faces) and parameter.
    pub at: Vec3,
    pub t_at: f32,
    /// Last sample value per volume, for iso-surface crossings (NaN: none).
    pub prev: [f32; MAX_VOLUMES],
    /// Cell-tree tag.
    pub tag: NodeId,
}

/// Smallest transmittance a shadow ray carries on with; below it the
/// ray finishes and adds nothing more than `10⁻³` of its contribution.
pub const SHADOW_MIN_TRANSMITTANCE: f32 = 1e-3;

/// The id of child `k` of a ray with id `parent` (splitmix64).
pub fn child_id(parent: u64, k: u64) -> u64 {
    let mut z = parent ^ (k + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Parameter of sample `k`: how the march places every sample.
pub fn sample_t(k: u64, step: f32) -> f32 {
    k as f32 * step
}

/// The first sample index `≥ from` whose parameter is `≥ t` — a jump in
/// constant time, where counting one by one would take as many steps as
/// are skipped (and, in `f32`, never end past 2²⁴).
pub fn first_sample_from(from: u64, t: f32, step: f32) -> u64 {
    if t.is_nan() || sample_t(from, step) >= t {
        return from;
    }
    let mut k = ((f64::from(t) / f64::from(step)).ceil() as u64).max(from);
    while k > from && sample_t(k - 1, step) >= t {
        k -= 1;
    }
    while sample_t(k, step) < t {
        k += 1;
    }
    k
}

impl TraceRay {
    /// A new ray, with its volume interval and nearest surface found, and
    /// the place it starts in.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        world: &World,
        grid: &CellGrid,
        ray: Ray,
        kind: RayKind,
        depth: u8,
        pixel: u32,
        id: u64,
        weight: Vec3,
        light_distance: f32,
    ) -> (Place, Self) {
        let place = grid.place(ray.origin, ray.dir);
        let (box_in, box_out, entered) = match place {
            Place::Cell(_) => match grid.bounds.clip(&ray) {
                Some((t0, t1)) => (t0.max(0.0), t1, true),
                None => (f32::INFINITY, f32::NEG_INFINITY, true),
            },
            Place::Outside => match grid.entry(&ray) {
                Some((t0, t1, _)) => (t0, t1, false),
                None => (f32::INFINITY, f32::NEG_INFINITY, true),
            },
        };
        let (t_end, hit, hit_normal) = if kind == RayKind::Shadow {
            (light_distance, u32::MAX, Vec3::ZERO)
        } else {
            match world.nearest_hit(&ray) {
                Some(h) => (h.hit.t, h.object, h.hit.normal),
                None => (f32::INFINITY, u32::MAX, Vec3::ZERO),
            }
        };
        let alpha_stop = if kind == RayKind::Shadow {
            1.0 - SHADOW_MIN_TRANSMITTANCE
        } else {
            let cutoff = world.scene.image.throughput_cutoff;
            (1.0 - cutoff / weight.max_element().max(f32::MIN_POSITIVE)).clamp(0.0, 1.0)
        };
        let step = world.step;
        let r = TraceRay {
            ray,
            kind,
            depth,
            pixel,
            id,
            weight,
            alpha: 0.0,
            color: Vec3::ZERO,
            alpha_stop,
            next_k: if box_in.is_finite() {
                (box_in / step).ceil() as u64
            } else {
                0
            },
            box_in,
            box_out,
            entered,
            t_end,
            hit,
            hit_normal,
            at: ray.origin,
            t_at: 0.0,
            prev: [f32::NAN; MAX_VOLUMES],
            tag: ROOT,
        };
        let mut r = r;
        let place = super::skip::pass_empty(world, grid, &mut r, place);
        (place, r)
    }
}
