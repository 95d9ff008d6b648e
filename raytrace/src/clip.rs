//! Clipping of a ray cast: an axis-aligned box and one free plane, in world
//! units, that cut each ray's sample interval before any sample is taken —
//! samples outside are never taken, so whatever lies outside costs nothing
//! and requests nothing. The GPU passes cut with `clip` in
//! `shaders/glsl/raycast_common.glsl`; this is the CPU's own version (the
//! reference integrator's), written apart from it.

use crate::{Aabb, Ray, Result, VolumeGeometry};
use glam::Vec3;

/// What a frame keeps of the volume.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Clip {
    /// Keep samples inside this closed box.
    pub keep_box: Option<Aabb>,
    /// Keep samples `x` with `normal · x ≤ offset`.
    pub plane: Option<(Vec3, f32)>,
}

impl Clip {
    /// No clipping.
    pub fn is_none(&self) -> bool {
        self.keep_box.is_none() && self.plane.is_none()
    }

    /// The clip given in voxel coordinates of `geometry` (voxel `i`'s
    /// centre at `i`): a box `[lo, hi]` per axis, and a plane keeping
    /// `n · u ≤ d` for voxel coordinates `u`; both as world-space.
    pub fn from_voxels(
        geometry: &VolumeGeometry,
        keep_box: Option<[[f32; 2]; 3]>,
        plane: Option<[f32; 4]>,
    ) -> Result<Self> {
        let (o, s) = (geometry.origin, geometry.spacing);
        let keep_box = match keep_box {
            Some(b) => {
                if b.iter()
                    .any(|r| !(r[0].is_finite() && r[1].is_finite() && r[0] < r[1]))
                {
                    return Err(crate::Error::invalid(
                        "clip box",
                        format!("each axis needs finite LO < HI, got {b:?}"),
                    ));
                }
                let lo = Vec3::new(b[0][0], b[1][0], b[2][0]);
                let hi = Vec3::new(b[0][1], b[1][1], b[2][1]);
                Some(Aabb {
                    lo: o + lo * s,
                    hi: o + hi * s,
                })
            }
            None => None,
        };
        let plane = match plane {
            Some([nx, ny, nz, d]) => {
                let n = Vec3::new(nx, ny, nz);
                if !(n.is_finite() && d.is_finite() && n.length() > 0.0) {
                    return Err(crate::Error::invalid(
                        "clip plane",
                        format!(
                            "needs a finite non-zero normal and offset, got {nx},{ny},{nz},{d}"
                        ),
                    ));
                }
                // n·(x − o)/s ≤ d  ⇔  (n/s)·x ≤ d + (n/s)·o.
                let nw = n / s;
                Some((nw, d + nw.dot(o)))
            }
            None => None,
        };
        Ok(Self { keep_box, plane })
    }

    /// Cuts the sample interval `[t0, t1)` of `ray` to what the clip keeps;
    /// `None` when nothing is left.
    pub fn cut(&self, ray: &Ray, t0: f32, t1: f32) -> Option<(f32, f32)> {
        let (mut t0, mut t1) = (t0, t1);
        if let Some(b) = &self.keep_box {
            let (a, z) = b.clip(ray)?;
            t0 = t0.max(a);
            t1 = t1.min(z);
        }
        if let Some((n, d)) = self.plane {
            let nd = n.dot(ray.dir);
            let at = d - n.dot(ray.origin);
            if nd > 0.0 {
                t1 = t1.min(at / nd);
            } else if nd < 0.0 {
                t0 = t0.max(at / nd);
            } else if at < 0.0 {
                return None;
            }
        }
        (t0 <= t1).then_some((t0, t1))
    }

    /// True when the clip keeps the world point `p` (the closed box, the
    /// plane's side `n·p ≤ d`): the ray tracers test each sample so, as
    /// their samples are not cut as one interval per ray.
    pub fn keeps(&self, p: Vec3) -> bool {
        let in_box = self
            .keep_box
            .is_none_or(|b| p.cmpge(b.lo).all() && p.cmple(b.hi).all());
        in_box && self.plane.is_none_or(|(n, d)| n.dot(p) <= d)
    }

    /// True when nothing of the world box `[lo, hi]` is kept (a tile there
    /// is never sampled).
    pub fn excludes(&self, lo: Vec3, hi: Vec3) -> bool {
        if let Some(b) = &self.keep_box {
            if (0..3).any(|a| hi[a] < b.lo[a] || lo[a] > b.hi[a]) {
                return true;
            }
        }
        if let Some((n, d)) = self.plane {
            // The box corner farthest against the normal.
            let c = Vec3::new(
                if n.x >= 0.0 { lo.x } else { hi.x },
                if n.y >= 0.0 { lo.y } else { hi.y },
                if n.z >= 0.0 { lo.z } else { hi.z },
            );
            if n.dot(c) > d {
                return true;
            }
        }
        false
    }

    /// The clip for metadata: `box lo..hi` and `plane n·x <= d`, world units.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(b) = &self.keep_box {
            parts.push(format!("box {:?}..{:?}", b.lo.to_array(), b.hi.to_array()));
        }
        if let Some((n, d)) = self.plane {
            parts.push(format!("plane {:?}·x <= {d}", n.to_array()));
        }
        parts.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f32; 3], d: [f32; 3]) -> Ray {
        Ray {
            origin: Vec3::from(o),
            dir: Vec3::from(d).normalize(),
        }
    }

    #[test]
    fn a_box_and_a_plane_cut_the_interval() {
        let g = VolumeGeometry {
            dims: [10; 3],
            spacing: Vec3::splat(2.0),
            origin: Vec3::splat(-9.0),
        };
        // Voxel x in [2, 6] is world x in [-5, 3]; the plane keeps voxel
        // x <= 4, world x <= -1.
        let c = Clip::from_voxels(
            &g,
            Some([[2.0, 6.0], [0.0, 9.0], [0.0, 9.0]]),
            Some([1.0, 0.0, 0.0, 4.0]),
        )
        .expect("clip");
        let r = ray([-20.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let (t0, t1) = c.cut(&r, 0.0, 100.0).expect("kept");
        assert!(
            (t0 - 15.0).abs() < 1e-5 && (t1 - 19.0).abs() < 1e-5,
            "{t0} {t1}"
        );
        // Parallel to the plane on its far side: nothing.
        let r = ray([0.0, -20.0, 0.0], [0.0, 1.0, 0.0]);
        assert_eq!(c.cut(&r, 0.0, 100.0), None);
        assert!(c.excludes(Vec3::new(0.0, 0.0, 0.0), Vec3::new(2.0, 2.0, 2.0)));
        assert!(!c.excludes(Vec3::new(-4.0, -4.0, -4.0), Vec3::new(-2.0, -2.0, -2.0)));
        assert!(c.excludes(Vec3::new(-30.0, 0.0, 0.0), Vec3::new(-20.0, 1.0, 1.0)));
        assert!(c.keeps(Vec3::new(-3.0, 0.0, 0.0)));
        assert!(!c.keeps(Vec3::new(0.0, 0.0, 0.0)), "beyond the plane");
        assert!(!c.keeps(Vec3::new(-6.0, 0.0, 0.0)), "outside the box");
        assert!(Clip::default().keeps(Vec3::splat(1e9)));
        assert!(Clip::from_voxels(&g, Some([[2.0, 1.0], [0.0, 9.0], [0.0, 9.0]]), None).is_err());
        assert!(Clip::from_voxels(&g, None, Some([0.0, 0.0, 0.0, 1.0])).is_err());
    }
}
