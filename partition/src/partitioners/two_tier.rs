//! Brick grouping with a two-tier network (docs/algorithms.md §7): the first
//! `N − 1` inter-node images cost `X1` each, any beyond `X2`. Cells may then
//! outnumber nodes; a node's load is the sum of its cells' bricks, the
//! cell-to-node assignment is part of the optimum, and the render term is
//! the largest node load.
//!
//! The cost now depends on the multiset of cell sizes, so the DP over ideals
//! (as in one tier) carries every reachable multiset; for each multiset at
//! the full set, the best assignment is an exact makespan search. Exact, and
//! exponential in more ways than one tier: meant for small brick counts.

use super::grouping::{cell_bound, connected_sets};
use super::{BrickGraph, Composite};
use crate::{Error, Result};
use std::collections::{HashMap, HashSet};

/// Parameters of two-tier grouping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwoTierParams {
    pub nodes: usize,
    pub max_per_cell: usize,
    pub render: f64,
    pub composite: f64,
    /// Cost of each of the first `N − 1` inter-node images.
    pub x1: f64,
    /// Cost of each image beyond those.
    pub x2: f64,
    pub combine: Composite,
    /// Most bricks a node can hold (the sum of its cells).
    pub capacity: usize,
}

impl TwoTierParams {
    /// Cost of `p` cells of `sizes` on nodes with largest load `load`.
    pub fn cost(&self, bricks: usize, sizes: &[u8], load: usize) -> f64 {
        let p = sizes.len();
        let n = self.nodes;
        let net = self.x1 * (p.min(n) as f64 - 1.0).max(0.0) + self.x2 * p.saturating_sub(n) as f64;
        let local = match self.combine {
            Composite::Sum => self.composite * (bricks - p) as f64,
            Composite::Max => self.composite * (f64::from(*sizes.iter().max().unwrap_or(&1)) - 1.0),
        };
        net + self.render * load as f64 + local
    }
}

/// An optimal two-tier grouping.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoTierGrouping {
    /// Cells as brick masks, front to back.
    pub cells: Vec<u64>,
    /// Render node of each cell.
    pub node_of: Vec<usize>,
    pub cost: f64,
}

/// Best assignment of items `sizes` to `nodes` bins: (largest load, bin of
/// each item), loads within `capacity`; `None` when impossible.
pub(crate) fn makespan(sizes: &[u8], nodes: usize, capacity: usize) -> Option<(usize, Vec<usize>)> {
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(sizes[i]));
    let mut loads = vec![0usize; nodes.max(1)];
    let mut bin = vec![0usize; sizes.len()];
    let mut best: Option<(usize, Vec<usize>)> = None;
    fn rec(
        k: usize,
        order: &[usize],
        sizes: &[u8],
        loads: &mut [usize],
        bin: &mut [usize],
        cap: usize,
        best: &mut Option<(usize, Vec<usize>)>,
    ) {
        let cur = loads.iter().copied().max().unwrap_or(0);
        if best.as_ref().is_some_and(|b| cur >= b.0) {
            return;
        }
        if k == order.len() {
            *best = Some((cur, bin.to_vec()));
            return;
        }
        let item = order[k];
        let mut tried = HashSet::new();
        for b in 0..loads.len() {
            // Bins with equal loads are interchangeable: try one of each.
            if !tried.insert(loads[b]) || loads[b] + sizes[item] as usize > cap {
                continue;
            }
            loads[b] += sizes[item] as usize;
            bin[item] = b;
            rec(k + 1, order, sizes, loads, bin, cap, best);
            loads[b] -= sizes[item] as usize;
        }
    }
    rec(0, &order, sizes, &mut loads, &mut bin, capacity, &mut best);
    best
}

/// The optimal two-tier grouping of `g`'s bricks.
pub fn group_bricks_two_tier(g: &BrickGraph, p: &TwoTierParams) -> Result<TwoTierGrouping> {
    let b = g.len();
    let m = cell_bound(b, p.nodes, p.max_per_cell, p.capacity)?;
    let sets = connected_sets(g, m);
    type Key = (u64, Vec<u8>);
    let mut reach: HashMap<u64, HashSet<Vec<u8>>> = HashMap::new();
    let mut parent: HashMap<Key, (u64, u64)> = HashMap::new();
    reach.insert(0, HashSet::from([Vec::new()]));
    let mut levels: Vec<Vec<u64>> = vec![Vec::new(); b + 1];
    levels[0].push(0);
    for level in 0..b {
        for ideal in std::mem::take(&mut levels[level]) {
            let multisets: Vec<Vec<u8>> = reach[&ideal].iter().cloned().collect();
            for &s in &sets {
                if s & ideal != 0 || !g.is_ideal(ideal | s) {
                    continue;
                }
                let next = ideal | s;
                let size = s.count_ones() as u8;
                for ms in &multisets {
                    let mut grown = ms.clone();
                    let at = grown.partition_point(|&x| x < size);
                    grown.insert(at, size);
                    let entry = reach.entry(next).or_insert_with(|| {
                        levels[next.count_ones() as usize].push(next);
                        HashSet::new()
                    });
                    if entry.insert(grown.clone()) {
                        parent.insert((next, grown), (ideal, s));
                    }
                }
            }
        }
    }
    let all = g.all();
    let mut best: Option<(f64, Vec<u8>, Vec<usize>)> = None;
    for ms in reach.get(&all).into_iter().flatten() {
        let Some((load, _)) = makespan(ms, p.nodes, p.capacity) else {
            continue;
        };
        let c = p.cost(b, ms, load);
        if best.as_ref().is_none_or(|x| c < x.0 - 1e-15) {
            best = Some((c, ms.clone(), Vec::new()));
        }
    }
    let (cost, ms, _) = best.ok_or_else(|| {
        Error::Invalid(format!(
            "brick grouping: {b} bricks do not fit {} nodes of capacity {}",
            p.nodes, p.capacity
        ))
    })?;
    // Walk back to the cells, then assign them.
    let mut cells = Vec::new();
    let (mut ideal, mut key) = (all, ms);
    while ideal != 0 {
        let &(prev, cell) = parent
            .get(&(ideal, key.clone()))
            .ok_or_else(|| Error::Invalid("two-tier grouping lost its way back (a bug)".into()))?;
        cells.push(cell);
        let size = cell.count_ones() as u8;
        let at = key
            .iter()
            .position(|&x| x == size)
            .ok_or_else(|| Error::Invalid("two-tier grouping: bad multiset (a bug)".into()))?;
        key.remove(at);
        ideal = prev;
    }
    cells.reverse();
    let sizes: Vec<u8> = cells.iter().map(|c| c.count_ones() as u8).collect();
    let (_, node_of) = makespan(&sizes, p.nodes, p.capacity)
        .ok_or_else(|| Error::Invalid("two-tier grouping: assignment vanished (a bug)".into()))?;
    Ok(TwoTierGrouping {
        cells,
        node_of,
        cost,
    })
}
