//! What the pool holds for level-of-detail frames, decided on the host
//! from the requests the rays made (GPU-free, so it is tested on its own).
//! Page entries of every level are numbered one after another; a slot
//! holds one entry's brick. Each frame the requests are taken in priority
//! order: a requested brick the transfer function makes transparent or
//! constant gets its entry written without an upload; the others are
//! uploaded, as many as the frame's stream budget allows, into free slots
//! or slots whose bricks the last frame did not sample (least recently
//! used first). Bricks of the pinned (coarsest) level hold the first slots
//! and never leave. The work is bounded by the requests and the resident
//! bricks, never by the volume's tiles.

use crate::bricks::TileClass;
use flexblock_shaders::{page, PAGE_MISSING};
use std::collections::{HashMap, HashSet};

/// One request the rays made: a page entry, the largest transmittance of
/// a ray that asked (scaled by `PRIORITY_SCALE`) and how many rays asked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Request {
    pub entry: u32,
    pub priority: u32,
    pub rays: u32,
}

impl Request {
    /// Remaining transmittance × pixel count (what the image gains).
    pub fn importance(&self) -> u64 {
        u64::from(self.priority) * u64::from(self.rays)
    }
}

/// A page entry's content: `[state << 28 | slot, constant texel bits]`.
pub type Entry = [u32; 2];

/// The entry of a missing (not resident, not classified) brick.
pub const MISSING: Entry = [PAGE_MISSING << 28, PAGE_MISSING << 28];

/// What one frame changes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Changes {
    /// Page entries to write before the frame's ray cast.
    pub entries: Vec<(u32, Entry)>,
    /// Bricks to upload: (page entry, slot).
    pub uploads: Vec<(u32, u32)>,
    /// Resident bricks evicted for them.
    pub evicted: usize,
    /// Requests answered without an upload (transparent or constant).
    pub classified: usize,
    /// Requests left for later frames by the stream budget.
    pub deferred: usize,
    /// A request found no slot: every slot holds a pinned brick or one the
    /// last frame sampled (the wanted set does not fit the pool).
    pub limited: bool,
    /// Bricks chosen but not yet read (left for a later frame; the caller
    /// asks its readers for them).
    pub reading: Vec<u32>,
}

/// The residency of a level-of-detail pool.
#[derive(Clone, Debug)]
pub struct LodCache {
    /// Per slot: the entry it holds.
    slots: Vec<Option<u32>>,
    /// Per slot: the last frame that sampled it.
    last_used: Vec<u64>,
    of_entry: HashMap<u32, u32>,
    /// Entries written as transparent or constant (to undo when the
    /// transfer function changes).
    classified: HashSet<u32>,
    /// Slots `0..pinned` hold the pinned level.
    pinned: usize,
    /// The frame being rendered ([`LodCache::begin_frame`]).
    frame: u64,
    /// Encodes a flat slot for a page entry (atlas bits and local slot).
    per_atlas: u32,
}

impl LodCache {
    /// An empty pool of `capacity` slots, `per_atlas` to an atlas.
    pub fn new(capacity: usize, per_atlas: u32) -> Self {
        Self {
            slots: vec![None; capacity],
            last_used: vec![0; capacity],
            of_entry: HashMap::new(),
            classified: HashSet::new(),
            pinned: 0,
            frame: 0,
            per_atlas: per_atlas.max(1),
        }
    }

    /// Slots in the pool.
    pub fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// Bricks resident (pinned included).
    pub fn resident(&self) -> usize {
        self.of_entry.len()
    }

    /// Slots holding the pinned level.
    pub fn pinned(&self) -> usize {
        self.pinned
    }

    /// The slot holding `entry`'s brick.
    pub fn slot_of(&self, entry: u32) -> Option<u32> {
        self.of_entry.get(&entry).copied()
    }

    /// The entry whose brick `slot` holds.
    pub fn entry_in(&self, slot: u32) -> Option<u32> {
        self.slots.get(slot as usize).copied().flatten()
    }

    /// Entries resident, with their slots.
    pub fn resident_entries(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.of_entry.iter().map(|(&e, &s)| (e, s))
    }

    /// The page entry of a resident brick in `slot`.
    pub fn resident_entry(&self, slot: u32) -> Entry {
        let code = ((slot / self.per_atlas) << page::ATLAS_SHIFT) | (slot % self.per_atlas);
        [page::RESIDENT << 28 | code, 0]
    }

    /// The entry for a class that needs no upload.
    fn class_entry(class: TileClass) -> Option<Entry> {
        match class {
            TileClass::Skip => Some([page::SKIP << 28, 0]),
            TileClass::Constant(texel) => Some([page::CONSTANT << 28, texel.to_bits()]),
            TileClass::Upload => None,
        }
    }

