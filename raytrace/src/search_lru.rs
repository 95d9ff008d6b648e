//! Schedules searched at the tracer's residency: with `K > 1` cells kept
//! (least recently used out first, as both tracers keep them), processing a
//! resident cell costs no fetch, so a schedule's cost is the LRU fetches
//! of its picks, not its length. The search state is the tree's processed
//! nodes *and* the LRU list of resident cells; a step processes every ready
//! node of one cell and costs 1 when that cell was not resident, else 0.
//!
//! The heuristic is admissible at `K`: every cell with nodes still to
//! process that is not resident needs at least one more fetch; at `K = 1`
//! the stronger `Σ maxGen` of what is left (less one when the resident
//! cell has nodes ready, whose visit is free) holds too. It is also consistent
//! (a free step keeps it, a fetch lowers it by at most one), so the A*
//! search ([`optimal_schedule`]) is exact; [`beam_schedule`] ranks the
//! same way under a width for trees too large for it.

use crate::celltree::CellTree;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, HashSet};

/// Processed nodes (a bit per node, the root's first) and the resident
/// cells, least recently used first.
type State = (Vec<u64>, Vec<u32>);

fn start(tree: &CellTree) -> State {
    let mut d = vec![0u64; (tree.len() + 1).div_ceil(64)];
    d[0] |= 1;
    (d, Vec::new())
}

/// `state` after processing `nodes` of `cell`, and the step's fetches.
fn step(state: &State, cell: u32, nodes: &[usize], capacity: usize) -> (State, u64) {
    let (mut done, mut lru) = state.clone();
    for &i in nodes {
        done[i / 64] |= 1 << (i % 64);
    }
    let cost = match lru.iter().position(|&c| c == cell) {
        Some(i) => {
            lru.remove(i);
            0
        }
        None => {
            if lru.len() == capacity.max(1) {
                lru.remove(0);
            }
            1
        }
    };
    lru.push(cell);
    ((done, lru), cost)
}

/// A lower bound on the fetches `state` still needs at `capacity`.
fn bound(tree: &CellTree, state: &State, capacity: usize) -> u64 {
    let (done, lru) = state;
    let ready_or_later = tree.cells_left(done);
    let missing = ready_or_later.iter().filter(|c| !lru.contains(c)).count() as u64;
    if capacity <= 1 {
        // Each cell's generations left need a visit each, a fetch each but
        // the resident cell's next, when it can be processed right now
        // (otherwise another cell comes first and evicts it).
        let ready = tree.ready_by_cell(done);
        let free = lru.iter().any(|c| ready.contains_key(c));
        let gens = tree.remaining_bound(done).saturating_sub(u64::from(free));
        return gens.max(missing);
    }
    missing
}

/// The schedule with the fewest fetches at `capacity` for all of `tree`'s
/// nodes, and those fetches, by A* over at most `max_states` states
/// (`None` beyond: use [`beam_schedule`]).
pub fn optimal_schedule(
    tree: &CellTree,
    capacity: usize,
    max_states: usize,
) -> Option<(u64, Vec<u32>)> {
    let s0 = start(tree);
    let mut best: HashMap<State, u64> = HashMap::new();
    let mut came: HashMap<State, (State, u32)> = HashMap::new();
    let mut open = BinaryHeap::new();
    open.push(Reverse((bound(tree, &s0, capacity), 0u64, s0.clone())));
    best.insert(s0, 0);
    while let Some(Reverse((_, cost, state))) = open.pop() {
        if best.get(&state).is_some_and(|&c| c < cost) {
            continue;
        }
        let ready = tree.ready_by_cell(&state.0);
        if ready.is_empty() {
            let mut schedule = Vec::new();
            let mut at = state;
            while let Some((prev, cell)) = came.get(&at) {
                schedule.push(*cell);
                at = prev.clone();
            }
            schedule.reverse();
            return Some((cost, schedule));
        }
        for (&cell, nodes) in &ready {
            let (next, c) = step(&state, cell, nodes, capacity);
            let g = cost + c;
            if best.get(&next).is_none_or(|&old| g < old) {
                if best.len() >= max_states {
                    return None;
                }
                best.insert(next.clone(), g);
                came.insert(next.clone(), (state.clone(), cell));
                open.push(Reverse((g + bound(tree, &next, capacity), g, next)));
            }
        }
    }
    None
}

