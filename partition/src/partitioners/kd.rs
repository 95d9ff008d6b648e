//! Tree partitioners: grid, slab-projected kd-tree, and the kd-tree
//! baseline that re-reads the store in every recursion (docs/algorithms.md §7).

use super::{Cell, FlexBlock, FlexBlockTree, TreeBuilder};
use crate::store::Store;
use crate::{BaseBrick, Box3, Error, Result, SlabProjection};

/// What a partitioner works from: a store's slab projections, base bricks
/// and (for the kd-tree baseline only) its slices.
#[derive(Debug)]
pub struct PartitionInput<'a> {
    pub dims: [u32; 3],
    pub bytes_per_voxel: u64,
    pub slabs: Vec<SlabProjection>,
    pub bricks: &'a [BaseBrick],
    pub store: &'a Store,
    /// Work of each base brick in the load unit of the DPs (1 each: the
    /// brick count; or calibrated work under a transfer function, see
    /// [`super::CostProfile`]).
    pub work: Vec<u64>,
    /// The work at the grain of 8³ blocks, when known
    /// ([`PartitionInput::with_block_weights`]): node work counts blocks,
    /// and moving walls may cut inside tiles.
    pub fine: Option<super::FineWork>,
}

impl<'a> PartitionInput<'a> {
    /// The input of `store`.
    pub fn from_store(store: &'a Store) -> Result<Self> {
        let m = &store.manifest;
        if m.stats.nonempty_voxels == 0 {
            return Err(Error::Invalid(
                "the store holds no non-empty voxel: nothing to partition".into(),
            ));
        }
        Ok(Self {
            dims: m.dims,
            bytes_per_voxel: m.voxel.bytes() as u64,
            slabs: store.slabs()?,
            bricks: &m.bricks,
            store,
            work: vec![1; m.bricks.len()],
            fine: None,
        })
    }

    /// The same input with `work` per base brick (same order as `bricks`).
    pub fn with_work(mut self, work: Vec<u64>) -> Result<Self> {
        if work.len() != self.bricks.len() {
            return Err(Error::Invalid(format!(
                "{} work values for {} base bricks",
                work.len(),
                self.bricks.len()
            )));
        }
        self.work = work;
        self.fine = None;
        Ok(self)
    }

    /// Work per node of `tree`: with block work, that of the 8³ blocks
    /// the node's cells meet (a node samples only inside its cells);
    /// otherwise the work of every base brick whose tile meets one of the
    /// node's cells (a tile cut by a face counts on both sides, as it is
    /// uploaded and sampled on both).
    pub fn node_work(&self, tree: &FlexBlockTree, nodes: usize) -> Vec<u64> {
        let mut out = vec![0u64; nodes];
        if let Some(f) = &self.fine {
            for c in &tree.cells {
                if let Some(w) = out.get_mut(c.node as usize) {
                    *w += f.of(&c.bounds);
                }
            }
            // Back to brick units, rounded.
            return out.iter().map(|&w| (w + f.scale / 2) / f.scale).collect();
        }
        let t = self.store.manifest.brick_size;
        for (n, w) in out.iter_mut().enumerate() {
            for (b, &bw) in self.bricks.iter().zip(&self.work) {
                let lo = b.tile.map(|v| v * t);
                let tile = Box3::new(lo, std::array::from_fn(|a| lo[a] + t));
                if tree
                    .cells
                    .iter()
                    .any(|c| c.node as usize == n && !c.bounds.intersect(&tile).is_empty())
                {
                    *w += bw;
                }
            }
        }
        out
    }

    /// Flex-blocks of a cell: each base brick's tight box cut to the cell.
    /// They cover every non-empty voxel of the cell (base bricks cover all).
    pub fn flex_blocks(&self, cell: &Box3) -> Vec<FlexBlock> {
        self.bricks
            .iter()
            .map(|b| b.bbox.intersect(cell))
            .filter(|b| !b.is_empty())
            .map(|bbox| FlexBlock { bbox, voxels: 0 })
            .collect()
    }

    /// Non-empty voxels in `b` by column counts of the slab projections;
    /// exact when `b`'s z range is a union of whole slabs.
    fn sps_count(&self, b: &Box3, axis: usize) -> Vec<u64> {
        let mut out = vec![0u64; (b.hi[axis] - b.lo[axis]) as usize];
        for s in self
            .slabs
            .iter()
            .filter(|s| s.z0 >= b.lo[2] && s.z1 <= b.hi[2])
        {
            let Some(r) = s.bbox else { continue };
            for y in b.lo[1].max(r.y0)..b.hi[1].min(r.y1) {
                for x in b.lo[0].max(r.x0)..b.hi[0].min(r.x1) {
                    let c = u64::from(s.count(x, y));
                    let k = match axis {
                        0 => x,
                        1 => y,
                        _ => s.z0,
                    } - b.lo[axis];
                    out[k as usize] += c;
                }
            }
        }
        out
    }
}

