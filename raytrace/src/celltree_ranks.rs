//! The cell-tree of a frame traced across ranks (docs/algorithms.md §15).
//!
//! A node lives on the rank that owns its cell, so a ray entering a cell
//! finds or makes its node where the cell's queue is: the nodes of one
//! rank are a [`PartTree`], and a node's parent is a [`GlobalNode`] —
//! the root, or (rank, local id) on any rank. A ray crossing to another
//! rank carries its sender's local tag; the receiver reads it with the
//! sending rank as the parent's id. The key (parent, cell) is unique on
//! the cell's owner, so the parts together hold exactly the nodes one
//! process would build, and [`merge`] joins them into one [`CellTree`]
//! (parents first, each node's rays and generation as one process counts
//! them).
//!
//! Ranks follow a planned schedule with [`crate::schedule::PlanShare`];
//! [`replay_ranks`] replays that on a tree round by round (a node whose
//! parent was processed on another rank is ready one round later), which
//! is what each rank's fetches must equal.

use crate::celltree::{CellTree, NodeId, ROOT};
use crate::error::Error;
use crate::search::Replayed;
use crate::Result;
use std::collections::{BTreeMap, HashMap};

/// A cell-tree node named across ranks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GlobalNode {
    Root,
    /// Node `local` (from 1) of rank `rank`'s part.
    Part {
        rank: u32,
        local: u32,
    },
}

/// One node of a rank's part of the tree.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PartNode {
    pub parent: GlobalNode,
    pub cell: u32,
    pub rays: u64,
}

/// The nodes of the cells one rank owns. Local id `i ≥ 1` is
/// `nodes()[i − 1]`; a ray's tag on this rank is its node's local id
/// ([`ROOT`] before it enters a cell).
#[derive(Clone, Debug, Default)]
pub struct PartTree {
    rank: u32,
    nodes: Vec<PartNode>,
    index: HashMap<(GlobalNode, u32), u32>,
}

/// Bytes of one node on the wire: parent rank (`u32::MAX` for the root),
/// parent local id, cell, rays.
const NODE_BYTES: usize = 4 + 4 + 4 + 8;

impl PartTree {
    /// An empty part for rank `rank`.
    pub fn new(rank: usize) -> Self {
        Self {
            rank: rank as u32,
            ..Self::default()
        }
    }

    /// The rank this part belongs to.
    pub fn rank(&self) -> usize {
        self.rank as usize
    }

    /// Tags a ray whose node is `parent` entering `cell` (owned here):
    /// `parent`'s child of that cell, made if missing; its rays go up by one.
    pub fn enter(&mut self, parent: GlobalNode, cell: u32) -> NodeId {
        let next = self.nodes.len() as u32 + 1;
        let id = *self.index.entry((parent, cell)).or_insert(next);
        if id == next {
            self.nodes.push(PartNode {
                parent,
                cell,
                rays: 0,
            });
        }
        self.nodes[id as usize - 1].rays += 1;
        id
    }

    /// The cell of local node `tag` (not the root).
    pub fn cell(&self, tag: NodeId) -> u32 {
        self.nodes[tag as usize - 1].cell
    }

    /// The global name of this rank's tag `tag`.
    pub fn global(&self, tag: NodeId) -> GlobalNode {
        if tag == ROOT {
            GlobalNode::Root
        } else {
            GlobalNode::Part {
                rank: self.rank,
                local: tag,
            }
        }
    }

    /// The global name of tag `tag` of a ray sent by rank `from`.
    pub fn sender(from: usize, tag: NodeId) -> GlobalNode {
        if tag == ROOT {
            GlobalNode::Root
        } else {
            GlobalNode::Part {
                rank: from as u32,
                local: tag,
            }
        }
    }

    /// The nodes, in local id order.
    pub fn nodes(&self) -> &[PartNode] {
        &self.nodes
    }

    /// The nodes as bytes, for gathering ([`PartTree::decode`] reads them).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.nodes.len() * NODE_BYTES);
        for n in &self.nodes {
            let (r, l) = match n.parent {
                GlobalNode::Root => (u32::MAX, 0),
                GlobalNode::Part { rank, local } => (rank, local),
            };
            for v in [r, l, n.cell] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&n.rays.to_le_bytes());
        }
        out
    }

    /// Rank `rank`'s part from [`PartTree::encode`]'s bytes.
    pub fn decode(rank: usize, bytes: &[u8]) -> Result<Self> {
        if !bytes.len().is_multiple_of(NODE_BYTES) {
            return Err(Error::invalid(
                "cell-tree part",
                format!(
                    "rank {rank}: {} bytes is not a whole number of {NODE_BYTES}-byte nodes",
                    bytes.len()
                ),
            ));
        }
        let mut part = PartTree::new(rank);
        for b in bytes.chunks_exact(NODE_BYTES) {
            let u = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
            let parent = match (u(0), u(4)) {
                (u32::MAX, _) => GlobalNode::Root,
                (rank, local) => GlobalNode::Part { rank, local },
            };
            let mut r = [0u8; 8];
            r.copy_from_slice(&b[12..20]);
            let node = PartNode {
                parent,
                cell: u(8),
                rays: u64::from_le_bytes(r),
            };
            let id = part.nodes.len() as u32 + 1;
            if part.index.insert((parent, node.cell), id).is_some() {
                return Err(Error::invalid(
                    "cell-tree part",
                    format!(
                        "rank {rank}: two nodes of cell {} under one parent",
                        node.cell
                    ),
                ));
            }
            part.nodes.push(node);
        }
        Ok(part)
    }
}

