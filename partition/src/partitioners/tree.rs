//! The flex-block tree (docs/algorithms.md §8): a binary tree whose inner nodes
//! hold an axis and a cut, and whose leaves are cells — boxes that tile the
//! volume box, each holding its tight-cropped flex-blocks and the render
//! node it is assigned to.
//!
//! Coordinates are voxel-grid units: voxel `i` spans `[i, i + 1)`, so a cut
//! at `c` on axis `a` separates voxels `< c` from voxels `≥ c`; cameras are
//! given in the same units (the caller maps world space).
//!
//! Visibility order, front to back: at each inner node visit first the side
//! that holds the eye (perspective) or faces the viewer (orthographic: the
//! low side when `d[axis] > 0`); ties — the eye on the cut plane, or
//! `d[axis] = 0` — go to the low side, always. Orthographic orders depend
//! only on the signs of `d`, so the 8 octants are precomputed.

use crate::{Box3, Error, Result};
use serde::{Deserialize, Serialize};

/// The `format` of tree files.
pub const TREE_FORMAT: &str = "flexblock-tree";
/// The tree file version this code writes and reads.
pub const TREE_VERSION: u32 = 1;

/// A tightly cropped box of non-empty data inside a cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FlexBlock {
    pub bbox: Box3,
    pub voxels: u64,
}

/// A leaf: its box, its flex-blocks and its render node.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Cell {
    pub bounds: Box3,
    pub node: u32,
    pub blocks: Vec<FlexBlock>,
}

/// A tree node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TreeNode {
    /// Children below (`lo`) and at or above (`hi`) the cut.
    Inner {
        axis: u8,
        cut: u32,
        lo: u32,
        hi: u32,
    },
    Leaf {
        cell: u32,
    },
}

/// The flex-block tree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlexBlockTree {
    pub format: String,
    pub version: u32,
    /// The volume box the leaves tile.
    pub bounds: Box3,
    pub nodes: Vec<TreeNode>,
    pub root: u32,
    pub cells: Vec<Cell>,
    /// Which partitioner made it, and its parameters (free text).
    pub made_by: String,
}

/// Incremental construction: splits of a box, in any order.
#[derive(Debug)]
pub struct TreeBuilder {
    nodes: Vec<TreeNode>,
    cells: Vec<Cell>,
}

impl Default for TreeBuilder {
    fn default() -> Self {
        Self::new()
    }
}

impl TreeBuilder {
    /// An empty builder.
    pub fn new() -> Self {
        Self {
            nodes: Vec::new(),
            cells: Vec::new(),
        }
    }

    /// A leaf for `bounds` assigned to `node`; returns its tree index.
    pub fn leaf(&mut self, bounds: Box3, node: u32, blocks: Vec<FlexBlock>) -> u32 {
        self.cells.push(Cell {
            bounds,
            node,
            blocks,
        });
        self.nodes.push(TreeNode::Leaf {
            cell: self.cells.len() as u32 - 1,
        });
        self.nodes.len() as u32 - 1
    }

    /// An inner node over two subtrees; returns its tree index.
    pub fn inner(&mut self, axis: u8, cut: u32, lo: u32, hi: u32) -> u32 {
        self.nodes.push(TreeNode::Inner { axis, cut, lo, hi });
        self.nodes.len() as u32 - 1
    }

    /// The finished tree rooted at `root`, checked (see [`FlexBlockTree::validate`]).
    pub fn finish(self, bounds: Box3, root: u32, made_by: String) -> Result<FlexBlockTree> {
        let t = FlexBlockTree {
            format: TREE_FORMAT.into(),
            version: TREE_VERSION,
            bounds,
            nodes: self.nodes,
            root,
            cells: self.cells,
            made_by,
        };
        t.validate()?;
        Ok(t)
    }
}

impl FlexBlockTree {
    /// Render nodes the cells are dealt to: one more than the largest
    /// node id (0 for a tree without cells).
    pub fn node_count(&self) -> usize {
        self.cells
            .iter()
            .map(|c| c.node as usize + 1)
            .max()
            .unwrap_or(0)
    }

    /// The same partition of pyramid level `level`, whose voxel `i` covers
    /// level-0 voxels `[i·2^level, (i+1)·2^level)`: every bound and cut `x`
    /// becomes `⌈x / 2^level⌉` (monotone, so cells still tile the volume
    /// and neighbours still share their faces). Cells that shrink to
    /// nothing stay in the tree, empty; a node left with no voxel is an
    /// error.
    pub fn coarsened(&self, level: u32) -> Result<Self> {
        let f = |x: u32| ((u64::from(x) + (1u64 << level) - 1) >> level) as u32;
        let fb = |b: Box3| Box3::new(b.lo.map(f), b.hi.map(f));
        let mut t = self.clone();
        t.bounds = fb(t.bounds);
        for n in &mut t.nodes {
            if let TreeNode::Inner { cut, .. } = n {
                *cut = f(*cut);
            }
        }
        for c in &mut t.cells {
            c.bounds = fb(c.bounds);
            // A flex-block's data box grows to the level voxels it meets,
            // within its cell.
            let cell = c.bounds;
            for b in &mut c.blocks {
                let lo: [u32; 3] = std::array::from_fn(|k| (b.bbox.lo[k] >> level).max(cell.lo[k]));
                let hi: [u32; 3] =
                    std::array::from_fn(|k| f(b.bbox.hi[k]).min(cell.hi[k]).max(lo[k]));
                b.bbox = Box3::new(lo, hi);
            }
        }
        let nodes = t.cells.iter().map(|c| c.node + 1).max().unwrap_or(0);
        for n in 0..nodes {
            if !t.cells.iter().any(|c| c.node == n && !c.bounds.is_empty()) {
                return Err(Error::Invalid(format!(
                    "render node {n} has no voxels at level {level} ({:?} voxels): use fewer nodes or a finer level",
                    t.bounds.hi
                )));
            }
        }
        Ok(t)
    }

