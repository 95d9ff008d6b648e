//! Lower bounds on a frame's fetches beyond `Σ maxGen` (docs/algorithms.md §14,
//! "fetch bounds and schedules"), so the schedulers can be judged by the
//! share of the possible saving they capture, not only against a bound
//! that may be far below any schedule.
//!
//! **Pairwise bound** at a residency of one cell. For cells `i ≠ j`, the
//! tree projected onto `{i, j}` keeping repeats ([`CellTree::project`]) is
//! solved exactly; `w_ij = opt(T|ij) − maxGen_i − maxGen_j ≥ 0` is how many
//! fetches of `i` and `j` together any schedule needs beyond their own
//! bounds. With `e_c = fetches(c) − maxGen_c ≥ 0`, every schedule has
//! `e_i + e_j ≥ w_ij`; the least `Σ e_c` under those constraints is, by LP
//! duality, the maximum *fractional* matching over `w` — half the maximum
//! assignment on the doubled (bipartite) graph, solved by Kuhn–Munkres.
//! So `Σ maxGen + ⌈matching⌉` is a lower bound, at least as strong as
//! `Σ maxGen` and as any integral matching. It does not hold for
//! residencies above one cell.
//!
//! Each projection is solved by [`optimum_by_dominance`] (few states where
//! only two cells interleave). A pair whose projection is too large to
//! solve exactly within the state budget counts `w_ij = 0` — the bound stays a bound, only weaker —
//! and the figures say how many pairs that was.

use crate::celltree::CellTree;
use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;
use serde::Serialize;

/// The pairwise bound of one tree, and how it was obtained.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PairwiseBound {
    /// `Σ maxGen + ⌈fractional matching⌉`.
    pub fetches: u64,
    /// `Σ maxGen` (the bound it strengthens).
    pub max_gen: u64,
    /// Pairs of cells with nodes, and how many were solved exactly.
    pub pairs: usize,
    pub pairs_solved: usize,
}

/// The pairwise bound of `tree`; each pair's projection is searched with
/// at most `max_states` states.
pub fn pairwise_bound(tree: &CellTree, max_states: usize) -> PairwiseBound {
    let gens = tree.max_generations();
    let cells: Vec<u32> = gens.keys().copied().collect();
    let max_gen: u64 = gens.values().map(|&g| u64::from(g)).sum();
    let n = cells.len();
    let mut w = vec![vec![0i64; n]; n];
    let (mut pairs, mut solved) = (0, 0);
    for a in 0..n {
        for b in a + 1..n {
            pairs += 1;
            let (i, j) = (cells[a], cells[b]);
            let Some(opt) = optimum_by_dominance(&tree.project(&[i, j]), max_states) else {
                continue;
            };
            solved += 1;
            let own = u64::from(gens[&i] + gens[&j]);
            let extra = opt.saturating_sub(own) as i64;
            w[a][b] = extra;
            w[b][a] = extra;
        }
    }
    let doubled = if n < 2 {
        0
    } else {
        let m = Matrix::from_rows(w).expect("square weights");
        kuhn_munkres(&m).0
    };
    // The assignment counts each matched pair from both sides.
    let matching = (doubled as u64).div_ceil(2);
    PairwiseBound {
        fetches: max_gen + matching,
        max_gen,
        pairs,
        pairs_solved: solved,
    }
}

/// The fewest fetches any schedule needs for `tree` at a residency of one
/// cell, by breadth-first search over schedules where a state (the set of
/// nodes done) is dropped when another state of the same length holds all
/// its nodes: a step processes every ready node of its cell, so more done
/// never finishes later. Exact, and fast where few cells interleave — as
/// in a two-cell projection, whose frontier stays small. `None` past
/// `max_states` states in one frontier.
pub fn optimum_by_dominance(tree: &CellTree, max_states: usize) -> Option<u64> {
    let n = tree.len() + 1;
    let words = n.div_ceil(64);
    let done = |s: &[u64], i: usize| s[i / 64] >> (i % 64) & 1 == 1;
    let mut cells: Vec<u32> = (1..n).map(|i| tree.node(i as u32).0).collect();
    cells.sort_unstable();
    cells.dedup();
    let mut start = vec![0u64; words];
    start[0] |= 1; // the root
    let full = |s: &[u64]| (0..n).all(|i| done(s, i));
    let mut frontier = vec![start];
    for depth in 0.. {
        if frontier.iter().any(|s| full(s)) {
            return Some(depth);
        }
        let mut next: Vec<Vec<u64>> = Vec::new();
        for s in &frontier {
            for &c in &cells {
                let mut t = s.clone();
                let mut moved = false;
                for i in 1..n {
                    let (cell, parent, _, _) = tree.node(i as u32);
                    if cell == c && !done(s, i) && done(s, parent as usize) {
                        t[i / 64] |= 1 << (i % 64);
                        moved = true;
                    }
                }
                if moved {
                    next.push(t);
                }
            }
        }
        next.sort();
        next.dedup();
        let subset = |a: &[u64], b: &[u64]| a.iter().zip(b).all(|(x, y)| x & !y == 0);
        let kept: Vec<Vec<u64>> = next
            .iter()
            .filter(|a| !next.iter().any(|b| b != *a && subset(a, b)))
            .cloned()
            .collect();
        if kept.is_empty() || kept.len() > max_states {
            return None;
        }
        frontier = kept;
    }
    None
}

