//! Slab-projection slices (docs/algorithms.md §5), built while mask slices stream
//! in: per slab `[z0, z1)` an `X × Y` count of non-empty voxels per column,
//! stored cropped to its non-zero rectangle.
//!
//! Cut rule: before adding a slice, if the open slab holds at least
//! `slab_min` slices and the slice's regions split or merge the slab's
//! footprint regions (2D regions of counts > 0, 8-connected; a split: two
//! slice regions overlap one footprint region; a merge: one slice region
//! overlaps two or more), the slab is closed and the slice starts the next.
//! A slab is also closed when it reaches `slab_max` slices.

use crate::blocks::BlockBuilder;
use crate::grow::{label_slice, Labels as SlabLabels};
use crate::store::Rect;
use crate::Blocks;
use serde::{Deserialize, Serialize};

/// One slab's projection.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlabProjection {
    pub z0: u32,
    pub z1: u32,
    /// Rectangle of non-zero counts (`None`: the slab is empty).
    pub bbox: Option<Rect>,
    /// Counts inside `bbox`, row-major.
    #[serde(skip)]
    pub counts: Vec<u32>,
}

impl SlabProjection {
    /// Count at `(x, y)` (0 outside the rectangle).
    pub fn count(&self, x: u32, y: u32) -> u32 {
        match self.bbox {
            Some(r) if r.contains(x, y) => {
                self.counts[((y - r.y0) * (r.x1 - r.x0) + (x - r.x0)) as usize]
            }
            _ => 0,
        }
    }
    /// Non-empty voxels in the slab.
    pub fn total(&self) -> u64 {
        self.counts.iter().map(|&c| u64::from(c)).sum()
    }
}

/// Builds slabs and their projections from mask slices in z order.
#[derive(Debug)]
pub struct SlabBuilder {
    nx: usize,
    ny: usize,
    slab_min: u32,
    slab_max: u32,
    counts: Vec<u32>,
    /// `counts > 0`: the open slab's footprint.
    foot: Vec<bool>,
    /// The footprint's regions (reused between slices).
    foot_regions: SlabLabels,
    z0: u32,
    len: u32,
    done: Vec<SlabProjection>,
    blocks: BlockBuilder,
    /// Split/merge events that caused cuts.
    pub cuts_by_event: u32,
}

impl SlabBuilder {
    /// A builder for slices of `nx × ny` with `1 ≤ slab_min ≤ slab_max`.
    pub fn new(nx: u32, ny: u32, slab_min: u32, slab_max: u32) -> Self {
        let slab_min = slab_min.max(1);
        Self {
            nx: nx as usize,
            ny: ny as usize,
            slab_min,
            slab_max: slab_max.max(slab_min),
            counts: vec![0; nx as usize * ny as usize],
            foot: vec![false; nx as usize * ny as usize],
            foot_regions: SlabLabels::default(),
            z0: 0,
            len: 0,
            done: Vec::new(),
            blocks: BlockBuilder::new(nx, ny),
            cuts_by_event: 0,
        }
    }

    /// Adds mask slice `z` (slices must come in order, each once).
    pub fn push(&mut self, z: u32, mask: &[bool]) {
        let mut regions = SlabLabels::default();
        label_slice(mask, self.nx, self.ny, &mut regions);
        self.push_labelled(z, &regions);
    }

    /// [`SlabBuilder::push`] with the slice's 8-connected regions
    /// (`label_slice`) already computed.
    pub(crate) fn push_labelled(&mut self, z: u32, regions: &SlabLabels) {
        if self.len >= self.slab_min && self.splits_or_merges(regions) {
            self.cuts_by_event += 1;
            self.close(z);
        }
        if self.len == 0 {
            self.z0 = z;
        }
        // The mask is exactly its runs.
        for r in &regions.runs {
            let span = r.start..r.start + r.len as usize;
            self.counts[span.clone()].iter_mut().for_each(|c| *c += 1);
            self.foot[span].fill(true);
        }
        self.blocks.push_runs(z, regions.spans().collect());
        self.len += 1;
        if self.len == self.slab_max {
            self.close(z + 1);
        }
    }

    /// Closes the open slab and returns all slabs.
    pub fn finish(self) -> Vec<SlabProjection> {
        self.finish_with_blocks().0
    }

    /// Closes the open slab and returns all slabs with their blocks and
    /// block groups.
    pub fn finish_with_blocks(mut self) -> (Vec<SlabProjection>, Blocks) {
        let end = self.z0 + self.len;
        self.close(end);
        (self.done, self.blocks.finish())
    }

