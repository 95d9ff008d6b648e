//! Fetch schedulers for per-cell ray queues (docs/algorithms.md §10), and a
//! queue simulation over fixed ray paths that counts fetches — the model the
//! tracer's queues follow, small enough to check by hand.
//!
//! The simulation's residency is one cell (the tracer's may be more, with
//! least-recently-used eviction). Processing a cell moves every ray in its queue to
//! the queue of its next cell (or finishes it). Loading a cell that is not
//! resident is a fetch; a scheduled cell whose queue is empty is skipped.

/// Picks the next cell to process.
pub trait Scheduler {
    /// The next cell, given queue lengths per cell and the resident cells;
    /// `None` once every queue is empty.
    fn next_cell(&mut self, queues: &[usize], resident: &[u32]) -> Option<u32>;
    /// Picks made by falling back to max-work after a schedule ran out.
    fn leftover_picks(&self) -> u32 {
        0
    }
    /// The cell this scheduler expects to name next, for reading its data
    /// ahead: a guess (it may be skipped when its queue is empty), `None`
    /// when the next pick depends on queues not yet known.
    fn upcoming(&self) -> Option<u32> {
        None
    }
    /// This scheduler as a plan a device can follow without the host: the
    /// cells still to name in order (skipping those with empty queues),
    /// then max-work; `true` when picks past the list count as leftovers.
    /// `None` for a scheduler only the host can run.
    fn as_plan(&self) -> Option<(Vec<u32>, bool)> {
        None
    }
}

/// Max-work: the longest queue; ties to the lowest cell id.
#[derive(Clone, Copy, Debug, Default)]
pub struct MaxWork;

impl Scheduler for MaxWork {
    fn next_cell(&mut self, queues: &[usize], _resident: &[u32]) -> Option<u32> {
        let (i, &q) = queues
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))?;
        (q > 0).then_some(i as u32)
    }
    fn as_plan(&self) -> Option<(Vec<u32>, bool)> {
        Some((Vec::new(), false))
    }
}

/// Max-work preferring resident cells: with more than one cell resident,
/// the longest queue among resident cells with work (a pick that costs no
/// fetch); when none has work, the longest queue overall. Ties to the
/// lowest cell id. With a residency of one it differs from max-work only
/// by keeping the cell just processed when rays came back to it.
#[derive(Clone, Copy, Debug, Default)]
pub struct MaxWorkResident;

impl Scheduler for MaxWorkResident {
    fn next_cell(&mut self, queues: &[usize], resident: &[u32]) -> Option<u32> {
        let best = resident
            .iter()
            .copied()
            .filter(|&c| queues.get(c as usize).is_some_and(|&q| q > 0))
            .max_by(|&a, &b| queues[a as usize].cmp(&queues[b as usize]).then(b.cmp(&a)));
        best.or_else(|| MaxWork.next_cell(queues, resident))
    }
}

/// Follows a peeled schedule, skipping cells with empty queues; when it
/// runs out with rays pending, finishes with max-work.
#[derive(Clone, Debug)]
pub struct Peeled {
    schedule: Vec<u32>,
    pos: usize,
    leftovers: u32,
}

impl Peeled {
    /// A scheduler following `schedule`.
    pub fn new(schedule: Vec<u32>) -> Self {
        Self {
            schedule,
            pos: 0,
            leftovers: 0,
        }
    }
}

impl Scheduler for Peeled {
    fn next_cell(&mut self, queues: &[usize], resident: &[u32]) -> Option<u32> {
        while let Some(&c) = self.schedule.get(self.pos) {
            self.pos += 1;
            if queues.get(c as usize).is_some_and(|&q| q > 0) {
                return Some(c);
            }
        }
        let c = MaxWork.next_cell(queues, resident)?;
        self.leftovers += 1;
        Some(c)
    }
    fn leftover_picks(&self) -> u32 {
        self.leftovers
    }
    fn upcoming(&self) -> Option<u32> {
        self.schedule.get(self.pos).copied()
    }
    fn as_plan(&self) -> Option<(Vec<u32>, bool)> {
        Some((
            self.schedule[self.pos.min(self.schedule.len())..].to_vec(),
            true,
        ))
    }
}

/// One rank's share of a planned schedule, followed across the rounds of
/// a frame traced across ranks (docs/algorithms.md §15): the next pick is
/// the earliest entry not yet used whose cell has work — an entry whose
/// rays are still on another rank waits for them instead of being
/// skipped — else max-work (a leftover). The queues a rank sees hold only
/// its own cells, so the whole plan can be given to every rank.
#[derive(Clone, Debug)]
pub struct PlanShare {
    schedule: Vec<u32>,
    used: Vec<bool>,
    /// Entries before this one are all used.
    first: usize,
    leftovers: u32,
}

impl PlanShare {
    /// A scheduler following `schedule`'s entries for the cells with work.
    pub fn new(schedule: Vec<u32>) -> Self {
        let used = vec![false; schedule.len()];
        Self {
            schedule,
            used,
            first: 0,
            leftovers: 0,
        }
    }
}