/// A partitioner that produces a flex-block tree.
pub trait Partitioner {
    /// Short name for tables (`grid`, `kd`, `slab-kd`, …).
    fn name(&self) -> String;
    /// A tree with (at most) `nodes` cells, one render node each.
    fn partition(&self, input: &PartitionInput<'_>, nodes: usize) -> Result<FlexBlockTree>;
}

/// `N` equal cells of the volume box: a 2D grid over x, y (or 3D).
#[derive(Clone, Copy, Debug, Default)]
pub struct Grid {
    pub three_d: bool,
}

/// Factors `n` into one factor per entry of `sizes`, making the cells as
/// close to cubes as the sizes allow (smallest spread of log(size/factor)).
fn factor(n: usize, sizes: &[f64]) -> Vec<usize> {
    fn rec(n: usize, k: usize, out: &mut Vec<usize>, best: &mut (f64, Vec<usize>), sizes: &[f64]) {
        if k == 1 {
            out.push(n);
            let v: Vec<f64> = sizes
                .iter()
                .zip(out.iter())
                .map(|(s, &f)| (s / f as f64).ln())
                .collect();
            let spread = v.iter().copied().fold(f64::MIN, f64::max)
                - v.iter().copied().fold(f64::MAX, f64::min);
            if spread < best.0 - 1e-12 {
                *best = (spread, out.clone());
            }
            out.pop();
            return;
        }
        for f in (1..=n).filter(|f| n.is_multiple_of(*f)) {
            out.push(f);
            rec(n / f, k - 1, out, best, sizes);
            out.pop();
        }
    }
    let mut best = (f64::MAX, vec![n]);
    rec(n, sizes.len(), &mut Vec::new(), &mut best, sizes);
    best.1
}

/// Splits `[lo, hi)` into up to `parts` equal pieces: the distinct cuts.
fn even_cuts(lo: u32, hi: u32, parts: usize) -> Vec<u32> {
    let mut cuts: Vec<u32> = (1..parts)
        .map(|i| lo + ((u64::from(hi - lo) * i as u64) / parts as u64) as u32)
        .filter(|&c| c > lo && c < hi)
        .collect();
    cuts.dedup();
    cuts
}

/// A balanced subtree over the pieces of `b` cut along `axis` at `cuts`;
/// `leaf` builds each piece.
pub(crate) fn split_list(
    tb: &mut TreeBuilder,
    b: Box3,
    axis: usize,
    cuts: &[u32],
    leaf: &mut dyn FnMut(&mut TreeBuilder, Box3) -> u32,
) -> u32 {
    if cuts.is_empty() {
        return leaf(tb, b);
    }
    let mid = cuts.len() / 2;
    let c = cuts[mid];
    let (mut l, mut h) = (b, b);
    l.hi[axis] = c;
    h.lo[axis] = c;
    let lo = split_list(tb, l, axis, &cuts[..mid], leaf);
    let hi = split_list(tb, h, axis, &cuts[mid + 1..], leaf);
    tb.inner(axis as u8, c, lo, hi)
}

impl Partitioner for Grid {
    fn name(&self) -> String {
        if self.three_d {
            "grid-3d".into()
        } else {
            "grid".into()
        }
    }

