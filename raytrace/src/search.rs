//! Next-frame schedules searched on a cell-tree (docs/algorithms.md §14, beyond
//! the original): peeling is one heuristic order of the tree's nodes, and
//! on some trees max-work beats it. A beam search over the tree's states —
//! which nodes are processed, one fetch per step, ranked by the A*
//! heuristic's lower bound on what is left — often finds shorter
//! schedules; [`plan`] keeps whichever of the peeled and the searched
//! schedule costs fewer fetches *on the tree itself* (replayed as
//! [`crate::schedule::Peeled`] replays a schedule, at the tracer's
//! residency), so it is never worse than peeling on the frame it came
//! from. The search itself counts fetches at a residency of one cell.

use crate::celltree::{CellTree, Peeling};
use crate::residency::lru_fetches;
use std::collections::HashSet;

/// Widest beam [`beam_width`] gives, and the node-beam product it keeps
/// to (the search's time grows with both): trees of up to 1000 nodes get
/// 16, the head behind its mirrors at 3³ cells (about 3000 nodes) 5, about
/// 0.07 s a frame on this machine against 0.23 s at 16 and a 0.85 s trace.
pub const BEAM: usize = 16;
const BEAM_WORK: usize = 16_000;

/// Trees of at most this many nodes are planned exactly at `K > 1`
/// ([`crate::search_lru::optimal_schedule`], within [`EXACT_STATES`]).
pub const EXACT_NODES: usize = 24;
const EXACT_STATES: usize = 20_000;

/// The beam width [`plan`] is given for `tree` by the tracers.
pub fn beam_width(tree: &CellTree) -> usize {
    (BEAM_WORK / tree.len().max(1)).clamp(2, BEAM)
}

/// A next-frame schedule and where it came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Plan {
    pub schedule: Vec<u32>,
    /// Fetches of `schedule` replayed on the tree it was made from, and of
    /// the peeled schedule, at the residency planned for.
    pub fetches: u64,
    pub peeled_fetches: u64,
    /// True when the searched schedule was kept (it was shorter).
    pub searched: bool,
    /// How the peeled schedule was made.
    pub peeling: Peeling,
}

/// The tree's states: a bit per node (the root's first), set once its rays
/// are processed.
type Done = Vec<u64>;

fn start(tree: &CellTree) -> Done {
    let mut d = vec![0u64; (tree.len() + 1).div_ceil(64)];
    d[0] |= 1;
    d
}

fn mark(d: &mut Done, nodes: &[usize]) {
    for &i in nodes {
        d[i / 64] |= 1 << (i % 64);
    }
}

/// A schedule replayed on a tree: the cells processed, in order, and how
/// many of them came after the schedule ran out.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Replayed {
    pub picks: Vec<u32>,
    pub leftovers: u32,
}

impl Replayed {
    /// Fetches of the picks with `capacity` cells resident (LRU, as the
    /// tracers keep them).
    pub fn fetches(&self, capacity: usize) -> u64 {
        lru_fetches(&self.picks, capacity)
    }
}

/// `schedule` replayed on `tree`'s rays as [`crate::schedule::Peeled`]
/// replays it: a cell with no node ready is skipped; once the schedule is
/// used up, the cell with the most rays ready goes next (max-work).
pub fn replay(tree: &CellTree, schedule: &[u32]) -> Replayed {
    let mut done = start(tree);
    let (mut picks, mut leftovers) = (Vec::new(), 0u32);
    for &c in schedule {
        if let Some(nodes) = tree.ready_by_cell(&done).get(&c) {
            mark(&mut done, nodes);
            picks.push(c);
        }
    }
    loop {
        let ready = tree.ready_by_cell(&done);
        let rays =
            |nodes: &Vec<usize>| -> u64 { nodes.iter().map(|&i| tree.node(i as u32).2).sum() };
        // The most rays, ties to the lowest cell.
        let Some((&c, nodes)) = ready.iter().rev().max_by(|a, b| rays(a.1).cmp(&rays(b.1))) else {
            return Replayed { picks, leftovers };
        };
        mark(&mut done, nodes);
        picks.push(c);
        leftovers += 1;
    }
}

