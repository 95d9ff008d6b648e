//! Blocks and block groups (docs/algorithms.md §3), built while mask slices
//! stream in, slab by slab (the slabs of the slab projections, §5).
//!
//! A *block* is a 6-connected region of the mask inside one slab, cropped to
//! its bounding box — or, in a slab of more than [`MAX_BLOCKS_PER_SLAB`]
//! regions, all of the slab's mask (one block, so a noisy mask cannot
//! grow the tables without bound). It is labelled incrementally, slice by slice: each
//! slice's 4-connected regions get provisional ids, unioned with the ids
//! they touch in the previous slice, so only two slices of labels are held.
//!
//! A *block group* chains blocks of consecutive slabs that touch across the
//! slab face (a voxel of one in the slab's last slice face-adjacent to a
//! voxel of the other in the next slab's first slice). A block continues a
//! group when they touch one-to-one. A group is closed when its regions
//! merge (a block touches two or more groups), when it splits (its last
//! block touches two or more blocks: a chain cannot fork — our addition),
//! when nothing continues it, or at a local-minimum slice: the last slice
//! of a slab or the first of the next has a smaller non-empty area than
//! both its neighbours.

use crate::Box3;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};

/// One region of one slab.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Block {
    pub slab: u32,
    pub bbox: Box3,
    pub count: u64,
}

/// Consecutive blocks forming one structure; indices into the block list.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlockGroup {
    pub blocks: Vec<usize>,
    pub bbox: Box3,
}

/// Blocks and groups of a volume.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Blocks {
    pub blocks: Vec<Block>,
    pub groups: Vec<BlockGroup>,
}

/// Incremental builder; see the module notes.
#[derive(Debug)]
pub(crate) struct BlockBuilder {
    nx: usize,
    ny: usize,
    slab: u32,
    parent: Vec<u32>,
    bbox: Vec<Box3>,
    count: Vec<u64>,
    /// Labels of the previous slice's voxels (NONE: not in the mask) and
    /// its runs as `start..end` index ranges.
    prev: Vec<u32>,
    prev_runs: Vec<(usize, usize)>,
    /// The buffer of two slices back, NONE except at `spare_runs`.
    spare: Vec<u32>,
    spare_runs: Vec<(usize, usize)>,
    /// The open slab's first slice as runs `(start, end, label)`.
    first_runs: Vec<(usize, usize, u32)>,
    first_z: bool,
    /// z of the open slab's first slice.
    z0: u32,
    /// The previous slab's last slice as runs `(start, end, block)`.
    prev_last_blocks: Vec<(usize, usize, u32)>,
    areas: Vec<u64>,
    /// Per active group: its index in `out.groups`, and its last block.
    active: Vec<(usize, usize)>,
    out: Blocks,
}

const NONE: u32 = u32::MAX;

/// Regions per slab beyond which the slab is one block (see `close_slab`).
pub const MAX_BLOCKS_PER_SLAB: usize = 256;

impl BlockBuilder {
    pub fn new(nx: u32, ny: u32) -> Self {
        Self {
            nx: nx as usize,
            ny: ny as usize,
            slab: 0,
            parent: Vec::new(),
            bbox: Vec::new(),
            count: Vec::new(),
            prev: vec![NONE; nx as usize * ny as usize],
            prev_runs: Vec::new(),
            spare: Vec::new(),
            spare_runs: Vec::new(),
            first_runs: Vec::new(),
            first_z: true,
            z0: 0,
            prev_last_blocks: Vec::new(),
            areas: Vec::new(),
            active: Vec::new(),
            out: Blocks::default(),
        }
    }