    fn partition(&self, input: &PartitionInput<'_>, nodes: usize) -> Result<FlexBlockTree> {
        check_nodes(nodes)?;
        let d = input.dims.map(f64::from);
        let f = if self.three_d {
            factor(nodes, &d)
        } else {
            let mut v = factor(nodes, &d[..2]);
            v.push(1);
            v
        };
        let bounds = Box3::from_dims(input.dims);
        let mut tb = TreeBuilder::new();
        let mut next_node = 0u32;
        let cuts: Vec<Vec<u32>> = (0..3).map(|a| even_cuts(0, input.dims[a], f[a])).collect();
        let mut leaf = |tb: &mut TreeBuilder, b: Box3| {
            next_node += 1;
            tb.leaf(b, next_node - 1, input.flex_blocks(&b))
        };
        let mut by_z = |tb: &mut TreeBuilder, b: Box3| split_list(tb, b, 2, &cuts[2], &mut leaf);
        let mut by_y = |tb: &mut TreeBuilder, b: Box3| split_list(tb, b, 1, &cuts[1], &mut by_z);
        let root = split_list(&mut tb, bounds, 0, &cuts[0], &mut by_y);
        tb.finish(
            bounds,
            root,
            format!("{} {:?} for {nodes} nodes", self.name(), f),
        )
    }
}

fn check_nodes(nodes: usize) -> Result<()> {
    if nodes == 0 {
        return Err(Error::Invalid("at least one render node is needed".into()));
    }
    Ok(())
}

/// The cut in `[lo, hi)` whose prefix of `counts` (indexed from `lo`) comes
/// closest to `target`; ties go to the lowest cut. `None` when no cut fits.
fn balanced_cut(lo: u32, counts: &[u64], candidates: &[u32], target: f64) -> Option<u32> {
    let mut prefix = vec![0u64; counts.len() + 1];
    for (i, &c) in counts.iter().enumerate() {
        prefix[i + 1] = prefix[i] + c;
    }
    candidates.iter().copied().min_by(|&a, &b| {
        let da = (prefix[(a - lo) as usize] as f64 - target).abs();
        let db = (prefix[(b - lo) as usize] as f64 - target).abs();
        da.total_cmp(&db).then(a.cmp(&b))
    })
}

/// Axes of `b` by decreasing length (ties: x, y, z).
fn longest_axes(b: &Box3) -> [usize; 3] {
    let s = b.size();
    let mut a = [0, 1, 2];
    a.sort_by_key(|&k| std::cmp::Reverse(s[k]));
    a
}

/// Splits at the plane that divides the non-empty count in proportion
/// `⌊n/2⌋ : ⌈n/2⌉` along the longest side that can be cut, from slab
/// projections alone: z-cuts at slab boundaries, x/y counts by summing the
/// projections. Any `n`.
#[derive(Clone, Copy, Debug, Default)]
pub struct SlabKd;

impl Partitioner for SlabKd {
    fn name(&self) -> String {
        "slab-kd".into()
    }
    fn partition(&self, input: &PartitionInput<'_>, nodes: usize) -> Result<FlexBlockTree> {
        check_nodes(nodes)?;
        let bounds = Box3::from_dims(input.dims);
        let mut tb = TreeBuilder::new();
        let mut next = 0u32;
        let root = kd_split(&mut tb, input, bounds, nodes, &mut next, &|b, axis| {
            let counts = input.sps_count(b, axis);
            let cands: Vec<u32> = if axis == 2 {
                input
                    .slabs
                    .iter()
                    .map(|s| s.z0)
                    .filter(|&z| z > b.lo[2] && z < b.hi[2])
                    .collect()
            } else {
                (b.lo[axis] + 1..b.hi[axis]).collect()
            };
            (counts, cands)
        })?;
        tb.finish(bounds, root, format!("slab-kd for {nodes} nodes"))
    }
}

/// The baseline: the same splits with counts from re-reading every slice of
/// the region in each recursion (cuts anywhere; `n` a power of two).
#[derive(Clone, Copy, Debug, Default)]
pub struct KdTree;

impl Partitioner for KdTree {
    fn name(&self) -> String {
        "kd".into()
    }
    fn partition(&self, input: &PartitionInput<'_>, nodes: usize) -> Result<FlexBlockTree> {
        check_nodes(nodes)?;
        if !nodes.is_power_of_two() {
            return Err(Error::Invalid(format!("the kd-tree baseline needs a power-of-two node count, got {nodes} (slab-kd takes any)")));
        }
        let bounds = Box3::from_dims(input.dims);
        let mut tb = TreeBuilder::new();
        let mut next = 0u32;
        let failed = std::cell::RefCell::new(None);
        let root = kd_split(&mut tb, input, bounds, nodes, &mut next, &|b, axis| {
            let mut counts = vec![0u64; (b.hi[axis] - b.lo[axis]) as usize];
            for z in b.lo[2]..b.hi[2] {
                match input.store.read_slice(z) {
                    Ok((_, mask)) => {
                        for y in b.lo[1]..b.hi[1] {
                            for x in b.lo[0]..b.hi[0] {
                                if mask[(y * input.dims[0] + x) as usize] {
                                    counts[([x, y, z][axis] - b.lo[axis]) as usize] += 1;
                                }
                            }
                        }
                    }
                    Err(e) => {
                        failed.borrow_mut().get_or_insert(e);
                    }
                }
            }
            (counts, (b.lo[axis] + 1..b.hi[axis]).collect())
        })?;
        if let Some(e) = failed.into_inner() {
            return Err(e);
        }
        tb.finish(bounds, root, format!("kd for {nodes} nodes"))
    }
}

type CountFn<'f> = dyn Fn(&Box3, usize) -> (Vec<u64>, Vec<u32>) + 'f;

fn kd_split(
    tb: &mut TreeBuilder,
    input: &PartitionInput<'_>,
    b: Box3,
    n: usize,
    next: &mut u32,
    counts: &CountFn<'_>,
) -> Result<u32> {
    if n <= 1 {
        *next += 1;
        return Ok(tb.leaf(b, *next - 1, input.flex_blocks(&b)));
    }
    for axis in longest_axes(&b) {
        let (c, cands) = counts(&b, axis);
        let total: u64 = c.iter().sum();
        let target = total as f64 * (n / 2) as f64 / n as f64;
        if let Some(cut) = balanced_cut(b.lo[axis], &c, &cands, target) {
            let (mut l, mut h) = (b, b);
            l.hi[axis] = cut;
            h.lo[axis] = cut;
            let lo = kd_split(tb, input, l, n / 2, next, counts)?;
            let hi = kd_split(tb, input, h, n - n / 2, next, counts)?;
            return Ok(tb.inner(axis as u8, cut, lo, hi));
        }
    }
    // Nothing can be cut (a one-voxel box): one cell, the other nodes idle.
    *next += 1;
    Ok(tb.leaf(b, *next - 1, input.flex_blocks(&b)))
}

/// Per-node data of a tree partition, and its figures of merit.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PartitionStats {
    pub nodes: usize,
    pub cells: usize,
    /// Non-empty voxels per node (a node with no data counts as 0).
    pub voxels: Vec<u64>,
    /// Bytes of each node's flex-blocks (tight-cropped boxes × voxel size).
    pub bytes: Vec<u64>,
    pub max_bytes: u64,
    pub mean_bytes: f64,
    pub max_over_mean: f64,
    /// Images sent between nodes per frame (serial composite of nodes with data).
    pub images_per_frame: usize,
}