impl Scheduler for PlanShare {
    fn next_cell(&mut self, queues: &[usize], resident: &[u32]) -> Option<u32> {
        let has_work = |c: u32| queues.get(c as usize).is_some_and(|&q| q > 0);
        if let Some(i) =
            (self.first..self.schedule.len()).find(|&i| !self.used[i] && has_work(self.schedule[i]))
        {
            self.used[i] = true;
            while self.used.get(self.first) == Some(&true) {
                self.first += 1;
            }
            return Some(self.schedule[i]);
        }
        let c = MaxWork.next_cell(queues, resident)?;
        self.leftovers += 1;
        Some(c)
    }
    fn leftover_picks(&self) -> u32 {
        self.leftovers
    }
}

/// A random order: any cell with work, chosen by a seeded xorshift — for
/// tests that the image does not depend on the schedule.
#[derive(Clone, Debug)]
pub struct RandomOrder(pub u64);

impl Scheduler for RandomOrder {
    fn next_cell(&mut self, queues: &[usize], _resident: &[u32]) -> Option<u32> {
        let busy: Vec<u32> = (0..queues.len() as u32)
            .filter(|&c| queues[c as usize] > 0)
            .collect();
        if busy.is_empty() {
            return None;
        }
        let s = &mut self.0;
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        Some(busy[(*s % busy.len() as u64) as usize])
    }
}

/// What a simulated frame cost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Simulation {
    pub fetches: u64,
    /// Cells processed (resident or not).
    pub steps: u64,
    pub leftover_picks: u32,
}

/// Runs rays with fixed `paths` (cell ids, no cell twice in a row) over
/// `cells` cells with `scheduler`; every path starts in its first cell's queue.
pub fn simulate(paths: &[Vec<u32>], cells: usize, scheduler: &mut dyn Scheduler) -> Simulation {
    let mut pos = vec![0usize; paths.len()];
    let mut queues: Vec<Vec<usize>> = vec![Vec::new(); cells];
    for (r, p) in paths.iter().enumerate() {
        if let Some(&c) = p.first() {
            queues[c as usize].push(r);
        }
    }
    let (mut resident, mut fetches, mut steps) = (None, 0u64, 0u64);
    loop {
        let lens: Vec<usize> = queues.iter().map(Vec::len).collect();
        let Some(c) = scheduler.next_cell(&lens, resident.as_slice()) else {
            break;
        };
        if resident != Some(c) {
            fetches += 1;
            resident = Some(c);
        }
        steps += 1;
        for r in std::mem::take(&mut queues[c as usize]) {
            pos[r] += 1;
            if let Some(&next) = paths[r].get(pos[r]) {
                queues[next as usize].push(r);
            }
        }
    }
    Simulation {
        fetches,
        steps,
        leftover_picks: scheduler.leftover_picks(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_work_resident_prefers_a_resident_cell_with_work() {
        let queues = [5, 3, 0, 3];
        assert_eq!(MaxWorkResident.next_cell(&queues, &[1]), Some(1));
        assert_eq!(
            MaxWorkResident.next_cell(&queues, &[3, 1]),
            Some(1),
            "ties: lowest id"
        );
        assert_eq!(
            MaxWorkResident.next_cell(&queues, &[2]),
            Some(0),
            "resident but idle"
        );
        assert_eq!(MaxWorkResident.next_cell(&[0, 0], &[1]), None);
        assert_eq!(MaxWork.next_cell(&queues, &[1]), Some(0));
    }

    #[test]
    fn a_peeled_schedule_names_the_cell_it_will_pick_next() {
        let mut p = Peeled::new(vec![2, 0, 1]);
        assert_eq!(p.upcoming(), Some(2));
        assert_eq!(p.next_cell(&[1, 1, 1], &[]), Some(2));
        assert_eq!(p.upcoming(), Some(0));
        // 0 has no work: skipped, and the guess moves past it.
        assert_eq!(p.next_cell(&[0, 1, 0], &[2]), Some(1));
        assert_eq!(p.upcoming(), None);
        assert_eq!(MaxWork.upcoming(), None);
    }

    #[test]
    fn a_plan_share_keeps_an_entry_until_its_cell_has_work() {
        let mut p = PlanShare::new(vec![2, 0, 1, 0]);
        // 2 has no work yet: 0 goes first, 2's entry waits.
        assert_eq!(p.next_cell(&[1, 0, 0], &[]), Some(0));
        assert_eq!(p.next_cell(&[0, 0, 0], &[0]), None, "a dry round ends");
        assert_eq!(p.next_cell(&[0, 1, 1], &[0]), Some(2));
        assert_eq!(p.next_cell(&[0, 1, 0], &[2]), Some(1));
        assert_eq!(p.next_cell(&[3, 0, 0], &[1]), Some(0));
        assert_eq!(p.leftover_picks(), 0);
        assert_eq!(p.next_cell(&[0, 0, 4], &[0]), Some(2), "max-work");
        assert_eq!(p.leftover_picks(), 1);
    }
}
