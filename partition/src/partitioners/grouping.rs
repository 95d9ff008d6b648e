//! Brick-grouping DP (docs/algorithms.md §7), one tier, exact.
//!
//! A partition of the bricks into cells is feasible when every cell is
//! connected under face adjacency, holds at most `M` bricks (and at most
//! the node capacity), there are at most `N` cells, and contracting each
//! cell leaves the octant's precedence DAG acyclic. Its cost depends only
//! on the number of cells `p` and the largest cell (see [`CostModel::cost`]).
//!
//! Search: a feasible partition is exactly a chain of down-sets (ideals) of
//! the DAG, `∅ = I₀ ⊂ I₁ ⊂ … ⊂ I_p = all`, each step adding one connected
//! cell — any acyclic contraction has a topological order of its cells, and
//! the cells before any point of it form an ideal. So for every bound `m` on
//! the cell size, a DP over ideals records which cell counts can build each
//! ideal (a bit set), and the best `(p, m)` wins. Unlike the original's
//! stage-by-stage scheme, a cell is any connected set, so cells that join
//! bricks reached from different sides are found.
//!
//! Complexity: `O(m_max · I · S)` for `I` ideals and `S` connected sets of
//! at most `m_max` bricks (enumerated once, each exactly once, by ESU).

use super::{BrickGraph, CostModel};
use crate::{Error, Result};
use std::collections::HashMap;

/// For each (ideal, cell count): the ideal before the last cell, and that cell.
type Parents = HashMap<(u64, usize), (u64, u64)>;

/// Parameters of brick grouping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupingParams {
    /// Render nodes `N` (most cells, one tier).
    pub nodes: usize,
    /// Most bricks per cell `M`.
    pub max_per_cell: usize,
    pub cost: CostModel,
}

/// An optimal grouping.
#[derive(Clone, Debug, PartialEq)]
pub struct Grouping {
    /// Cells as brick masks, in front-to-back order for the octant.
    pub cells: Vec<u64>,
    pub cost: f64,
    pub largest: usize,
}

/// Every connected set of at most `limit` bricks, each once (ESU).
pub(crate) fn connected_sets(g: &BrickGraph, limit: usize) -> Vec<u64> {
    fn extend(
        g: &BrickGraph,
        sub: u64,
        nbr: u64,
        ext: u64,
        v: usize,
        limit: usize,
        out: &mut Vec<u64>,
    ) {
        out.push(sub);
        if sub.count_ones() as usize == limit {
            return;
        }
        let above = if v + 1 >= 64 {
            0
        } else {
            !((1u64 << (v + 1)) - 1)
        };
        let mut rest = ext;
        while rest != 0 {
            let w = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            let exclusive = g.adj[w] & !sub & !nbr & above;
            extend(
                g,
                sub | 1 << w,
                nbr | g.adj[w],
                rest | exclusive,
                v,
                limit,
                out,
            );
        }
    }
    let mut out = Vec::new();
    if limit == 0 {
        return out;
    }
    for v in 0..g.len() {
        let above = if v + 1 >= 64 {
            0
        } else {
            !((1u64 << (v + 1)) - 1)
        };
        extend(g, 1 << v, g.adj[v], g.adj[v] & above, v, limit, &mut out);
    }
    out
}

/// Checks a grouping instance of `bricks` bricks and returns the largest
/// cell size allowed (by `max_per_cell`, the node capacity and the count).
pub(crate) fn cell_bound(
    bricks: usize,
    nodes: usize,
    max_per_cell: usize,
    capacity: usize,
) -> Result<usize> {
    if bricks == 0 {
        return Err(Error::Invalid(
            "brick grouping: the volume has no non-empty brick".into(),
        ));
    }
    if nodes == 0 {
        return Err(Error::Invalid(
            "brick grouping: at least one render node is needed".into(),
        ));
    }
    let m = max_per_cell.min(capacity).min(bricks);
    if m == 0 {
        return Err(Error::Invalid(format!(
            "brick grouping: a node capacity of {capacity} bricks (and at most {max_per_cell} per cell) holds nothing"
        )));
    }
    Ok(m)
}

/// The optimal grouping of `g`'s bricks (see the module notes).
pub fn group_bricks(g: &BrickGraph, p: &GroupingParams) -> Result<Grouping> {
    let b = g.len();
    let m_max = cell_bound(b, p.nodes, p.max_per_cell, p.cost.capacity)?;
    // Cell counts 0..=n as bits of a u64; never more cells than bricks.
    let n = p.nodes.min(b).min(63);
    let keep = if n == 63 {
        u64::MAX
    } else {
        (1u64 << (n + 1)) - 1
    };
    let sets = connected_sets(g, m_max);
    let all = g.all();
    let mut best: Option<(f64, usize, usize)> = None; // cost, m, p
    if p.cost.unit == super::LoadUnit::Work {
        return group_by_work(g, p, &sets, keep, n);
    }
    for m in 1..=m_max {
        let reach = dp(g, &sets, |s| s.count_ones() as usize <= m, keep, None);
        let Some(&counts) = reach.get(&all) else {
            continue;
        };
        for cells in 1..=n {
            if counts >> cells & 1 == 1 {
                let c = p.cost.cost(b, cells, m);
                if best.is_none_or(|(bc, _, _)| c < bc - 1e-15) {
                    best = Some((c, m, cells));
                }
            }
        }
    }
    let Some((searched, m, cells)) = best else {
        return Err(Error::Invalid(format!(
            "brick grouping: {b} bricks do not fit {} nodes with at most {m_max} bricks per cell (capacity {})",
            p.nodes, p.cost.capacity
        )));
    };
    let out = walk_back(g, &sets, |s| s.count_ones() as usize <= m, keep, cells)?;
    let largest = out
        .iter()
        .map(|c| c.count_ones() as usize)
        .max()
        .unwrap_or(0);
    debug_assert!((p.cost.cost(b, cells, largest) - searched).abs() < 1e-12 || largest < m);
    Ok(Grouping {
        cells: out,
        cost: p.cost.cost(b, cells, largest),
        largest,
    })
}