/// Measures `tree` against the store (exact voxel counts per cell by reading
/// the masks; not part of any partitioner's time).
pub fn stats(
    tree: &FlexBlockTree,
    input: &PartitionInput<'_>,
    nodes: usize,
) -> Result<PartitionStats> {
    let mut voxels = vec![0u64; nodes];
    let mut bytes = vec![0u64; nodes];
    for c in &tree.cells {
        let k = c.node as usize;
        if k >= nodes {
            return Err(Error::Invalid(format!(
                "cell assigned to node {k} of {nodes}"
            )));
        }
        bytes[k] += c.blocks.iter().map(|f| f.bbox.volume()).sum::<u64>() * input.bytes_per_voxel;
    }
    let cells: Vec<&Cell> = tree.cells.iter().collect();
    for z in 0..input.dims[2] {
        let (_, mask) = input.store.read_slice(z)?;
        for c in cells
            .iter()
            .filter(|c| c.bounds.lo[2] <= z && z < c.bounds.hi[2])
        {
            let b = c.bounds;
            let mut n = 0u64;
            for y in b.lo[1]..b.hi[1] {
                let row = (y * input.dims[0]) as usize;
                n += mask[row + b.lo[0] as usize..row + b.hi[0] as usize]
                    .iter()
                    .filter(|&&m| m)
                    .count() as u64;
            }
            voxels[c.node as usize] += n;
        }
    }
    let images = voxels.iter().filter(|&&v| v > 0).count().saturating_sub(1);
    Ok(PartitionStats::from_loads(
        nodes,
        tree.cells.len(),
        images,
        voxels,
        bytes,
    ))
}

impl PartitionStats {
    /// The figures of merit from per-node voxels and bytes.
    pub fn from_loads(
        nodes: usize,
        cells: usize,
        images_per_frame: usize,
        voxels: Vec<u64>,
        bytes: Vec<u64>,
    ) -> Self {
        let max_bytes = bytes.iter().copied().max().unwrap_or(0);
        let mean_bytes = bytes.iter().sum::<u64>() as f64 / nodes as f64;
        Self {
            nodes,
            cells,
            images_per_frame,
            voxels,
            bytes,
            max_bytes,
            mean_bytes,
            max_over_mean: if mean_bytes > 0.0 {
                max_bytes as f64 / mean_bytes
            } else {
                0.0
            },
        }
    }
}