/// A schedule for all of `tree`'s nodes by beam search of `width`: from
/// the start, every state of the beam is advanced by each cell with ready
/// nodes; the `width` new states with the lowest remaining bound (then the
/// most rays processed, then the earliest found) make the next beam; the
/// first state with nothing left ends the search. Every state of a beam has
/// taken as many fetches as there are steps, so that state's schedule is the
/// shortest the beam found.
pub fn beam_schedule(tree: &CellTree, width: usize) -> Vec<u32> {
    let mut beam: Vec<(Done, Vec<u32>, u64)> = vec![(start(tree), Vec::new(), 0)];
    loop {
        let mut next: Vec<(u64, u64, Done, Vec<u32>)> = Vec::new();
        let mut seen: HashSet<Done> = HashSet::new();
        for (done, schedule, rays) in &beam {
            let ready = tree.ready_by_cell(done);
            if ready.is_empty() {
                return schedule.clone();
            }
            for (&cell, nodes) in &ready {
                let mut d = done.clone();
                mark(&mut d, nodes);
                if !seen.insert(d.clone()) {
                    continue;
                }
                let r = rays + nodes.iter().map(|&i| tree.node(i as u32).2).sum::<u64>();
                let mut s = schedule.clone();
                s.push(cell);
                next.push((tree.remaining_bound(&d), r, d, s));
            }
        }
        // Stable: equal ranks keep the order they were found in.
        next.sort_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)));
        next.truncate(width.max(1));
        beam = next.into_iter().map(|(_, r, d, s)| (d, s, r)).collect();
    }
}