/// The cells of one way to build every brick with `cells` cells that `fits`.
fn walk_back(
    g: &BrickGraph,
    sets: &[u64],
    fits: impl Fn(u64) -> bool,
    keep: u64,
    cells: usize,
) -> Result<Vec<u64>> {
    let mut parents = HashMap::new();
    dp(g, sets, fits, keep, Some(&mut parents));
    let mut out = Vec::with_capacity(cells);
    let (mut ideal, mut k) = (g.all(), cells);
    while k > 0 {
        let &(prev, cell) = parents
            .get(&(ideal, k))
            .ok_or_else(|| Error::Invalid("brick grouping: lost its way back (a bug)".into()))?;
        out.push(cell);
        ideal = prev;
        k -= 1;
    }
    out.reverse();
    Ok(out)
}

/// Work of a cell: the sum of its bricks' work.
fn cell_work(work: &[u64], cell: u64) -> u64 {
    (0..work.len())
        .filter(|&i| cell >> i & 1 == 1)
        .map(|i| work[i])
        .sum()
}

/// Loads in calibrated work (docs/algorithms.md §13): the cost of `k` cells is
/// `X·(k − 1) + R·β` for the largest cell work `β` (a cell is one image:
/// no local term). Feasibility with `k` cells is monotone in `β`, so per
/// `k` a binary search over the distinct works of connected sets finds the
/// smallest `β`; the best `k` wins.
fn group_by_work(
    g: &BrickGraph,
    p: &GroupingParams,
    sets: &[u64],
    keep: u64,
    n: usize,
) -> Result<Grouping> {
    let work = g.work.as_slice();
    let cap = p.cost.capacity as u64;
    let sets: Vec<u64> = sets
        .iter()
        .copied()
        .filter(|&s| cell_work(work, s) <= cap)
        .collect();
    let mut betas: Vec<u64> = sets.iter().map(|&s| cell_work(work, s)).collect();
    betas.sort_unstable();
    betas.dedup();
    let reaches = |beta: u64, k: usize| {
        dp(g, &sets, |s| cell_work(work, s) <= beta, keep, None)
            .get(&g.all())
            .is_some_and(|c| c >> k & 1 == 1)
    };
    let mut best: Option<(f64, u64, usize)> = None;
    for k in 1..=n {
        if betas.is_empty() || !reaches(betas[betas.len() - 1], k) {
            continue;
        }
        let (mut lo, mut hi) = (0usize, betas.len() - 1);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if reaches(betas[mid], k) {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        let beta = betas[lo];
        let c = p.cost.network * (k as f64 - 1.0) + p.cost.render * beta as f64;
        if best.is_none_or(|(bc, _, _)| c < bc - 1e-15) {
            best = Some((c, beta, k));
        }
    }
    let Some((cost, beta, cells)) = best else {
        return Err(Error::Invalid(format!(
            "brick grouping: {} bricks do not fit {} nodes within a capacity of {} units of work",
            g.len(),
            p.nodes,
            p.cost.capacity
        )));
    };
    let out = walk_back(g, &sets, |s| cell_work(work, s) <= beta, keep, cells)?;
    let largest = out.iter().map(|&c| cell_work(work, c)).max().unwrap_or(0) as usize;
    Ok(Grouping {
        cells: out,
        cost,
        largest,
    })
}

/// Cell counts (bit sets, within `keep`) that build each reachable ideal
/// with cells that `fits`; optionally one parent per (ideal, count).
fn dp(
    g: &BrickGraph,
    sets: &[u64],
    fits: impl Fn(u64) -> bool,
    keep: u64,
    mut parents: Option<&mut Parents>,
) -> HashMap<u64, u64> {
    let mut reach: HashMap<u64, u64> = HashMap::new();
    reach.insert(0, 1);
    // Ideals in order of size: every transition adds at least one brick.
    let mut levels: Vec<Vec<u64>> = vec![Vec::new(); g.len() + 1];
    levels[0].push(0);
    for level in 0..g.len() {
        let ideals = std::mem::take(&mut levels[level]);
        for ideal in ideals {
            let counts = reach[&ideal];
            for &s in sets {
                if s & ideal != 0 || !fits(s) || !g.is_ideal(ideal | s) {
                    continue;
                }
                let next = ideal | s;
                let add = (counts << 1) & keep;
                if add == 0 {
                    continue;
                }
                let entry = reach.entry(next).or_insert_with(|| {
                    levels[next.count_ones() as usize].push(next);
                    0
                });
                let new = add & !*entry;
                *entry |= add;
                if let Some(par) = parents.as_deref_mut() {
                    let mut bits = new;
                    while bits != 0 {
                        let k = bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        par.insert((next, k), (ideal, s));
                    }
                }
            }
        }
    }
    reach
}
