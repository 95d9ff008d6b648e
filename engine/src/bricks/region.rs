//! The part of the volume one render covers (docs/algorithms.md §13): a render
//! node renders, per contiguous run of its cells in the visibility order,
//! the samples inside that run's cells. A [`Region`] is those cells' boxes
//! in voxel-grid units (voxel `i` spans `[i, i + 1)`, the flex-block tree's
//! units). A sample at voxel coordinate `u` (voxel centres at integers)
//! belongs to the box holding `u + 1/2`, half-open, with faces on the
//! volume's border taken as infinite — so cells that tile the volume take
//! every sample exactly once, whatever the ray.
//!
//! Tiles are classed against a region once per render: outside (skipped),
//! inside one box (sampled without a test) or cut by a face (every sample
//! tested on the GPU, `page::CUT`).

use crate::error::{Error, Result};
use flexblock_partition::{Box3, BrickLayout};
use flexblock_raytrace::VolumeGeometry;
use glam::Vec3;

/// Boxes of cells, voxel-grid units.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Region {
    boxes: Vec<Box3>,
}

/// A tile against a region.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Overlap {
    /// No sample of the tile is in the region.
    Outside,
    /// Every sample of the tile is in one box.
    Inside,
    /// Some are: the samples are tested.
    Cut,
}

impl Region {
    /// A region of `boxes` (non-empty boxes, at least one).
    pub fn new(boxes: Vec<Box3>) -> Result<Self> {
        if boxes.is_empty() || boxes.iter().any(Box3::is_empty) {
            return Err(Error::Unsupported(
                "a render region needs at least one box and no empty box".into(),
            ));
        }
        Ok(Self { boxes })
    }

    /// The boxes.
    pub fn boxes(&self) -> &[Box3] {
        &self.boxes
    }

    /// Tile `t` of `layout` against the region. A tile owns the samples
    /// with `u + 1/2` in `[t·P, (t+1)·P)` (the last tile per axis also
    /// those beyond the volume's far face, as a border box does).
    pub fn overlap(&self, layout: &BrickLayout, t: [u32; 3]) -> Overlap {
        let p = layout.tile;
        let lo: [u32; 3] = std::array::from_fn(|a| t[a] * p);
        let hi: [u32; 3] = std::array::from_fn(|a| ((t[a] + 1) * p).min(layout.dims[a]));
        let tile = Box3::new(lo, hi);
        let mut any = false;
        for b in &self.boxes {
            let i = tile.intersect(b);
            if i.is_empty() {
                continue;
            }
            if i == tile {
                return Overlap::Inside;
            }
            any = true;
        }
        if any {
            Overlap::Cut
        } else {
            Overlap::Outside
        }
    }

    /// The boxes as the shader reads them: `lo, hi` pairs, faces on the
    /// border of a volume of `dims` moved to ±infinity.
    pub fn gpu_boxes(&self, dims: [u32; 3]) -> Vec<[f32; 4]> {
        let mut out = Vec::with_capacity(self.boxes.len() * 2);
        for b in &self.boxes {
            let lo = std::array::from_fn::<f32, 3, _>(|a| {
                if b.lo[a] == 0 {
                    f32::NEG_INFINITY
                } else {
                    b.lo[a] as f32
                }
            });
            let hi = std::array::from_fn::<f32, 3, _>(|a| {
                if b.hi[a] >= dims[a] {
                    f32::INFINITY
                } else {
                    b.hi[a] as f32
                }
            });
            out.push([lo[0], lo[1], lo[2], 0.0]);
            out.push([hi[0], hi[1], hi[2], 0.0]);
        }
        out
    }

    /// The world box of box `b` clipped to the volume (as a tile's).
    pub fn world_box(geometry: &VolumeGeometry, b: &Box3) -> (Vec3, Vec3) {
        let lo = Vec3::from(std::array::from_fn::<f32, 3, _>(|a| b.lo[a] as f32 - 0.5));
        let hi = Vec3::from(std::array::from_fn::<f32, 3, _>(|a| {
            (b.hi[a].min(geometry.dims[a]) as f32 - 0.5).max(lo[a])
        }));
        (
            geometry.origin + lo * geometry.spacing,
            geometry.origin + hi * geometry.spacing,
        )
    }

    /// Pixels whose rays can meet the region (conservative).
    pub fn screen_rect(
        &self,
        geometry: &VolumeGeometry,
        rays: &flexblock_raytrace::RayGenerator,
    ) -> [u32; 4] {
        self.boxes.iter().fold([0; 4], |acc, b| {
            let (lo, hi) = Self::world_box(geometry, b);
            super::screen::union(acc, super::screen::box_rect(rays, lo, hi))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexblock_partition::VoxelType;

    #[test]
    fn tiles_are_outside_inside_or_cut() {
        let layout = BrickLayout::new([40, 16, 16], VoxelType::U8, [1.0; 3], 16).expect("layout");
        // Cut at x = 20: tile 0 ([0, 16)) inside, tile 1 ([16, 32)) cut,
        // tile 2 ([32, 40)) outside.
        let r = Region::new(vec![Box3::new([0, 0, 0], [20, 16, 16])]).expect("region");
        assert_eq!(r.overlap(&layout, [0, 0, 0]), Overlap::Inside);
        assert_eq!(r.overlap(&layout, [1, 0, 0]), Overlap::Cut);
        assert_eq!(r.overlap(&layout, [2, 0, 0]), Overlap::Outside);
        // A cut on a tile face cuts no tile.
        let r = Region::new(vec![Box3::new([16, 0, 0], [40, 16, 16])]).expect("region");
        assert_eq!(r.overlap(&layout, [0, 0, 0]), Overlap::Outside);
        assert_eq!(r.overlap(&layout, [1, 0, 0]), Overlap::Inside);
        assert_eq!(r.overlap(&layout, [2, 0, 0]), Overlap::Inside);
        let g = r.gpu_boxes(layout.dims);
        assert_eq!(g[0][..3], [16.0, f32::NEG_INFINITY, f32::NEG_INFINITY]);
        assert_eq!(g[1][..3], [f32::INFINITY; 3]);
        assert!(Region::new(vec![]).is_err());
        assert!(Region::new(vec![Box3::new([1, 0, 0], [1, 4, 4])]).is_err());
    }
}