    fn close(&mut self, z1: u32) {
        if self.len == 0 {
            return;
        }
        let bbox = Rect::bounding(self.counts.iter().map(|&c| c > 0), self.nx);
        let counts = match bbox {
            None => Vec::new(),
            Some(r) => (r.y0..r.y1)
                .flat_map(|y| (r.x0..r.x1).map(move |x| (x, y)))
                .map(|(x, y)| self.counts[y as usize * self.nx + x as usize])
                .collect(),
        };
        self.done.push(SlabProjection {
            z0: self.z0,
            z1,
            bbox,
            counts,
        });
        self.blocks.close_slab();
        self.counts.iter_mut().for_each(|c| *c = 0);
        self.foot.fill(false);
        self.len = 0;
    }

    /// Whether the slice (its regions) splits or merges the footprint's
    /// regions: some footprint region meets two slice regions, or some
    /// slice region two footprint regions.
    fn splits_or_merges(&mut self, slice: &SlabLabels) -> bool {
        label_slice(&self.foot, self.nx, self.ny, &mut self.foot_regions);
        let foot = &self.foot_regions;
        // Distinct (footprint region, slice region) overlaps, over the
        // slice's runs: consecutive voxels mostly repeat a pair, so only
        // changes are collected.
        // Both run lists are in scan order and disjoint: a merge walk
        // visits each overlapping pair of runs.
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        let end = |r: &crate::grow::LabelRun| r.start + r.len as usize;
        let mut j = 0;
        for r in &slice.runs {
            while j < foot.runs.len() && end(&foot.runs[j]) <= r.start {
                j += 1;
            }
            for f in foot.runs[j..].iter().take_while(|f| f.start < end(r)) {
                if pairs.last() != Some(&(f.label, r.label)) {
                    pairs.push((f.label, r.label));
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        let mut per_foot = vec![0u32; foot.count as usize + 1];
        let mut per_slice = vec![0u32; slice.count as usize + 1];
        for &(f, s) in &pairs {
            per_foot[f as usize] += 1;
            per_slice[s as usize] += 1;
        }
        per_foot.iter().any(|&n| n >= 2) || per_slice.iter().any(|&n| n >= 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 8-connected region labels (0 = background), numbered in order of first
    /// appearance in scan order (run-based, see [`crate::grow`]'s labelling).
    fn regions(mask: &[bool], nx: usize, ny: usize) -> Vec<u32> {
        let mut out = SlabLabels::default();
        label_slice(mask, nx, ny, &mut out);
        out.dense(nx * ny)
    }

    #[test]
    fn run_regions_equal_the_flood_fill() {
        for (mask, nx, ny) in crate::test_data::random_masks(0xfeed_beef, 500, 20) {
            assert_eq!(
                regions(&mask, nx, ny),
                crate::test_data::regions_by_flood(&mask, nx, ny)
            );
        }
    }

    fn slice(nx: usize, on: &[(usize, usize)]) -> Vec<bool> {
        let mut m = vec![false; nx * nx];
        for &(x, y) in on {
            m[y * nx + x] = true;
        }
        m
    }

    #[test]
    fn split_cuts_after_slab_min_and_counts_are_exact() {
        let trunk = slice(6, &[(1, 1), (2, 1), (3, 1), (4, 1)]);
        let fork = slice(6, &[(1, 1), (4, 1)]);
        let mut b = SlabBuilder::new(6, 6, 2, 100);
        for z in 0..3 {
            b.push(z, &trunk);
        }
        for z in 3..6 {
            b.push(z, &fork);
        }
        assert_eq!(b.cuts_by_event, 1);
        let slabs = b.finish();
        assert_eq!(
            slabs.iter().map(|s| (s.z0, s.z1)).collect::<Vec<_>>(),
            vec![(0, 3), (3, 6)]
        );
        assert_eq!(slabs[0].count(2, 1), 3);
        assert_eq!(slabs[1].count(2, 1), 0);
        assert_eq!(slabs[1].count(4, 1), 3);
        assert_eq!(slabs[0].total() + slabs[1].total(), 18);
    }

    #[test]
    fn slab_max_and_min_bound_the_lengths() {
        let a = slice(4, &[(0, 0), (3, 3)]);
        let b = slice(4, &[(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2), (3, 3)]);
        let mut s = SlabBuilder::new(4, 4, 3, 4);
        for z in 0..10 {
            s.push(z, if z % 2 == 0 { &a } else { &b });
        }
        let slabs = s.finish();
        assert!(slabs.iter().all(|p| p.z1 - p.z0 <= 4));
        assert!(slabs[..slabs.len() - 1].iter().all(|p| p.z1 - p.z0 >= 3));
        assert_eq!(slabs.last().map(|p| p.z1), Some(10));
    }
}