    /// Pins `entries` (the coarsest level), classified by `class` (a
    /// constant in texel units): those with data take the first slots.
    /// Fails when they need more than half the pool.
    pub fn pin(
        &mut self,
        entries: impl IntoIterator<Item = u32>,
        mut class: impl FnMut(u32) -> (TileClass, bool),
    ) -> Result<Changes, String> {
        let mut out = Changes::default();
        for e in entries {
            let (c, data) = class(e);
            if data {
                let slot = self.pinned as u32;
                if self.pinned >= self.slots.len() / 2 {
                    return Err(format!(
                        "the coarsest level needs more than half of the pool's {} slots (give --device-memory more, or write more levels with `flexblock pyramid --levels`)",
                        self.slots.len()
                    ));
                }
                self.slots[slot as usize] = Some(e);
                self.of_entry.insert(e, slot);
                self.pinned += 1;
                out.uploads.push((e, slot));
            }
            let entry = match (Self::class_entry(c), data) {
                (Some(x), _) => x,
                (None, true) => self.resident_entry(self.of_entry[&e]),
                (None, false) => [page::SKIP << 28, 0],
            };
            out.entries.push((e, entry));
        }
        Ok(out)
    }

    /// Starts frame `id` (increasing; render nodes pass one id for all the
    /// runs of a frame, so a run's bricks count as that frame's).
    pub fn begin_frame(&mut self, id: u64) {
        self.frame = self.frame.max(id);
    }

    /// Takes the used bits of a render of the current frame (one per slot).
    pub fn mark_used(&mut self, used: &[u32]) {
        for (s, last) in self.last_used.iter_mut().enumerate() {
            if used.get(s / 32).is_some_and(|w| w & (1 << (s % 32)) != 0) {
                *last = self.frame;
            }
        }
    }

    /// Answers `requests` (sorted here, most important first): entries
    /// for those `class` makes transparent or constant, uploads for the
    /// rest, at most `max_uploads` of them; a brick that is not `ready`
    /// (its record not read yet) is left for a later frame and listed in
    /// `reading`.
    pub fn plan(
        &mut self,
        requests: &mut [Request],
        mut class: impl FnMut(u32) -> TileClass,
        max_uploads: usize,
        mut ready: impl FnMut(u32) -> bool,
    ) -> Changes {
        requests.sort_unstable_by_key(|r| (std::cmp::Reverse(r.importance()), r.entry));
        let mut out = Changes::default();
        let mut victims = self.victims();
        for r in requests.iter() {
            if self.of_entry.contains_key(&r.entry) {
                continue;
            }
            let c = class(r.entry);
            if let Some(x) = Self::class_entry(c) {
                out.entries.push((r.entry, x));
                self.classified.insert(r.entry);
                out.classified += 1;
                continue;
            }
            if out.limited {
                continue;
            }
            if out.uploads.len() + out.reading.len() >= max_uploads {
                out.deferred += 1;
                continue;
            }
            if !ready(r.entry) {
                out.reading.push(r.entry);
                out.deferred += 1;
                continue;
            }
            let Some(slot) = victims.next() else {
                out.limited = true;
                continue;
            };
            if let Some(old) = self.slots[slot as usize].take() {
                self.of_entry.remove(&old);
                out.entries.push((old, MISSING));
                out.evicted += 1;
            }
            self.slots[slot as usize] = Some(r.entry);
            // A new brick stays until a frame has had the chance to sample it.
            self.last_used[slot as usize] = self.frame;
            self.of_entry.insert(r.entry, slot);
            out.entries.push((r.entry, self.resident_entry(slot)));
            out.uploads.push((r.entry, slot));
        }
        out
    }

    /// Slots a new brick may take: free ones first, then those neither this
    /// frame nor the last one sampled, least recently used first; never
    /// pinned ones.
    fn victims(&self) -> std::vec::IntoIter<u32> {
        let mut free: Vec<u32> = Vec::new();
        let mut old: Vec<(u64, u32)> = Vec::new();
        for s in self.pinned..self.slots.len() {
            match self.slots[s] {
                None => free.push(s as u32),
                Some(_) if self.last_used[s] + 1 < self.frame => {
                    old.push((self.last_used[s], s as u32))
                }
                Some(_) => {}
            }
        }
        old.sort_unstable();
        free.extend(old.into_iter().map(|(_, s)| s));
        free.into_iter()
    }

