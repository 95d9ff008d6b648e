//! The cell-tree of a frame (docs/algorithms.md §10) and peeling it into the next
//! frame's fetch schedule.
//!
//! Every node but the root has a cell id and a ray count. An eye ray whose
//! first cell is `c` is tagged with the root's child of cell `c`; a ray
//! tagged `n` entering cell `c` is tagged with `n`'s child of cell `c`
//! (created if missing; counts incremented). A node's *generation* is 1 +
//! the number of its ancestors with the same cell id; `maxGen(i)` is the
//! largest generation among the current nodes of cell `i`, and
//! `Σ_i maxGen(i)` over a frame's full tree is a lower bound on that frame's
//! fetches at a residency of one cell.

use std::collections::BTreeMap;

/// Index of a node; the root is 0.
pub type NodeId = u32;

/// The root's id.
pub const ROOT: NodeId = 0;

#[derive(Clone, Debug, PartialEq, Eq)]
struct Node {
    cell: u32,
    parent: NodeId,
    children: Vec<NodeId>,
    rays: u64,
    generation: u32,
    /// The nearest ancestor of the same cell (`ROOT` when none).
    same: NodeId,
}

/// A cell-tree.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CellTree {
    nodes: Vec<Node>,
    /// One more than the largest cell id of any node (0 for the root alone).
    cells: usize,
}

impl Default for CellTree {
    fn default() -> Self {
        Self::new()
    }
}

/// A peeled schedule and how it was made.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Peeling {
    /// Cells to process, in order.
    pub schedule: Vec<u32>,
    pub completion_peels: u32,
    pub split_peels: u32,
}

impl CellTree {
    /// A tree holding only the root.
    pub fn new() -> Self {
        Self {
            nodes: vec![Node {
                cell: u32::MAX,
                parent: ROOT,
                children: Vec::new(),
                rays: 0,
                generation: 0,
                same: ROOT,
            }],
            cells: 0,
        }
    }

    /// Tags a ray tagged `from` that enters `cell`: `from`'s child of that
    /// cell, created if missing; its ray count goes up by one.
    pub fn enter(&mut self, from: NodeId, cell: u32) -> NodeId {
        self.enter_rays(from, cell, 1)
    }

    /// As [`CellTree::enter`] for `rays` rays at once (a tree rebuilt from
    /// ranks' parts, [`crate::celltree_ranks`]).
    pub fn enter_rays(&mut self, from: NodeId, cell: u32, rays: u64) -> NodeId {
        let found = self.nodes[from as usize]
            .children
            .iter()
            .copied()
            .find(|&c| self.nodes[c as usize].cell == cell);
        let id = match found {
            Some(c) => c,
            None => {
                let generation = 1 + self
                    .ancestors(from)
                    .filter(|&a| self.nodes[a as usize].cell == cell)
                    .count() as u32;
                let id = self.nodes.len() as NodeId;
                let same = self.nearest_of(from, cell);
                self.nodes.push(Node {
                    cell,
                    parent: from,
                    children: Vec::new(),
                    rays: 0,
                    generation,
                    same,
                });
                self.cells = self.cells.max(cell as usize + 1);
                self.nodes[from as usize].children.push(id);
                id
            }
        };
        self.nodes[id as usize].rays += rays;
        id
    }

    /// Records one ray's whole path (its cells in order), from the root.
    pub fn record_path(&mut self, cells: &[u32]) {
        let mut tag = ROOT;
        for &c in cells {
            tag = self.enter(tag, c);
        }
    }

    /// The nearest of `n` and its ancestors in `cell` (`ROOT` when none).
    fn nearest_of(&self, n: NodeId, cell: u32) -> NodeId {
        self.ancestors(n)
            .find(|&a| self.nodes[a as usize].cell == cell)
            .unwrap_or(ROOT)
    }

