//! Where a volume sits in world space, rays, and robust ray-box clipping.

use glam::Vec3;

/// A ray `p(t) = origin + t·dir` with `|dir| = 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
}

/// A closed axis-aligned box in world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub lo: Vec3,
    pub hi: Vec3,
}

impl Aabb {
    /// The parameter interval `[t0, t1]` where `ray` is inside the closed
    /// box, or `None` when it misses. A direction component that is exactly
    /// zero never divides: the ray is inside that slab iff its origin is
    /// (boundary included), so axis-parallel and grazing rays are exact.
    pub fn clip(&self, ray: &Ray) -> Option<(f32, f32)> {
        let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
        for a in 0..3 {
            let (o, d) = (ray.origin[a], ray.dir[a]);
            if d == 0.0 {
                if o < self.lo[a] || o > self.hi[a] {
                    return None;
                }
            } else {
                let (ta, tb) = ((self.lo[a] - o) / d, (self.hi[a] - o) / d);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        (t0 <= t1).then_some((t0, t1))
    }

    /// The smallest box holding both.
    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb {
            lo: self.lo.min(other.lo),
            hi: self.hi.max(other.hi),
        }
    }
}

/// The world placement of a voxel grid (docs/algorithms.md §9): voxel `(i, j, k)`
/// has its centre at `origin + (i, j, k) ∘ spacing`; the volume box spans the
/// centres' half-voxel neighbourhood.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VolumeGeometry {
    pub dims: [u32; 3],
    pub spacing: Vec3,
    /// World position of the centre of voxel (0, 0, 0).
    pub origin: Vec3,
}

impl VolumeGeometry {
    /// The grid centred on the world origin.
    pub fn centered(dims: [u32; 3], spacing: [f32; 3]) -> Self {
        let spacing = Vec3::from(spacing);
        let extent = (Vec3::new(dims[0] as f32, dims[1] as f32, dims[2] as f32) - 1.0) * spacing;
        Self {
            dims,
            spacing,
            origin: -0.5 * extent,
        }
    }

    /// The volume box.
    pub fn bounds(&self) -> Aabb {
        let d = Vec3::new(
            self.dims[0] as f32,
            self.dims[1] as f32,
            self.dims[2] as f32,
        );
        Aabb {
            lo: self.origin - 0.5 * self.spacing,
            hi: self.origin + (d - 0.5) * self.spacing,
        }
    }

    /// Continuous voxel coordinates of world point `p` (integers at centres).
    pub fn to_voxel(&self, p: Vec3) -> Vec3 {
        (p - self.origin) / self.spacing
    }

    /// World-space centre of the volume box.
    pub fn center(&self) -> Vec3 {
        let b = self.bounds();
        0.5 * (b.lo + b.hi)
    }

    /// Length of the box diagonal.
    pub fn diagonal(&self) -> f32 {
        let b = self.bounds();
        (b.hi - b.lo).length()
    }

    /// The smallest spacing: one voxel of it is the default reference length.
    pub fn min_spacing(&self) -> f32 {
        self.spacing.min_element()
    }

    /// The grid of pyramid level `level` of this one, `dims` voxels: each
    /// voxel `2^level` of these wide, voxel `i` centred at
    /// `(i + ½)·2^level − ½` of this grid's voxels. Its box starts where
    /// this one's does and ends at or past it.
    pub fn coarser(&self, level: u32, dims: [u32; 3]) -> Self {
        let f = (1u64 << level) as f32;
        Self {
            dims,
            spacing: self.spacing * f,
            origin: self.origin + (0.5 * f - 0.5) * self.spacing,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_coarser_grid_centres_voxel_i_at_i_plus_half_times_two_to_the_level_minus_half() {
        let g = VolumeGeometry::centered([41, 37, 35], [0.5, 1.0, 2.0]);
        for level in 0..4u32 {
            let dims = [41u32, 37, 35].map(|d| d.div_ceil(1 << level));
            let c = g.coarser(level, dims);
            let f = (1u32 << level) as f32;
            for i in [0u32, 1, 5] {
                let world = c.origin + Vec3::splat(i as f32) * c.spacing;
                let u = g.to_voxel(world);
                let want = (i as f32 + 0.5) * f - 0.5;
                assert!(
                    (u - Vec3::splat(want)).abs().max_element() < 1e-4,
                    "{level} {i}: {u}"
                );
            }
            // The box starts where the full-resolution one does.
            assert!((c.bounds().lo - g.bounds().lo).abs().max_element() < 1e-4);
            assert!((c.bounds().hi - g.bounds().hi).min_element() > -1e-4);
        }
    }

    #[test]
    fn clip_handles_zero_components_and_faces() {
        let b = Aabb {
            lo: Vec3::splat(-1.0),
            hi: Vec3::splat(1.0),
        };
        let r = Ray {
            origin: Vec3::new(-5.0, 0.0, 0.0),
            dir: Vec3::X,
        };
        assert_eq!(b.clip(&r), Some((4.0, 6.0)));
        // Grazing along the face y = 1 and along the edge y = z = 1: inside.
        let graze = Ray {
            origin: Vec3::new(-5.0, 1.0, 0.0),
            dir: Vec3::X,
        };
        assert_eq!(b.clip(&graze), Some((4.0, 6.0)));
        let edge = Ray {
            origin: Vec3::new(-5.0, 1.0, 1.0),
            dir: Vec3::X,
        };
        assert_eq!(b.clip(&edge), Some((4.0, 6.0)));
        let miss = Ray {
            origin: Vec3::new(-5.0, 1.0 + 1e-6, 0.0),
            dir: Vec3::X,
        };
        assert_eq!(b.clip(&miss), None);
        // Through the corner diagonally: a single point.
        let corner = Ray {
            origin: Vec3::new(2.0, 2.0, 0.0),
            dir: Vec3::new(-1.0, -1.0, 0.0).normalize(),
        };
        assert!(b.clip(&corner).is_some());
    }

    #[test]
    fn geometry_places_centres() {
        let g = VolumeGeometry::centered([4, 2, 1], [1.0, 2.0, 3.0]);
        assert_eq!(g.origin, Vec3::new(-1.5, -1.0, 0.0));
        let b = g.bounds();
        assert_eq!(b.lo, Vec3::new(-2.0, -2.0, -1.5));
        assert_eq!(b.hi, Vec3::new(2.0, 2.0, 1.5));
        assert_eq!(
            g.to_voxel(Vec3::new(1.5, 1.0, 0.0)),
            Vec3::new(3.0, 1.0, 0.0)
        );
    }
}