/// The ranks' parts joined into one tree, parents first: a node's children
/// in (rank, local id) order. Every parent must be in some part, and no
/// two ranks may hold the same (parent, cell).
pub fn merge(parts: &[PartTree]) -> Result<CellTree> {
    let mut children: HashMap<GlobalNode, Vec<(u32, u32)>> = HashMap::new();
    let mut count = 0usize;
    for p in parts {
        for (i, n) in p.nodes.iter().enumerate() {
            children
                .entry(n.parent)
                .or_default()
                .push((p.rank, i as u32 + 1));
            count += 1;
        }
    }
    let by_rank: HashMap<u32, &PartTree> = parts.iter().map(|p| (p.rank, p)).collect();
    let mut tree = CellTree::new();
    let mut stack = vec![(GlobalNode::Root, ROOT)];
    let mut placed = 0usize;
    while let Some((g, id)) = stack.pop() {
        let Some(mut kids) = children.remove(&g) else {
            continue;
        };
        kids.sort_unstable();
        for (rank, local) in kids {
            let n = by_rank[&rank].nodes[local as usize - 1];
            if tree.children(id).iter().any(|&c| tree.node(c).0 == n.cell) {
                return Err(Error::invalid(
                    "cell-tree parts",
                    format!("two ranks hold a node of cell {} under one parent", n.cell),
                ));
            }
            let child = tree.enter_rays(id, n.cell, n.rays);
            placed += 1;
            stack.push((GlobalNode::Part { rank, local }, child));
        }
    }
    if placed != count {
        let orphan = children.keys().next().copied();
        return Err(Error::invalid(
            "cell-tree parts",
            format!(
                "{} of {count} nodes hang from parents no part holds (e.g. {orphan:?})",
                count - placed
            ),
        ));
    }
    Ok(tree)
}

/// Each rank `r` following `schedules[r]` as [`crate::schedule::PlanShare`]
/// follows it, replayed on `tree` in the rounds ranks trace in: `owner`
/// gives each cell's rank; the root's children are ready in the first
/// round on their cells' owners; a processed node's children are ready at
/// once on the same rank and in the next round on another. In each round
/// a rank picks until none of its nodes is ready: the earliest entry of
/// its schedule not yet used whose cell has nodes ready, else the cell
/// with the most rays ready (ties to the lowest cell, a leftover). Each
/// rank's picks, in order.
pub fn replay_ranks(
    tree: &CellTree,
    schedules: &[Vec<u32>],
    owner: &dyn Fn(u32) -> usize,
) -> Vec<Replayed> {
    let ranks = schedules.len();
    let mut out = vec![
        Replayed {
            picks: Vec::new(),
            leftovers: 0
        };
        ranks
    ];
    let mut used: Vec<Vec<bool>> = schedules.iter().map(|s| vec![false; s.len()]).collect();
    // Ready nodes per rank, by cell; those ready from the next round.
    let mut ready: Vec<BTreeMap<u32, Vec<NodeId>>> = vec![BTreeMap::new(); ranks];
    let mut next: Vec<Vec<NodeId>> = vec![Vec::new(); ranks];
    for &c in tree.children(ROOT) {
        next[owner(tree.node(c).0)].push(c);
    }
    let rays = |ns: &Vec<NodeId>| -> u64 { ns.iter().map(|&n| tree.node(n).2).sum() };
    while next.iter().any(|n| !n.is_empty()) {
        for (r, arrived) in next.iter_mut().enumerate() {
            for n in arrived.drain(..) {
                ready[r].entry(tree.node(n).0).or_default().push(n);
            }
        }
        for r in 0..ranks {
            let schedule = &schedules[r];
            while !ready[r].is_empty() {
                let planned = (0..schedule.len())
                    .find(|&i| !used[r][i] && ready[r].contains_key(&schedule[i]));
                let cell = match planned {
                    Some(i) => {
                        used[r][i] = true;
                        schedule[i]
                    }
                    None => {
                        out[r].leftovers += 1;
                        *ready[r]
                            .iter()
                            .rev()
                            .max_by(|a, b| rays(a.1).cmp(&rays(b.1)))
                            .expect("a rank with ready nodes")
                            .0
                    }
                };
                out[r].picks.push(cell);
                for n in ready[r].remove(&cell).unwrap_or_default() {
                    for &k in tree.children(n) {
                        let to = owner(tree.node(k).0);
                        if to == r {
                            ready[r].entry(tree.node(k).0).or_default().push(k);
                        } else {
                            next[to].push(k);
                        }
                    }
                }
            }
        }
    }
    out
}