    /// `n` and its ancestors up to, not including, the root.
    fn ancestors(&self, n: NodeId) -> impl Iterator<Item = NodeId> + '_ {
        let mut cur = n;
        std::iter::from_fn(move || {
            if cur == ROOT {
                return None;
            }
            let here = cur;
            cur = self.nodes[cur as usize].parent;
            Some(here)
        })
    }

    /// Nodes other than the root.
    pub fn len(&self) -> usize {
        self.nodes.len() - 1
    }

    /// True when only the root is there.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Cell, parent, ray count and generation of node `n` (not the root).
    pub fn node(&self, n: NodeId) -> (u32, NodeId, u64, u32) {
        let x = &self.nodes[n as usize];
        (x.cell, x.parent, x.rays, x.generation)
    }

    /// Children of `n`, in creation order.
    pub fn children(&self, n: NodeId) -> &[NodeId] {
        &self.nodes[n as usize].children
    }

    /// Every node as (its cells from the root down, rays, generation),
    /// sorted: the tree without its numbering, equal for trees with the
    /// same nodes built in any order (one process's and ranks' merged).
    pub fn signature(&self) -> Vec<(Vec<u32>, u64, u32)> {
        let mut v: Vec<_> = (1..self.nodes.len() as NodeId)
            .map(|n| {
                let mut path: Vec<u32> = self
                    .ancestors(n)
                    .map(|a| self.nodes[a as usize].cell)
                    .collect();
                path.reverse();
                let x = &self.nodes[n as usize];
                (path, x.rays, x.generation)
            })
            .collect();
        v.sort();
        v
    }

    /// `maxGen(i)` for every cell with nodes.
    pub fn max_generations(&self) -> BTreeMap<u32, u32> {
        let mut m = BTreeMap::new();
        for n in &self.nodes[1..] {
            let e = m.entry(n.cell).or_insert(0);
            *e = (*e).max(n.generation);
        }
        m
    }

    /// `Σ maxGen(i)`: the lower bound on fetches at a residency of one cell.
    pub fn fetch_bound(&self) -> u64 {
        self.max_generations().values().map(|&g| u64::from(g)).sum()
    }

    /// The tree projected onto the cells in `keep`, *keeping repeats*: the
    /// nodes of those cells, each hung from its nearest ancestor of a kept
    /// cell (or the root), with their ray counts and generations. A path
    /// `i k i` becomes `i i`: the second `i` still waits for a fetch after
    /// the first, so any schedule of the whole tree, restricted to the kept
    /// cells, schedules the projection — which makes the projection's
    /// optimum a lower bound on the kept cells' fetches.
    pub fn project(&self, keep: &[u32]) -> CellTree {
        let mut out = CellTree::new();
        // New id of each kept node; for others, of their nearest kept ancestor.
        let mut map = vec![ROOT; self.nodes.len()];
        for i in 1..self.nodes.len() {
            // Parents are created before their children.
            let x = &self.nodes[i];
            let up = map[x.parent as usize];
            if !keep.contains(&x.cell) {
                map[i] = up;
                continue;
            }
            let id = out.nodes.len() as NodeId;
            let same = out.nearest_of(up, x.cell);
            out.nodes.push(Node {
                cell: x.cell,
                parent: up,
                children: Vec::new(),
                rays: x.rays,
                generation: x.generation,
                same,
            });
            out.cells = out.cells.max(x.cell as usize + 1);
            out.nodes[up as usize].children.push(id);
            map[i] = id;
        }
        out
    }

    /// The nodes not in `done` (a bit per node, the root's included)
    /// whose parent is, by cell: what one fetch of that cell processes.
    pub(crate) fn ready_by_cell(&self, done: &[u64]) -> BTreeMap<u32, Vec<usize>> {
        let is = |i: usize| done[i / 64] >> (i % 64) & 1 == 1;
        let mut ready: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for i in 1..self.nodes.len() {
            if !is(i) && is(self.nodes[i].parent as usize) {
                ready.entry(self.nodes[i].cell).or_default().push(i);
            }
        }
        ready
    }

    /// The cells that still have nodes not in `done`, ascending.
    pub(crate) fn cells_left(&self, done: &[u64]) -> Vec<u32> {
        let is = |i: usize| done[i / 64] >> (i % 64) & 1 == 1;
        let mut left = vec![false; self.cells];
        for i in 1..self.nodes.len() {
            if !is(i) {
                left[self.nodes[i].cell as usize] = true;
            }
        }
        (0..self.cells as u32)
            .filter(|&c| left[c as usize])
            .collect()
    }

    /// A lower bound on the fetches the nodes not in `done` still need:
    /// over cells, the most not-yet-processed nodes of that cell on one
    /// path (as `Σ maxGen` for the whole tree). `done` is closed towards
    /// the root (a node is processed only after its parent), so a node's
    /// nodes of its own cell still to come above it are those of its
    /// nearest same-cell ancestor, if that one is still to come.
    pub(crate) fn remaining_bound(&self, done: &[u64]) -> u64 {
        let is = |i: usize| done[i / 64] >> (i % 64) & 1 == 1;
        let n = self.nodes.len();
        // Remaining generation per node, top-down (parents come first).
        let mut rgen = vec![0u32; n];
        let mut best = vec![0u32; self.cells];
        for i in 1..n {
            if is(i) {
                continue;
            }
            let x = &self.nodes[i];
            let up = x.same as usize;
            rgen[i] = if up != 0 && !is(up) { rgen[up] + 1 } else { 1 };
            let b = &mut best[x.cell as usize];
            *b = (*b).max(rgen[i]);
        }
        best.iter().map(|&g| u64::from(g)).sum()
    }

    /// Peels the tree into a schedule, back to front. While nodes remain:
    /// if some cell is *ready* — all its current nodes of generation
    /// `maxGen(i)` are leaves — a completion peel pushes the ready cell with
    /// the most leaves (then the lowest id) to the front and removes its
    /// leaves; otherwise a split peel does the same for the cell with the
    /// most leaves, then the most rays in them, then the lowest id.
    /// Worst case `O(n²)` in tree nodes.
    pub fn peel(&self) -> Peeling {
        let n = self.nodes.len();
        let mut alive = vec![true; n];
        let mut live_children: Vec<usize> = self.nodes.iter().map(|x| x.children.len()).collect();
        let mut remaining = n - 1;
        let mut schedule = Vec::new();
        let (mut completion_peels, mut split_peels) = (0, 0);
        while remaining > 0 {
            // Per cell: max generation, whether its max-generation nodes are
            // all leaves, leaf count and rays in leaves.
            let mut stat: BTreeMap<u32, (u32, bool, u32, u64)> = BTreeMap::new();
            for i in 1..n {
                if !alive[i] {
                    continue;
                }
                let x = &self.nodes[i];
                let leaf = live_children[i] == 0;
                let e = stat.entry(x.cell).or_insert((0, true, 0, 0));
                if x.generation > e.0 {
                    e.0 = x.generation;
                    e.1 = leaf;
                } else if x.generation == e.0 {
                    e.1 &= leaf;
                }
                if leaf {
                    e.2 += 1;
                    e.3 += x.rays;
                }
            }
            let ready = stat
                .iter()
                .filter(|(_, s)| s.1)
                .max_by(|a, b| a.1 .2.cmp(&b.1 .2).then(b.0.cmp(a.0)));
            let cell = match ready {
                Some((&c, _)) => {
                    completion_peels += 1;
                    c
                }
                None => {
                    // Live nodes always include a leaf, so this finds one.
                    let Some((&c, _)) = stat.iter().filter(|(_, s)| s.2 > 0).max_by(|a, b| {
                        a.1 .2
                            .cmp(&b.1 .2)
                            .then(a.1 .3.cmp(&b.1 .3))
                            .then(b.0.cmp(a.0))
                    }) else {
                        break;
                    };
                    split_peels += 1;
                    c
                }
            };
            schedule.push(cell);
            for i in 1..n {
                if alive[i] && live_children[i] == 0 && self.nodes[i].cell == cell {
                    alive[i] = false;
                    live_children[self.nodes[i].parent as usize] -= 1;
                    remaining -= 1;
                }
            }
        }
        schedule.reverse();
        Peeling {
            schedule,
            completion_peels,
            split_peels,
        }
    }
}