    /// A new transfer function: every classified entry becomes missing
    /// again, resident bricks that are now transparent or constant leave
    /// (pinned ones keep their slot; their entries follow `class`).
    pub fn reclassify(&mut self, mut class: impl FnMut(u32) -> TileClass) -> Changes {
        let mut out = Changes::default();
        for e in self.classified.drain() {
            out.entries.push((e, MISSING));
        }
        let resident: Vec<(u32, u32)> = self.resident_entries().collect();
        for (e, slot) in resident {
            let c = class(e);
            match Self::class_entry(c) {
                None => out.entries.push((e, self.resident_entry(slot))),
                Some(x) if (slot as usize) < self.pinned => out.entries.push((e, x)),
                Some(x) => {
                    self.of_entry.remove(&e);
                    self.slots[slot as usize] = None;
                    self.classified.insert(e);
                    out.entries.push((e, x));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(entry: u32, priority: u32, rays: u32) -> Request {
        Request {
            entry,
            priority,
            rays,
        }
    }

    #[test]
    fn pinned_bricks_take_the_first_slots_and_never_leave() {
        let mut c = LodCache::new(4, 4);
        let ch = c
            .pin([10, 11], |e| (TileClass::Upload, e == 10))
            .expect("pinned");
        assert_eq!(ch.uploads, vec![(10, 0)]);
        assert_eq!(ch.entries[1], (11, [page::SKIP << 28, 0]));
        c.begin_frame(1);
        c.mark_used(&[0]);
        c.begin_frame(2);
        let ch = c.plan(
            &mut [req(1, 9, 1), req(2, 8, 1), req(3, 7, 1), req(4, 6, 1)],
            |_| TileClass::Upload,
            10,
            |_| true,
        );
        // Three free slots; the fourth request finds none (1..3 are new,
        // not yet sampled, but not in use by the last frame either: they
        // were free) — the pinned slot is never taken.
        assert_eq!(ch.uploads, vec![(1, 1), (2, 2), (3, 3)]);
        assert!(ch.limited);
        assert_eq!(c.slot_of(10), Some(0));
    }

    #[test]
    fn requests_go_by_importance_within_the_budget() {
        let mut c = LodCache::new(8, 8);
        let ch = c.plan(
            &mut [req(5, 1, 1), req(6, 100, 2), req(7, 50, 1)],
            |_| TileClass::Upload,
            2,
            |_| true,
        );
        assert_eq!(
            ch.uploads.iter().map(|u| u.0).collect::<Vec<_>>(),
            vec![6, 7]
        );
        assert_eq!(ch.deferred, 1);
        assert!(!ch.limited);
    }

    #[test]
    fn bricks_not_read_yet_wait_for_a_later_frame_within_the_budget() {
        let mut c = LodCache::new(8, 8);
        let ch = c.plan(
            &mut [req(1, 9, 1), req(2, 8, 1), req(3, 7, 1)],
            |_| TileClass::Upload,
            2,
            |e| e != 1,
        );
        // 1 is not read: it keeps its place in the budget, 3 is left out.
        assert_eq!(ch.uploads, vec![(2, 0)]);
        assert_eq!(ch.reading, vec![1]);
        assert_eq!(ch.deferred, 2);
        assert_eq!(c.slot_of(1), None);
    }

    #[test]
    fn transparent_and_constant_requests_need_no_slot() {
        let mut c = LodCache::new(2, 2);
        let ch = c.plan(
            &mut [req(1, 5, 1), req(2, 4, 1)],
            |e| match e {
                1 => TileClass::Skip,
                _ => TileClass::Constant(0.5),
            },
            0,
            |_| true,
        );
        assert!(ch.uploads.is_empty());
        assert_eq!(ch.classified, 2);
        assert_eq!(ch.entries[1], (2, [page::CONSTANT << 28, 0.5f32.to_bits()]));
        // A new transfer function makes them missing again.
        let ch = c.reclassify(|_| TileClass::Upload);
        assert_eq!(ch.entries.len(), 2);
        assert!(ch.entries.iter().all(|&(_, x)| x == MISSING));
    }

    #[test]
    fn eviction_takes_least_recently_used_bricks_the_last_frame_did_not_sample() {
        let mut c = LodCache::new(3, 3);
        c.begin_frame(1);
        c.plan(
            &mut [req(1, 3, 1), req(2, 2, 1), req(3, 1, 1)],
            |_| TileClass::Upload,
            9,
            |_| true,
        );
        // Frame 2 samples slots 0 and 2; frame 3 samples slot 2 only.
        c.begin_frame(2);
        c.mark_used(&[0b101]);
        c.begin_frame(3);
        c.mark_used(&[0b100]);
        c.begin_frame(4);
        let ch = c.plan(
            &mut [req(4, 1, 1), req(5, 1, 1)],
            |_| TileClass::Upload,
            9,
            |_| true,
        );
        // Slot 1 (not sampled since its upload in frame 1) goes first, then
        // slot 0 (frame 2); slot 2 was sampled by the last frame and stays.
        assert_eq!(ch.uploads, vec![(4, 1), (5, 0)]);
        assert_eq!(ch.evicted, 2);
        assert!(ch.entries.contains(&(2, MISSING)) && ch.entries.contains(&(1, MISSING)));
        assert_eq!(c.slot_of(3), Some(2));
        let ch = c.plan(&mut [req(6, 1, 1)], |_| TileClass::Upload, 9, |_| true);
        assert!(
            ch.limited,
            "every slot was sampled by the last frame or is new"
        );
    }
}