    fn find(&mut self, mut a: u32) -> u32 {
        while self.parent[a as usize] != a {
            let p = self.parent[a as usize];
            self.parent[a as usize] = self.parent[p as usize];
            a = p;
        }
        a
    }

    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.parent[hi as usize] = lo;
            let hb = self.bbox[hi as usize];
            self.bbox[lo as usize] = self.bbox[lo as usize].union(&hb);
            self.count[lo as usize] += self.count[hi as usize];
        }
    }

    /// Adds slice `z` of the open slab (the tests' form; prep gives runs).
    #[cfg(test)]
    pub fn push(&mut self, z: u32, mask: &[bool]) {
        self.push_runs(z, crate::grow::mask_spans(mask, self.nx));
    }

    /// [`BlockBuilder::push`] of a slice given as its runs: the maximal
    /// runs `start..end` (linear indices, each within one row) of its
    /// voxels, in scan order.
    pub(crate) fn push_runs(&mut self, z: u32, runs: Vec<(usize, usize)>) {
        let (nx, ny) = (self.nx, self.ny);
        // The slice's labels go into the spare buffer (two slices old),
        // reset where its runs were: no per-slice pass over empty space.
        let mut cur = std::mem::take(&mut self.spare);
        if cur.len() == nx * ny {
            for &(a, b) in &self.spare_runs {
                cur[a..b].fill(NONE);
            }
        } else {
            cur = vec![NONE; nx * ny];
        }
        let mut area = 0u64;
        // By runs of a row: a run takes the label of the voxel above its
        // first voxel (or a new one) and joins every label above it and
        // in the previous slice — the 6-connected scan, voxel for voxel,
        // with repeated neighbours skipped and the run's box and count
        // added at once.
        for &(a, b) in &runs {
            let y = a / nx;
            let (x0, x) = (a - y * nx, b - y * nx);
            area += (b - a) as u64;
            let up = |c: &[u32], i: usize| if y > 0 { c[i - nx] } else { NONE };
            let mut l = up(&cur, a);
            if l == NONE {
                l = self.parent.len() as u32;
                self.parent.push(l);
                self.bbox.push(Box3::EMPTY);
                self.count.push(0);
            }
            let (mut last_up, mut last_prev) = (NONE, NONE);
            for i in a..b {
                cur[i] = l;
                let u = up(&cur, i);
                if u != NONE && u != last_up {
                    self.union(l, u);
                    last_up = u;
                }
            }
            let r = self.find(l) as usize;
            self.bbox[r].include([x0 as u32, y as u32, z]);
            self.bbox[r].include([x as u32 - 1, y as u32, z]);
            self.count[r] += (x - x0) as u64;
            if !self.first_z {
                for i in a..b {
                    let p = self.prev[i];
                    if p != NONE && p != last_prev {
                        self.union(l, p);
                        last_prev = p;
                    }
                }
            }
        }
        self.areas.push(area);
        if self.first_z {
            // Every voxel of a run has the run's label.
            self.first_runs = runs.iter().map(|&(a, b)| (a, b, cur[a])).collect();
            self.z0 = z;
        }
        self.spare = std::mem::replace(&mut self.prev, cur);
        self.spare_runs = std::mem::replace(&mut self.prev_runs, runs);
        self.first_z = false;
    }

    /// True when slice `k` has a smaller area than both neighbours.
    fn local_min(&self, k: usize) -> bool {
        k > 0
            && k + 1 < self.areas.len()
            && self.areas[k] < self.areas[k - 1]
            && self.areas[k] < self.areas[k + 1]
    }

    /// Closes the open slab: its regions become blocks, and groups go on,
    /// start or close.
    pub fn close_slab(&mut self) {
        if self.first_z {
            return;
        }
        // A slab of more regions than MAX_BLOCKS_PER_SLAB (a noisy mask) is
        // one block, as a slice of too many regions is one rectangle: the
        // tables stay bounded by the slab count, not the noise.
        let mut roots = HashSet::new();
        for l in 0..self.parent.len() as u32 {
            if roots.insert(self.find(l)) && roots.len() > MAX_BLOCKS_PER_SLAB {
                for l in 1..self.parent.len() as u32 {
                    self.union(0, l);
                }
                break;
            }
        }
        drop(roots);
        let base = self.out.blocks.len();
        let mut block_of_root: HashMap<u32, usize> = HashMap::new();
        let mut resolve = |this: &mut Self, l: u32| -> u32 {
            if l == NONE {
                return NONE;
            }
            let r = this.find(l);
            let next = base + block_of_root.len();
            let b = *block_of_root.entry(r).or_insert_with(|| {
                this.out.blocks.push(Block {
                    slab: this.slab,
                    bbox: this.bbox[r as usize],
                    count: this.count[r as usize],
                });
                next
            });
            b as u32
        };
        // Every component becomes a block, in order of its first label.
        for l in 0..self.parent.len() as u32 {
            resolve(self, l);
        }
        // The first and last slices' runs with their blocks.
        let first: Vec<(usize, usize, u32)> = std::mem::take(&mut self.first_runs)
            .into_iter()
            .map(|(a, b, l)| (a, b, resolve(self, l)))
            .collect();
        let last: Vec<(usize, usize, u32)> = std::mem::take(&mut self.prev_runs)
            .into_iter()
            .map(|(a, b)| (a, b, resolve(self, self.prev[a])))
            .collect();
        // Blocks touching across the face to the previous slab: runs of
        // its last slice and this slab's first that share a voxel (both
        // lists in scan order, so one merge walk).
        let (mut old_to_new, mut new_to_old): (
            HashMap<u32, HashSet<u32>>,
            HashMap<u32, HashSet<u32>>,
        ) = Default::default();
        let mut k = 0;
        for &(a, b, n) in &first {
            let olds = &self.prev_last_blocks;
            while k < olds.len() && olds[k].1 <= a {
                k += 1;
            }
            for &(_, _, o) in olds[k..].iter().take_while(|o| o.0 < b) {
                old_to_new.entry(o).or_default().insert(n);
                new_to_old.entry(n).or_default().insert(o);
            }
        }
        let z0 = self.z0 as usize;
        let boundary_min = z0 > 0 && (self.local_min(z0 - 1) || self.local_min(z0));
        let active = std::mem::take(&mut self.active);
        let group_of_last: HashMap<u32, usize> =
            active.iter().map(|&(g, b)| (b as u32, g)).collect();
        for b in base..self.out.blocks.len() {
            let olds: Vec<u32> = new_to_old
                .get(&(b as u32))
                .map(|s| {
                    s.iter()
                        .copied()
                        .filter(|o| group_of_last.contains_key(o))
                        .collect()
                })
                .unwrap_or_default();
            let continues = match olds.as_slice() {
                [o] if !boundary_min && old_to_new.get(o).is_some_and(|n| n.len() == 1) => {
                    group_of_last.get(o).copied()
                }
                _ => None,
            };
            let g = match continues {
                Some(g) => {
                    self.out.groups[g].blocks.push(b);
                    g
                }
                None => {
                    self.out.groups.push(BlockGroup {
                        blocks: vec![b],
                        bbox: Box3::EMPTY,
                    });
                    self.out.groups.len() - 1
                }
            };
            self.active.push((g, b));
        }
        // The next slab starts afresh: the last slice's labels are reset.
        for &(a, b, _) in &last {
            self.prev[a..b].fill(NONE);
        }
        self.prev_last_blocks = last;
        self.parent.clear();
        self.bbox.clear();
        self.count.clear();
        self.first_z = true;
        self.slab += 1;
    }

    /// Closes the last slab and returns blocks and groups.
    pub fn finish(mut self) -> Blocks {
        self.close_slab();
        for g in &mut self.out.groups {
            g.bbox = g
                .blocks
                .iter()
                .fold(Box3::EMPTY, |a, &b| a.union(&self.out.blocks[b].bbox));
        }
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs slices (as strings of '#' per row) through the builder with the
    /// given slab lengths.
    fn build(slices: &[Vec<&str>], slab_lengths: &[usize]) -> Blocks {
        let nx = slices[0][0].len();
        let ny = slices[0].len();
        let mut b = BlockBuilder::new(nx as u32, ny as u32);
        let mut z = 0;
        for &len in slab_lengths {
            for _ in 0..len {
                let m: Vec<bool> = slices[z]
                    .iter()
                    .flat_map(|r| r.chars().map(|c| c == '#'))
                    .collect();
                b.push(z as u32, &m);
                z += 1;
            }
            b.close_slab();
        }
        b.finish()
    }

    #[test]
    fn straight_tube_is_one_group_of_one_block_per_slab() {
        let s: Vec<Vec<&str>> = (0..6).map(|_| vec!["....", ".##.", "...."]).collect();
        let r = build(&s, &[2, 2, 2]);
        assert_eq!(r.blocks.len(), 3);
        assert_eq!(r.groups.len(), 1);
        assert_eq!(r.groups[0].blocks, vec![0, 1, 2]);
        assert_eq!(r.groups[0].bbox, Box3::new([1, 1, 0], [3, 2, 6]));
        assert_eq!(r.blocks.iter().map(|b| b.count).sum::<u64>(), 12);
    }

    #[test]
    fn split_and_merge_close_groups() {
        let trunk = vec!["######"];
        let fork = vec!["#....#"];
        let s = vec![
            trunk.clone(),
            trunk.clone(),
            fork.clone(),
            fork.clone(),
            trunk.clone(),
            trunk,
        ];
        let r = build(&s, &[2, 2, 2]);
        // Slab 1 holds two blocks (the fork's arms); slab 2 one again.
        assert_eq!(
            r.blocks.iter().map(|b| b.slab).collect::<Vec<_>>(),
            vec![0, 1, 1, 2]
        );
        // Trunk, two arms (split closes the trunk), the join (merge): 4 groups.
        assert_eq!(r.groups.len(), 4);
    }

    #[test]
    fn interior_components_are_blocks_too() {
        let s = vec![vec!["...."], vec!["..#."], vec!["...."]];
        let r = build(&s, &[3]);
        assert_eq!((r.blocks.len(), r.blocks[0].count), (1, 1));
    }

    #[test]
    fn a_u_inside_one_slab_is_one_block() {
        let s = vec![vec!["#..#"], vec!["#..#"], vec!["####"]];
        let r = build(&s, &[3]);
        assert_eq!(r.blocks.len(), 1);
        assert_eq!(r.blocks[0].count, 8);
    }

    #[test]
    fn local_minimum_at_the_boundary_closes_the_group() {
        let wide = vec!["####"];
        let neck = vec!["#..."];
        let s = vec![wide.clone(), neck.clone(), wide.clone(), wide];
        // Slab boundary after the neck (z = 1 is a local minimum).
        let r = build(&s, &[2, 2]);
        assert_eq!(r.blocks.len(), 2);
        assert_eq!(r.groups.len(), 2, "the neck closes the group");
        let r = build(
            &[vec!["####"], vec!["###."], vec!["##.."], vec!["#..."]],
            &[2, 2],
        );
        assert_eq!(r.groups.len(), 1, "a shrinking tube has no local minimum");
    }
}