/// The fewest fetches any schedule needs for a tree's rays at a residency
/// of one cell, found by A* search — to show how far the bound and the
/// schedulers are from the true optimum, where the tree is small enough.
///
/// A state is the set of nodes whose rays have been processed (closed
/// towards the root). A step makes one cell resident and processes every
/// node of that cell whose parent is done (no child shares its parent's
/// cell, so nothing more of that cell becomes ready in the same
/// residency); each step is one fetch. The heuristic — over cells, the
/// largest number of not-yet-processed nodes of that cell on one path —
/// never overestimates, as with `Σ maxGen`.
pub fn optimal_fetches(tree: &CellTree, max_states: usize) -> Option<u64> {
    use std::cmp::Reverse;
    use std::collections::{BinaryHeap, HashMap};
    let n = tree.nodes.len();
    let words = n.div_ceil(64);
    let heuristic = |s: &[u64]| tree.remaining_bound(s);
    let mut start = vec![0u64; words];
    start[0] |= 1; // the root
    let mut seen: HashMap<Vec<u64>, u64> = HashMap::new();
    let mut open = BinaryHeap::new();
    open.push(Reverse((heuristic(&start), 0u64, start.clone())));
    seen.insert(start, 0);
    while let Some(Reverse((_, cost, state))) = open.pop() {
        if seen.get(&state).is_some_and(|&c| c < cost) {
            continue;
        }
        let ready = tree.ready_by_cell(&state);
        if ready.is_empty() {
            return Some(cost);
        }
        for nodes in ready.values() {
            let mut next = state.clone();
            for &i in nodes {
                next[i / 64] |= 1 << (i % 64);
            }
            let c = cost + 1;
            if seen.get(&next).is_none_or(|&old| c < old) {
                if seen.len() >= max_states {
                    return None;
                }
                seen.insert(next.clone(), c);
                open.push(Reverse((c + heuristic(&next), c, next)));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::{simulate, MaxWork, Peeled};
    use crate::test_paths::{random_paths, tree_of, xorshift};

    const A: u32 = 0;
    const B: u32 = 1;
    const C: u32 = 2;

    #[test]
    fn hand_built_paths_give_the_hand_computed_tree() {
        let mut t = CellTree::new();
        for p in [vec![A, B], vec![A, C], vec![A, B, A]] {
            t.record_path(&p);
        }
        // root → A(3 rays, gen 1) → B(2, gen 1) → A(1, gen 2); A → C(1, gen 1)
        assert_eq!(t.len(), 4);
        let a = t.children(ROOT)[0];
        assert_eq!(t.node(a), (A, ROOT, 3, 1));
        let kids: Vec<_> = t.children(a).iter().map(|&n| t.node(n)).collect();
        assert_eq!(kids, vec![(B, a, 2, 1), (C, a, 1, 1)]);
        let b = t.children(a)[0];
        assert_eq!(t.node(t.children(b)[0]), (A, b, 1, 2));
        assert_eq!(
            t.max_generations().into_iter().collect::<Vec<_>>(),
            vec![(A, 2), (B, 1), (C, 1)]
        );
        assert_eq!(t.fetch_bound(), 4);
        // Peeling by hand: A (completion, tie with C to the lower id), then
        // B, C, A — read front to back: A C B A.
        let p = t.peel();
        assert_eq!(p.schedule, vec![A, C, B, A]);
        assert_eq!((p.completion_peels, p.split_peels), (4, 0));
        let paths = [vec![A, B], vec![A, C], vec![A, B, A]];
        let s = simulate(&paths, 3, &mut Peeled::new(p.schedule));
        assert_eq!((s.fetches, s.leftover_picks), (4, 0));
        assert_eq!(optimal_fetches(&t, 1000), Some(4), "the bound is met here");
    }

    #[test]
    fn crossing_paths_need_a_split_peel() {
        // [A, B] and [B, A]: neither cell is ready, so a split peel (tie on
        // leaves and rays, to the lower id) takes A first: schedule A B A.
        let mut t = CellTree::new();
        t.record_path(&[A, B]);
        t.record_path(&[B, A]);
        assert_eq!(t.fetch_bound(), 2);
        let p = t.peel();
        assert_eq!(p.schedule, vec![A, B, A]);
        assert_eq!((p.completion_peels, p.split_peels), (2, 1));
        let paths = [vec![A, B], vec![B, A]];
        assert_eq!(simulate(&paths, 2, &mut Peeled::new(p.schedule)).fetches, 3);
        assert_eq!(
            optimal_fetches(&t, 1000),
            Some(3),
            "no schedule meets the bound of 2"
        );
        assert_eq!(simulate(&paths, 2, &mut MaxWork).fetches, 3);
    }

    fn is_subsequence(path: &[u32], schedule: &[u32]) -> bool {
        let mut it = schedule.iter();
        path.iter().all(|c| it.any(|s| s == c))
    }

    #[test]
    fn peeled_schedules_are_feasible_bounded_and_need_no_leftovers() {
        let mut rnd = xorshift(0x0123_4567_89ab_cdef);
        let mut solved = 0;
        for _ in 0..300 {
            let cells = 2 + rnd(5) as u32;
            let paths = random_paths(&mut rnd, cells, 30, 8);
            let t = tree_of(&paths);
            let bound = t.fetch_bound();
            let peel = t.peel();
            assert!(peel.schedule.len() as u64 >= bound);
            for p in &paths {
                assert!(
                    is_subsequence(p, &peel.schedule),
                    "path {p:?} not in schedule {:?}",
                    peel.schedule
                );
            }
            let sim = simulate(
                &paths,
                cells as usize,
                &mut Peeled::new(peel.schedule.clone()),
            );
            assert_eq!(
                sim.leftover_picks, 0,
                "followed on its own frame, the schedule needs no max-work"
            );
            assert!(
                sim.fetches >= bound,
                "fetches {} below the bound {bound}",
                sim.fetches
            );
            let mw = simulate(&paths, cells as usize, &mut MaxWork).fetches;
            assert!(mw >= bound);
            if let Some(opt) = optimal_fetches(&t, 5_000) {
                solved += 1;
                assert!(
                    bound <= opt && opt <= sim.fetches && opt <= mw,
                    "{bound} {opt} {} {mw}",
                    sim.fetches
                );
            }
        }
        assert!(solved >= 100, "only {solved} of 300 trees solved exactly");
    }
}