/// A schedule for all of `tree`'s nodes at `capacity` by beam search of
/// `width`: every state of the beam is advanced by each cell with ready
/// nodes; the `width` new states with the lowest fetches-so-far plus bound
/// (then the most rays processed, then the earliest found) make the next
/// beam; the cheapest finished state's schedule is returned.
pub fn beam_schedule(tree: &CellTree, width: usize, capacity: usize) -> Vec<u32> {
    let mut beam: Vec<(State, Vec<u32>, u64, u64)> = vec![(start(tree), Vec::new(), 0, 0)];
    let mut finished: Option<(u64, Vec<u32>)> = None;
    while !beam.is_empty() {
        let mut next: Vec<(u64, u64, State, Vec<u32>, u64)> = Vec::new();
        let mut seen: HashSet<State> = HashSet::new();
        for (state, schedule, cost, rays) in &beam {
            let ready = tree.ready_by_cell(&state.0);
            if ready.is_empty() {
                if finished.as_ref().is_none_or(|(c, _)| cost < c) {
                    finished = Some((*cost, schedule.clone()));
                }
                continue;
            }
            for (&cell, nodes) in &ready {
                let (s, c) = step(state, cell, nodes, capacity);
                if !seen.insert(s.clone()) {
                    continue;
                }
                let r = rays + nodes.iter().map(|&i| tree.node(i as u32).2).sum::<u64>();
                let mut sc = schedule.clone();
                sc.push(cell);
                let g = cost + c;
                next.push((g + bound(tree, &s, capacity), r, s, sc, g));
            }
        }
        // Stable: equal ranks keep the order they were found in.
        next.sort_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)));
        next.truncate(width.max(1));
        // A finished schedule no open state can beat ends the search.
        if let Some((c, _)) = &finished {
            next.retain(|x| x.0 < *c);
        }
        beam = next
            .into_iter()
            .map(|(_, r, s, sc, g)| (s, sc, g, r))
            .collect();
    }
    finished.map(|(_, s)| s).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::residency::lru_fetches;
    use crate::search::replay;
    use crate::test_paths::{random_paths, tree_of, xorshift};

    /// The fewest LRU fetches at `k` of any pick order, by enumerating
    /// every order the rays themselves allow (a pick is a cell with rays
    /// queued; its rays move on): the oracle, sharing no code with the
    /// search.
    fn exhaustive(paths: &[Vec<u32>], cells: u32, k: usize) -> u64 {
        fn go(
            paths: &[Vec<u32>],
            pos: &mut Vec<usize>,
            cells: u32,
            picks: &mut Vec<u32>,
            k: usize,
            best: &mut u64,
        ) {
            let mut any = false;
            for c in 0..cells {
                let here: Vec<usize> = (0..paths.len())
                    .filter(|&r| paths[r].get(pos[r]) == Some(&c))
                    .collect();
                if here.is_empty() {
                    continue;
                }
                any = true;
                for &r in &here {
                    pos[r] += 1;
                }
                picks.push(c);
                if lru_fetches(picks, k) < *best {
                    go(paths, pos, cells, picks, k, best);
                }
                picks.pop();
                for &r in &here {
                    pos[r] -= 1;
                }
            }
            if !any {
                *best = (*best).min(lru_fetches(picks, k));
            }
        }
        let mut best = u64::MAX;
        go(
            paths,
            &mut vec![0; paths.len()],
            cells,
            &mut Vec::new(),
            k,
            &mut best,
        );
        best
    }

    #[test]
    fn the_search_at_k_is_optimal_on_small_trees_and_its_schedule_replays_to_its_cost() {
        let mut rnd = xorshift(0x2545_f491_4f6c_dd1d);
        let mut checked = 0;
        for _ in 0..400 {
            let cells = 2 + rnd(4) as u32;
            let paths = random_paths(&mut rnd, cells, 5, 5);
            let t = tree_of(&paths);
            if t.len() > 10 {
                continue;
            }
            for k in [1usize, 2, 3] {
                let want = exhaustive(&paths, cells, k);
                let (cost, schedule) = optimal_schedule(&t, k, 1 << 20).expect("small");
                assert_eq!(cost, want, "K = {k}: {paths:?}");
                assert_eq!(replay(&t, &schedule).fetches(k), cost, "K = {k}: replayed");
                let beam = beam_schedule(&t, 64, k);
                assert!(replay(&t, &beam).fetches(k) >= want);
            }
            checked += 1;
        }
        assert!(checked > 100, "{checked} small trees");
    }
}