/// The next frame's schedules for ranks, planned from this frame's tree.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RankPlan {
    /// Rank `r` follows `schedules[r]` with [`crate::schedule::PlanShare`].
    pub schedules: Vec<Vec<u32>>,
    /// Each rank's fetches replaying them on the tree they came from.
    pub fetches: Vec<u64>,
    /// Which candidate won: `max-work` (empty schedules), `shared` (one
    /// process's plan, [`crate::search::plan`], for every rank) or
    /// `per-rank` (each rank's plan of its own projected tree).
    pub kind: &'static str,
}

/// The ranks' schedules for the next frame: of max-work, the one-process
/// plan shared by all, and each rank's own plan of the tree projected on
/// its cells, the one whose replay on `tree` ([`replay_ranks`]) has the
/// fewest fetches on the busiest rank (then in all; then the earlier) —
/// so never worse than max-work on the frame it came from. Cells cross
/// ranks between rounds, so a cell's nodes arrive in several rounds and a
/// one-process plan is only one candidate.
pub fn plan_ranks(
    tree: &CellTree,
    owner: &dyn Fn(u32) -> usize,
    ranks: usize,
    capacity: usize,
) -> RankPlan {
    let shared = crate::search::plan(tree, crate::search::beam_width(tree), capacity).schedule;
    let cells = tree
        .max_generations()
        .keys()
        .copied()
        .max()
        .map_or(0, |c| c + 1);
    let per_rank = (0..ranks)
        .map(|r| {
            let own: Vec<u32> = (0..cells).filter(|&c| owner(c) == r).collect();
            let p = tree.project(&own);
            crate::search::plan(&p, crate::search::beam_width(&p), capacity).schedule
        })
        .collect();
    let candidates = [
        ("max-work", vec![Vec::new(); ranks]),
        ("shared", vec![shared; ranks]),
        ("per-rank", per_rank),
    ];
    let mut best: Option<RankPlan> = None;
    for (kind, schedules) in candidates {
        let fetches = fetches_per_rank(&replay_ranks(tree, &schedules, owner), capacity);
        let key = |f: &[u64]| (f.iter().copied().max().unwrap_or(0), f.iter().sum::<u64>());
        if best
            .as_ref()
            .is_none_or(|b| key(&fetches) < key(&b.fetches))
        {
            best = Some(RankPlan {
                schedules,
                fetches,
                kind,
            });
        }
    }
    best.expect("three candidates")
}

/// Fetches per rank of [`replay_ranks`]'s picks with `capacity` cells
/// resident on each rank (LRU, as the tracers keep them).
pub fn fetches_per_rank(replayed: &[Replayed], capacity: usize) -> Vec<u64> {
    replayed.iter().map(|r| r.fetches(capacity)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parts built by routing paths by hand (cell `c` owned by `c % 2`)
    /// merge into the tree one process records from the same paths, and
    /// survive the wire.
    #[test]
    fn parts_merge_into_the_one_process_tree() {
        let paths: Vec<Vec<u32>> = vec![
            vec![0, 1, 2, 1],
            vec![0, 1, 3],
            vec![1, 0, 1],
            vec![2, 3, 0, 2],
            vec![0, 1, 2, 1],
            vec![3],
        ];
        let mut whole = CellTree::new();
        let mut parts = [PartTree::new(0), PartTree::new(1)];
        for p in &paths {
            whole.record_path(p);
            let (mut at, mut tag) = (0usize, ROOT);
            for &c in p {
                let r = (c % 2) as usize;
                let parent = PartTree::sender(at, tag);
                tag = parts[r].enter(parent, c);
                at = r;
            }
        }
        let wire: Vec<PartTree> = parts
            .iter()
            .map(|p| PartTree::decode(p.rank(), &p.encode()).expect("decode"))
            .collect();
        let merged = merge(&wire).expect("merge");
        assert_eq!(merged.len(), whole.len());
        assert_eq!(merged.signature(), whole.signature());
        assert_eq!(merged.signature().len(), whole.len());
        assert!(PartTree::decode(0, &[0u8; 7]).is_err());
        let mut orphan = PartTree::new(1);
        orphan.enter(GlobalNode::Part { rank: 0, local: 5 }, 1);
        assert!(merge(&[PartTree::new(0), orphan]).is_err());
    }
}
