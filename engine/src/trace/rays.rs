//! The CPU tracer's per-ray state (`TraceRay`) in the GPU's
//! structure-of-arrays streams (`glsl/trace_common.glsl`), and back: every
//! field has a home, so a ray can leave the GPU and resume on the CPU (or
//! the other way) in any state.

use flexblock_raytrace::cells::Place;
use flexblock_raytrace::celltree::ROOT as CPU_ROOT;
use flexblock_raytrace::tracer::{RayKind, TraceRay};
use flexblock_raytrace::Ray;
use flexblock_shaders::trace::consts::{OUTSIDE, ROOT};
use flexblock_shaders::trace::{RayIds, RayOrigin, RayShade, RayWalk};
use glam::Vec3;

/// Rays as GPU streams, one entry per ray slot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RayStreams {
    pub walk: Vec<RayWalk>,
    pub ids: Vec<RayIds>,
    pub origin: Vec<RayOrigin>,
    pub shade: Vec<RayShade>,
    /// The place each ray is queued in (a cell, or [`OUTSIDE`]).
    pub place: Vec<u32>,
}

fn kind_code(k: RayKind) -> u32 {
    match k {
        RayKind::Eye => 0,
        RayKind::Shadow => 1,
        RayKind::Reflection => 2,
        RayKind::Refraction => 3,
    }
}

fn kind_of(code: u32) -> RayKind {
    match code & 0xff {
        0 => RayKind::Eye,
        1 => RayKind::Shadow,
        2 => RayKind::Reflection,
        _ => RayKind::Refraction,
    }
}

fn v4(v: Vec3, w: f32) -> [f32; 4] {
    [v.x, v.y, v.z, w]
}

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

impl RayStreams {
    /// Rays and their places, packed. Cell-tree tags are kept as they are
    /// except the root, which the GPU spells [`ROOT`].
    pub fn pack(rays: &[(Place, TraceRay)]) -> Self {
        let mut s = RayStreams::default();
        for (place, r) in rays {
            s.walk.push(RayWalk {
                at: v4(r.at, r.t_at),
                dir: v4(r.ray.dir, r.box_out),
            });
            let tag = if r.tag == CPU_ROOT { ROOT } else { r.tag };
            let flags = kind_code(r.kind) | u32::from(r.depth) << 8 | u32::from(r.entered) << 16;
            s.ids.push(RayIds {
                a: [tag, r.pixel, flags, r.hit],
                b: [
                    r.id as u32,
                    (r.id >> 32) as u32,
                    r.next_k as u32,
                    (r.next_k >> 32) as u32,
                ],
            });
            s.origin.push(RayOrigin {
                origin: v4(r.ray.origin, r.box_in),
                ends: [r.t_end, r.alpha, r.alpha_stop, 0.0],
            });
            s.shade.push(RayShade {
                color: v4(r.color, 0.0),
                weight: v4(r.weight, 0.0),
                normal: v4(r.hit_normal, 0.0),
                prev: r.prev,
            });
            s.place.push(match place {
                Place::Cell(c) => *c,
                Place::Outside => OUTSIDE,
            });
        }
        s
    }

    /// Ray slots.
    pub fn len(&self) -> usize {
        self.walk.len()
    }

    /// True when there are no rays.
    pub fn is_empty(&self) -> bool {
        self.walk.is_empty()
    }

    /// Ray `i` and its place, unpacked.
    pub fn unpack(&self, i: usize) -> (Place, TraceRay) {
        let (w, ids, o, sh) = (&self.walk[i], &self.ids[i], &self.origin[i], &self.shade[i]);
        let tag = if ids.a[0] == ROOT { CPU_ROOT } else { ids.a[0] };
        let r = TraceRay {
            ray: Ray {
                origin: v3(o.origin),
                dir: v3(w.dir),
            },
            kind: kind_of(ids.a[2]),
            depth: (ids.a[2] >> 8 & 0xff) as u8,
            pixel: ids.a[1],
            id: u64::from(ids.b[0]) | u64::from(ids.b[1]) << 32,
            weight: v3(sh.weight),
            alpha: o.ends[1],
            color: v3(sh.color),
            alpha_stop: o.ends[2],
            next_k: u64::from(ids.b[2]) | u64::from(ids.b[3]) << 32,
            box_in: o.origin[3],
            box_out: w.dir[3],
            entered: ids.a[2] >> 16 & 1 == 1,
            t_end: o.ends[0],
            hit: ids.a[3],
            hit_normal: v3(sh.normal),
            at: v3(w.at),
            t_at: w.at[3],
            prev: sh.prev,
            tag,
        };
        let place = if self.place[i] == OUTSIDE {
            Place::Outside
        } else {
            Place::Cell(self.place[i])
        };
        (place, r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_of_a_ray_survives_the_streams() {
        let r = TraceRay {
            ray: Ray {
                origin: Vec3::new(1.0, -2.0, 3.5),
                dir: Vec3::new(0.0, 0.6, -0.8),
            },
            kind: RayKind::Refraction,
            depth: 63,
            pixel: 123_456,
            id: 0xdead_beef_0123_4567,
            weight: Vec3::new(0.5, 0.25, 0.125),
            alpha: 0.3,
            color: Vec3::new(0.1, 0.2, 0.3),
            alpha_stop: 0.99,
            next_k: (1 << 40) + 17,
            box_in: 2.0,
            box_out: 9.0,
            entered: true,
            t_end: f32::INFINITY,
            hit: 7,
            hit_normal: Vec3::Y,
            at: Vec3::new(4.0, 5.0, 6.0),
            t_at: 3.25,
            prev: [1.0, f32::NAN, 3.0, 4.0],
            tag: 42,
        };
        let mut eye = r;
        eye.kind = RayKind::Eye;
        eye.tag = CPU_ROOT;
        eye.entered = false;
        let rays = [(Place::Cell(5), r), (Place::Outside, eye)];
        let s = RayStreams::pack(&rays);
        for (i, (place, want)) in rays.iter().enumerate() {
            let (p, got) = s.unpack(i);
            assert_eq!(p, *place);
            // Compare through Debug: NaN fields compare equal as text.
            assert_eq!(format!("{got:?}"), format!("{want:?}"));
        }
        assert_eq!(s.ids[1].a[0], ROOT, "the CPU root is the GPU's ROOT");
    }
}