/// The *headroom captured* by a scheduler (docs/algorithms.md §14):
/// `(max-work − scheduler) / (max-work − best lower bound)`; `None` when
/// max-work already meets the bound (no headroom to capture).
pub fn headroom_captured(max_work: f64, scheduler: f64, bound: f64) -> Option<f64> {
    let room = max_work - bound;
    (room > 0.0).then(|| (max_work - scheduler) / room)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::celltree::optimal_fetches;
    use crate::schedule::{simulate, MaxWork, Peeled};
    use crate::test_paths::{random_paths, tree_of, xorshift};

    #[test]
    fn crossing_paths_need_more_than_sum_max_gen() {
        // [A, B] and [B, A]: Σ maxGen = 2, but any schedule needs 3.
        let mut t = CellTree::new();
        t.record_path(&[0, 1]);
        t.record_path(&[1, 0]);
        let b = pairwise_bound(&t, 1000);
        assert_eq!((b.max_gen, b.fetches), (2, 3));
        assert_eq!((b.pairs, b.pairs_solved), (1, 1));
    }

    #[test]
    fn a_triangle_of_crossings_counts_half_of_each_pair() {
        // Each pair of {A, B, C} crosses once (w = 1 for every pair): no
        // integral matching takes more than one pair, the fractional one
        // takes ½ of each (3/2, rounded up to 2): Σ maxGen 3 + 2 = 5.
        let mut t = CellTree::new();
        for p in [[0, 1], [1, 0], [1, 2], [2, 1], [0, 2], [2, 0]] {
            t.record_path(&p);
        }
        let b = pairwise_bound(&t, 10_000);
        assert_eq!(b.max_gen, 3);
        assert_eq!(b.fetches, 5);
        let opt = optimal_fetches(&t, 100_000).expect("small");
        assert!(opt >= b.fetches, "optimum {opt} below the bound");
    }

    /// The fewest fetches over every schedule of length ≤ `limit` (no cell
    /// twice in a row), each run through the path simulation — shares no
    /// code with the A* search or the bounds.
    fn brute_force(paths: &[Vec<u32>], cells: u32, limit: usize) -> Option<u64> {
        fn go(paths: &[Vec<u32>], cells: u32, seq: &mut Vec<u32>, len: usize) -> bool {
            if seq.len() == len {
                let s = simulate(paths, cells as usize, &mut Peeled::new(seq.clone()));
                return s.leftover_picks == 0;
            }
            for c in 0..cells {
                if seq.last() == Some(&c) {
                    continue;
                }
                seq.push(c);
                let done = go(paths, cells, seq, len);
                seq.pop();
                if done {
                    return true;
                }
            }
            false
        }
        (1..=limit)
            .find(|&len| go(paths, cells, &mut Vec::new(), len))
            .map(|l| l as u64)
    }

    #[test]
    fn the_bounds_are_ordered_and_a_star_is_the_brute_force_optimum() {
        let mut rnd = xorshift(0x2545_f491_4f6c_dd1d);
        let (mut brute, mut stronger) = (0, 0);
        for round in 0..400 {
            let tiny = round % 2 == 0;
            let cells = if tiny {
                2 + rnd(2) as u32
            } else {
                2 + rnd(5) as u32
            };
            let paths = random_paths(&mut rnd, cells, 12, if tiny { 4 } else { 7 });
            let t = tree_of(&paths);
            let b = pairwise_bound(&t, 100_000);
            let peel = simulate(&paths, cells as usize, &mut Peeled::new(t.peel().schedule));
            let mw = simulate(&paths, cells as usize, &mut MaxWork).fetches;
            assert!(b.max_gen <= b.fetches, "{b:?}");
            assert!(
                b.fetches <= peel.fetches && b.fetches <= mw,
                "{b:?} {peel:?} {mw}"
            );
            stronger += usize::from(b.fetches > b.max_gen);
            let Some(opt) = optimal_fetches(&t, 100_000) else {
                continue;
            };
            if let Some(d) = optimum_by_dominance(&t, 2_000) {
                assert_eq!(d, opt, "dominance search vs A* on {paths:?}");
            }
            assert!(
                b.fetches <= opt && opt <= peel.fetches,
                "{b:?} {opt} {peel:?} {paths:?}"
            );
            if tiny {
                assert_eq!(
                    brute_force(&paths, cells, opt as usize),
                    Some(opt),
                    "{paths:?}"
                );
                brute += 1;
            }
        }
        assert!(
            brute >= 150,
            "only {brute} tiny trees checked by brute force"
        );
        assert!(
            stronger >= 40,
            "the pairwise bound was stronger only {stronger} times"
        );
    }

    #[test]
    fn headroom_is_the_share_of_the_possible_saving() {
        assert_eq!(headroom_captured(10.0, 7.0, 4.0), Some(0.5));
        assert_eq!(headroom_captured(4.0, 4.0, 4.0), None);
    }
}
