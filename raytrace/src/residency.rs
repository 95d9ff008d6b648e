//! Residency of more than one cell (docs/algorithms.md §14): the picks a frame
//! ran, replayed under a cache of `K` cells with least-recently-used and
//! with Belady's (furthest next use) eviction. Belady is optimal for a
//! fixed sequence of picks, so `(LRU − Belady) / (LRU − compulsory)` says
//! how much of what an eviction policy could save LRU leaves on the table.

use serde::Serialize;

/// Fetches of one pick sequence under `K` resident cells.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Replay {
    pub capacity: usize,
    pub picks: usize,
    /// First loads of each distinct cell: no policy does better.
    pub compulsory: u64,
    pub lru: u64,
    pub belady: u64,
}

impl Replay {
    /// `picks` replayed with `capacity` cells resident.
    pub fn of(picks: &[u32], capacity: usize) -> Self {
        let mut distinct = picks.to_vec();
        distinct.sort_unstable();
        distinct.dedup();
        Replay {
            capacity,
            picks: picks.len(),
            compulsory: distinct.len() as u64,
            lru: lru_fetches(picks, capacity),
            belady: belady_fetches(picks, capacity),
        }
    }

    /// `(LRU − Belady) / (LRU − compulsory)`; `None` when LRU has only
    /// compulsory misses.
    pub fn lru_gap(&self) -> Option<f64> {
        let room = self.lru.saturating_sub(self.compulsory);
        (room > 0).then(|| (self.lru - self.belady) as f64 / room as f64)
    }
}

/// The cells resident under least-recently-used eviction — what the
/// tracers (CPU and GPU) keep while they process picks.
#[derive(Clone, Debug, Default)]
pub struct Lru {
    capacity: usize,
    /// Least recently used first.
    resident: Vec<u32>,
}

impl Lru {
    /// Room for `capacity` cells (at least one).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            resident: Vec::new(),
        }
    }

    /// Makes `cell` resident and most recently used; true when that is a
    /// fetch (it was not resident; the least recently used may go).
    pub fn touch(&mut self, cell: u32) -> bool {
        if let Some(i) = self.resident.iter().position(|&x| x == cell) {
            self.resident.remove(i);
            self.resident.push(cell);
            return false;
        }
        if self.resident.len() == self.capacity {
            self.resident.remove(0);
        }
        self.resident.push(cell);
        true
    }

    /// The resident cells, least recently used first.
    pub fn resident(&self) -> &[u32] {
        &self.resident
    }
}

/// Fetches of `picks` with `capacity` cells, evicting the least recently
/// used (what the tracers do).
pub fn lru_fetches(picks: &[u32], capacity: usize) -> u64 {
    let mut lru = Lru::new(capacity);
    picks.iter().filter(|&&c| lru.touch(c)).count() as u64
}

/// Fetches of `picks` with `capacity` cells, evicting the cell whose next
/// pick is furthest away (never picked again first; ties to the lowest
/// cell id) — the optimum for a known sequence.
pub fn belady_fetches(picks: &[u32], capacity: usize) -> u64 {
    let capacity = capacity.max(1);
    // next[i]: index of the next pick of picks[i]'s cell after i.
    let mut next = vec![usize::MAX; picks.len()];
    let mut last: std::collections::HashMap<u32, usize> = Default::default();
    for i in (0..picks.len()).rev() {
        next[i] = last.get(&picks[i]).copied().unwrap_or(usize::MAX);
        last.insert(picks[i], i);
    }
    // (cell, index of its next use)
    let mut resident: Vec<(u32, usize)> = Vec::new();
    let mut fetches = 0;
    for (i, &c) in picks.iter().enumerate() {
        if let Some(slot) = resident.iter_mut().find(|r| r.0 == c) {
            slot.1 = next[i];
            continue;
        }
        fetches += 1;
        if resident.len() == capacity {
            let victim = resident
                .iter()
                .enumerate()
                .max_by(|a, b| a.1 .1.cmp(&b.1 .1).then(b.1 .0.cmp(&a.1 .0)))
                .map(|(k, _)| k)
                .expect("full");
            resident.swap_remove(victim);
        }
        resident.push((c, next[i]));
    }
    fetches
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fewest fetches of `picks` with `capacity` cells over every
    /// eviction choice (exhaustive; tiny sequences only).
    fn brute_force(picks: &[u32], capacity: usize, resident: Vec<u32>) -> u64 {
        let Some((&c, rest)) = picks.split_first() else {
            return 0;
        };
        if resident.contains(&c) {
            return brute_force(rest, capacity, resident);
        }
        if resident.len() < capacity {
            let mut r = resident;
            r.push(c);
            return 1 + brute_force(rest, capacity, r);
        }
        (0..resident.len())
            .map(|k| {
                let mut r = resident.clone();
                r[k] = c;
                1 + brute_force(rest, capacity, r)
            })
            .min()
            .expect("full")
    }

    #[test]
    fn belady_is_optimal_and_lru_is_not_better() {
        let mut s = 0x9e37_79b9_u64;
        let mut rnd = move |n: u64| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s % n
        };
        for _ in 0..400 {
            let cells = 2 + rnd(4);
            let picks: Vec<u32> = (0..1 + rnd(11)).map(|_| rnd(cells) as u32).collect();
            for k in 1..=3 {
                let r = Replay::of(&picks, k);
                let best = brute_force(&picks, k, Vec::new());
                assert_eq!(r.belady, best, "{picks:?} k={k}");
                assert!(r.compulsory <= r.belady && r.belady <= r.lru, "{r:?}");
            }
        }
    }

    #[test]
    fn a_cyclic_sequence_is_lrus_worst_case() {
        // A B C A B C with two slots: LRU misses every time, Belady keeps A.
        let picks = [0, 1, 2, 0, 1, 2];
        let r = Replay::of(&picks, 2);
        assert_eq!((r.compulsory, r.lru, r.belady), (3, 6, 4));
        assert_eq!(r.lru_gap(), Some(2.0 / 3.0));
        assert_eq!(Replay::of(&picks, 3).lru_gap(), None);
    }
}
