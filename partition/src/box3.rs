//! Half-open integer voxel boxes, the unit of extent in every stage.

use serde::{Deserialize, Serialize};

/// A half-open box `[lo, hi)` of voxel indices. Empty when any `hi <= lo`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Box3 {
    pub lo: [u32; 3],
    pub hi: [u32; 3],
}

impl Box3 {
    /// The box `[lo, hi)`.
    pub const fn new(lo: [u32; 3], hi: [u32; 3]) -> Self {
        Self { lo, hi }
    }

    /// The whole box of a volume with dimensions `dims`.
    pub const fn from_dims(dims: [u32; 3]) -> Self {
        Self {
            lo: [0; 3],
            hi: dims,
        }
    }

    /// The empty box (canonical form used by [`Box3::union`]).
    pub const EMPTY: Box3 = Box3 {
        lo: [u32::MAX; 3],
        hi: [0; 3],
    };

    /// True when the box holds no voxel.
    pub fn is_empty(&self) -> bool {
        (0..3).any(|a| self.hi[a] <= self.lo[a])
    }

    /// Side lengths (0 on an empty axis).
    pub fn size(&self) -> [u32; 3] {
        std::array::from_fn(|a| self.hi[a].saturating_sub(self.lo[a]))
    }

    /// Number of voxels, as u64 so that large volumes cannot overflow.
    pub fn volume(&self) -> u64 {
        if self.is_empty() {
            return 0;
        }
        self.size().iter().map(|&s| u64::from(s)).product()
    }

    /// True when voxel `p` lies inside.
    pub fn contains(&self, p: [u32; 3]) -> bool {
        (0..3).all(|a| self.lo[a] <= p[a] && p[a] < self.hi[a])
    }

    /// Intersection (possibly empty).
    pub fn intersect(&self, other: &Box3) -> Box3 {
        Box3 {
            lo: std::array::from_fn(|a| self.lo[a].max(other.lo[a])),
            hi: std::array::from_fn(|a| self.hi[a].min(other.hi[a])),
        }
    }

    /// Smallest box holding both (an empty operand is ignored).
    pub fn union(&self, other: &Box3) -> Box3 {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        Box3 {
            lo: std::array::from_fn(|a| self.lo[a].min(other.lo[a])),
            hi: std::array::from_fn(|a| self.hi[a].max(other.hi[a])),
        }
    }

    /// Grows the box to include voxel `p`.
    pub fn include(&mut self, p: [u32; 3]) {
        *self = self.union(&Box3::new(p, [p[0] + 1, p[1] + 1, p[2] + 1]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn volume_and_emptiness() {
        let b = Box3::new([1, 2, 3], [4, 4, 4]);
        assert_eq!(b.size(), [3, 2, 1]);
        assert_eq!(b.volume(), 6);
        assert!(!b.is_empty());
        assert!(Box3::new([1, 1, 1], [1, 5, 5]).is_empty());
        assert_eq!(Box3::EMPTY.volume(), 0);
    }

    #[test]
    fn union_include_intersect() {
        let mut b = Box3::EMPTY;
        b.include([5, 6, 7]);
        assert_eq!(b, Box3::new([5, 6, 7], [6, 7, 8]));
        b.include([1, 9, 7]);
        assert_eq!(b, Box3::new([1, 6, 7], [6, 10, 8]));
        assert!(b.contains([1, 9, 7]) && !b.contains([6, 9, 7]));
        let c = b.intersect(&Box3::new([3, 0, 0], [100, 8, 100]));
        assert_eq!(c, Box3::new([3, 6, 7], [6, 8, 8]));
        assert!(b
            .intersect(&Box3::new([50, 50, 50], [60, 60, 60]))
            .is_empty());
    }

    #[test]
    fn large_volume_does_not_overflow() {
        let b = Box3::from_dims([100_000, 100_000, 100_000]);
        assert_eq!(b.volume(), 1_000_000_000_000_000);
    }
}