    /// Checks the structure: every node reached once, cuts strictly inside
    /// their boxes, each leaf's box equal to the box its splits give (so
    /// the leaves tile `bounds`), flex-blocks inside their cells.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| Error::Invalid(format!("flex-block tree: {why}"));
        let mut seen = vec![false; self.nodes.len()];
        let mut stack = vec![(self.root, self.bounds)];
        let mut leaves = 0;
        while let Some((i, b)) = stack.pop() {
            let n = *self
                .nodes
                .get(i as usize)
                .ok_or_else(|| bad(format!("node {i} does not exist")))?;
            if std::mem::replace(&mut seen[i as usize], true) {
                return Err(bad(format!("node {i} is reached twice")));
            }
            match n {
                TreeNode::Inner { axis, cut, lo, hi } => {
                    let a = axis as usize;
                    if a > 2 || cut <= b.lo[a] || cut >= b.hi[a] {
                        return Err(bad(format!(
                            "node {i}: cut {cut} on axis {axis} is not inside {b:?}"
                        )));
                    }
                    let (mut l, mut h) = (b, b);
                    l.hi[a] = cut;
                    h.lo[a] = cut;
                    stack.push((lo, l));
                    stack.push((hi, h));
                }
                TreeNode::Leaf { cell } => {
                    let c = self
                        .cells
                        .get(cell as usize)
                        .ok_or_else(|| bad(format!("cell {cell} does not exist")))?;
                    if c.bounds != b {
                        return Err(bad(format!(
                            "cell {cell} says {:?}, its splits give {b:?}",
                            c.bounds
                        )));
                    }
                    if let Some(f) = c
                        .blocks
                        .iter()
                        .find(|f| f.bbox.intersect(&c.bounds) != f.bbox)
                    {
                        return Err(bad(format!(
                            "cell {cell}: flex-block {:?} leaves the cell",
                            f.bbox
                        )));
                    }
                    leaves += 1;
                }
            }
        }
        if leaves != self.cells.len() || seen.iter().any(|s| !s) {
            return Err(bad("unreachable nodes or cells".into()));
        }
        Ok(())
    }

    /// Front-to-back cell order for an orthographic view direction `d`.
    pub fn order_orthographic(&self, d: [f64; 3]) -> Vec<u32> {
        self.order_by(|axis, _| d[axis as usize] < 0.0)
    }

    /// Front-to-back cell order for a perspective eye (grid coordinates).
    pub fn order_perspective(&self, eye: [f64; 3]) -> Vec<u32> {
        self.order_by(|axis, cut| eye[axis as usize] > f64::from(cut))
    }

    /// The 8 orthographic orders; octant bit `a` set means `d[a] > 0`.
    pub fn octant_table(&self) -> [Vec<u32>; 8] {
        std::array::from_fn(|o| {
            let d = [0, 1, 2].map(|a| if o >> a & 1 == 1 { 1.0 } else { -1.0 });
            self.order_orthographic(d)
        })
    }

    /// Traversal visiting the high side first where `high_first` says so.
    fn order_by(&self, high_first: impl Fn(u8, u32) -> bool) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.cells.len());
        let mut stack = vec![self.root];
        while let Some(i) = stack.pop() {
            match self.nodes[i as usize] {
                TreeNode::Leaf { cell } => out.push(cell),
                TreeNode::Inner { axis, cut, lo, hi } => {
                    let (first, second) = if high_first(axis, cut) {
                        (hi, lo)
                    } else {
                        (lo, hi)
                    };
                    stack.push(second);
                    stack.push(first);
                }
            }
        }
        out
    }

    /// For every cell and face (−x, +x, −y, +y, −z, +z) the cells across it.
    pub fn neighbours(&self) -> Vec<[Vec<u32>; 6]> {
        let n = self.cells.len();
        let mut out: Vec<[Vec<u32>; 6]> = (0..n).map(|_| Default::default()).collect();
        for (i, faces) in out.iter_mut().enumerate() {
            for j in 0..n {
                let (a, b) = (&self.cells[i].bounds, &self.cells[j].bounds);
                for axis in 0..3 {
                    let (o1, o2) = ((axis + 1) % 3, (axis + 2) % 3);
                    let overlap = |k: usize| a.lo[k] < b.hi[k] && b.lo[k] < a.hi[k];
                    if overlap(o1) && overlap(o2) {
                        if a.hi[axis] == b.lo[axis] {
                            faces[2 * axis + 1].push(j as u32);
                        }
                        if a.lo[axis] == b.hi[axis] {
                            faces[2 * axis].push(j as u32);
                        }
                    }
                }
            }
        }
        out
    }

    /// Writes the tree as JSON (`format`, `version`, …).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| Error::Invalid(e.to_string()))
    }

    /// Reads a tree file and validates it.
    pub fn from_json(text: &str, name: &str) -> Result<Self> {
        let t: FlexBlockTree =
            serde_json::from_str(text).map_err(|e| Error::Invalid(format!("{name}: {e}")))?;
        if t.format != TREE_FORMAT || t.version != TREE_VERSION {
            return Err(Error::Invalid(format!(
                "{name}: format `{}` version {} (this flexblock reads `{TREE_FORMAT}` version {TREE_VERSION})",
                t.format, t.version
            )));
        }
        t.validate()
            .map_err(|e| Error::Invalid(format!("{name}: {e}")))?;
        Ok(t)
    }
}