/// The next frame's schedule from this frame's `tree` for a tracer that
/// keeps `capacity` cells resident: the peeled one, or the beam-searched
/// one (width `width`) when that replays on the tree in fewer fetches.
pub fn plan(tree: &CellTree, width: usize, capacity: usize) -> Plan {
    let peeling = tree.peel();
    let peeled_fetches = replay(tree, &peeling.schedule).fetches(capacity);
    let mut searched = beam_schedule(tree, width);
    let mut searched_fetches = replay(tree, &searched).fetches(capacity);
    if capacity > 1 {
        // Searched at the residency the tracer keeps: exact on small
        // trees, a beam of the same width on the others.
        let at_k = match (tree.len() <= EXACT_NODES)
            .then(|| crate::search_lru::optimal_schedule(tree, capacity, EXACT_STATES))
            .flatten()
        {
            Some((_, s)) => s,
            None => crate::search_lru::beam_schedule(tree, width, capacity),
        };
        let f = replay(tree, &at_k).fetches(capacity);
        if f < searched_fetches {
            (searched, searched_fetches) = (at_k, f);
        }
    }
    if searched_fetches < peeled_fetches {
        Plan {
            schedule: searched,
            fetches: searched_fetches,
            peeled_fetches,
            searched: true,
            peeling,
        }
    } else {
        Plan {
            schedule: peeling.schedule.clone(),
            fetches: peeled_fetches,
            peeled_fetches,
            searched: false,
            peeling,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::celltree::optimal_fetches;
    use crate::residency::lru_fetches;
    use crate::schedule::{simulate, Peeled};
    use crate::test_paths::{random_paths, tree_of, xorshift};

    /// The cells rays on `paths` are processed in under `order` then
    /// max-work, simulated ray by ray (queues of rays, not tree nodes).
    fn ray_picks(paths: &[Vec<u32>], cells: u32, order: &[u32]) -> Vec<u32> {
        let mut pos = vec![0usize; paths.len()];
        let mut queues: Vec<Vec<usize>> = vec![Vec::new(); cells as usize];
        for (r, p) in paths.iter().enumerate() {
            queues[p[0] as usize].push(r);
        }
        let mut picks = Vec::new();
        let mut next = order.iter();
        loop {
            let c = match next.by_ref().find(|&&c| !queues[c as usize].is_empty()) {
                Some(&c) => c,
                None => {
                    // Max-work: the longest queue, ties to the lowest cell.
                    let (c, q) = queues
                        .iter()
                        .enumerate()
                        .max_by(|a, b| a.1.len().cmp(&b.1.len()).then(b.0.cmp(&a.0)))
                        .expect("cells");
                    if q.is_empty() {
                        return picks;
                    }
                    c as u32
                }
            };
            picks.push(c);
            for r in std::mem::take(&mut queues[c as usize]) {
                pos[r] += 1;
                if let Some(&n) = paths[r].get(pos[r]) {
                    queues[n as usize].push(r);
                }
            }
        }
    }

    #[test]
    fn plans_at_more_resident_cells_are_never_worse_than_peeling_there() {
        let mut rnd = xorshift(0x5851_f42d_4c95_7f2d);
        for _ in 0..200 {
            let cells = 3 + rnd(6) as u32;
            let paths = random_paths(&mut rnd, cells, 24, 9);
            let t = tree_of(&paths);
            for k in [2usize, 4] {
                let p = plan(&t, BEAM, k);
                let peeled = lru_fetches(&ray_picks(&paths, cells, &t.peel().schedule), k);
                let planned = lru_fetches(&ray_picks(&paths, cells, &p.schedule), k);
                assert_eq!((planned, peeled), (p.fetches, p.peeled_fetches));
                assert!(planned <= peeled, "K = {k}: {planned} > {peeled}");
            }
        }
    }

    #[test]
    fn replaying_on_the_tree_counts_what_the_rays_would_fetch() {
        // The simulation of the rays themselves is the oracle.
        let mut rnd = xorshift(0x9e37_79b9_7f4a_7c15);
        for _ in 0..300 {
            let cells = 2 + rnd(5) as u32;
            let paths = random_paths(&mut rnd, cells, 24, 7);
            let t = tree_of(&paths);
            // Any order of cells, part of a schedule or none.
            let order: Vec<u32> = (0..rnd(12)).map(|_| rnd(u64::from(cells)) as u32).collect();
            let sim = simulate(&paths, cells as usize, &mut Peeled::new(order.clone()));
            let r = replay(&t, &order);
            assert_eq!(
                (r.fetches(1), r.leftovers),
                (sim.fetches, sim.leftover_picks),
                "{paths:?} under {order:?}"
            );
            assert_eq!(r.picks, ray_picks(&paths, cells, &order), "{paths:?}");
        }
    }

    #[test]
    fn plans_are_never_worse_than_peeling_and_meet_the_optimum_on_small_trees() {
        let mut rnd = xorshift(0x0123_4567_89ab_cdef);
        let (mut better, mut optimal, mut peel_optimal, mut solved) = (0, 0, 0, 0);
        for _ in 0..300 {
            let cells = 2 + rnd(5) as u32;
            let paths = random_paths(&mut rnd, cells, 24, 7);
            let t = tree_of(&paths);
            let p = plan(&t, BEAM, 1);
            let peel = simulate(&paths, cells as usize, &mut Peeled::new(t.peel().schedule));
            let ran = simulate(&paths, cells as usize, &mut Peeled::new(p.schedule.clone()));
            assert_eq!(ran.fetches, p.fetches, "the plan's own count");
            assert_eq!(ran.leftover_picks, 0, "a plan covers its own tree");
            assert!(p.fetches <= peel.fetches && p.peeled_fetches == peel.fetches);
            assert!(p.fetches >= t.fetch_bound());
            better += usize::from(p.fetches < peel.fetches);
            if let Some(opt) = optimal_fetches(&t, 100_000) {
                solved += 1;
                assert!(opt <= p.fetches);
                optimal += usize::from(opt == p.fetches);
                peel_optimal += usize::from(opt == peel.fetches);
            }
        }
        println!(
            "plans shorter than peeling: {better} of 300; optimal: plans {optimal}, \
             peeling {peel_optimal} of {solved} solved by A*"
        );
        assert!(better > 0, "the search finds shorter schedules somewhere");
        assert!(optimal * 10 >= solved * 9, "{optimal} of {solved} optimal");
    }
}
