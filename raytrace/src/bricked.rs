//! Voxels of a volume larger than host memory, for the CPU integrator and
//! tracers: brick records read through a [`BrickSource`] (a store's, the
//! readers the ray caster uses) into a cache bounded in bytes, least
//! recently used out first. A trilinear sample's 2×2×2 voxels always lie in
//! one record (the record's apron reaches one voxel past its tile), so a
//! sample costs one lookup, and each thread keeps the record it used last
//! per volume: consecutive samples along a ray mostly skip the lock. Tiles without data
//! are zeros and are never read.
//!
//! A read that fails cannot stop a sample: the sample is NaN (missing data,
//! which composites as nothing) and the first failure is kept for the frame
//! to report ([`BrickCache::take_error`]).

use crate::{Error, Result};
use flexblock_partition::bricksrc::{voxel_values, APRON};
use flexblock_partition::{BrickLayout, BrickSource};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// A record's values, apron included (`record_side()³`, x fastest).
type Record = Arc<[f32]>;

/// Distinguishes caches for the per-thread last records.
static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// Per-thread last records kept: one per volume of a scene
/// ([`crate::world::MAX_VOLUMES`]), so volumes sampled in turn at each
/// step do not push each other out.
const LAST_SLOTS: usize = 4;

/// Thread-local hits between two refreshes of the record's place in the
/// cache's least-recently-used order (records in use stay young).
const TOUCH_EVERY: u32 = 256;

/// One thread's last record of one cache: cache id, tile index, values,
/// hits since the last refresh.
type Last = (u64, usize, Record, u32);

thread_local! {
    static LAST: RefCell<[Option<Last>; LAST_SLOTS]> = const { RefCell::new([None, None, None, None]) };
}

#[derive(Debug, Default)]
struct Inner {
    /// Tile index → values and the clock when last used.
    records: HashMap<usize, (Record, u64)>,
    /// Clock → tile index: the least recently used first.
    order: BTreeMap<u64, usize>,
    clock: u64,
    bytes: usize,
    /// Tiles whose read failed: missing from now on, never read again.
    failed: HashSet<usize>,
    error: Option<String>,
}

impl Inner {
    /// Marks `index` used now.
    fn touch(&mut self, index: usize) -> Option<Record> {
        self.clock += 1;
        let now = self.clock;
        let (r, used) = self.records.get_mut(&index)?;
        self.order.remove(used);
        *used = now;
        self.order.insert(now, index);
        Some(Arc::clone(r))
    }
}

/// Brick records of one source, cached under a byte budget.
#[derive(Debug)]
pub struct BrickCache {
    source: Arc<dyn BrickSource>,
    layout: BrickLayout,
    budget: usize,
    id: u64,
    inner: Mutex<Inner>,
    reads: AtomicU64,
    bytes_read: AtomicU64,
}

/// What a cache has done so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Records read from the source (a record read again after eviction
    /// counts again).
    pub reads: u64,
    /// Bytes of records read from the source.
    pub bytes_read: u64,
    /// Records held now, and their bytes (as `f32`).
    pub held: usize,
    pub held_bytes: usize,
}

impl BrickCache {
    /// A cache over `source` holding at most `budget` bytes of records (as
    /// `f32`); the budget must hold a few records (the lookups of one
    /// sample in flight on every thread).
    pub fn new(source: Arc<dyn BrickSource>, budget: u64) -> Result<Self> {
        let layout = *source.layout();
        let least = Self::least_budget(&layout);
        let budget = usize::try_from(budget).unwrap_or(usize::MAX);
        if (budget as u64) < least {
            return Err(Error::invalid(
                "memory",
                format!(
                    "a brick cache of {budget} bytes holds fewer than 8 records of {} bytes per thread: it needs at least {least} bytes",
                    layout.record_voxels() * 4
                ),
            ));
        }
        Ok(Self {
            source,
            layout,
            budget,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
            inner: Mutex::new(Inner::default()),
            reads: AtomicU64::new(0),
            bytes_read: AtomicU64::new(0),
        })
    }

    /// The smallest budget a cache over bricks of `layout` takes: 8
    /// records per thread (the lookups in flight and a little reuse).
    pub fn least_budget(layout: &BrickLayout) -> u64 {
        (8 * rayon::current_num_threads().max(1) * layout.record_voxels() * 4) as u64
    }

    /// The bricks' layout (the volume's dims, voxel type, tile side).
    pub fn layout(&self) -> &BrickLayout {
        &self.layout
    }

    /// The source, for block ranges and descriptions.
    pub fn source(&self) -> &Arc<dyn BrickSource> {
        &self.source
    }

    /// The record of the tile holding voxel `i` and where `i` is in it;
    /// `None` for a tile without data (every voxel 0) or a failed read
    /// (kept for [`Self::take_error`]).
    fn record_at(&self, i: [usize; 3]) -> (Option<Record>, [usize; 3]) {
        let tile = self.layout.tile as usize;
        let t = i.map(|c| c / tile);
        let local = std::array::from_fn(|a| i[a] - t[a] * tile + APRON as usize);
        let t32 = t.map(|c| c as u32);
        if !self.source.ranges().has_data(t32) {
            return (None, local);
        }
        let index = self.layout.tile_index(t32);
        let slot = (self.id as usize) % LAST_SLOTS;
        let (last, refresh) = LAST.with(|l| {
            let mut l = l.borrow_mut();
            match l[slot].as_mut() {
                Some((id, ti, r, hits)) if *id == self.id && *ti == index => {
                    *hits += 1;
                    let refresh = *hits >= TOUCH_EVERY;
                    if refresh {
                        *hits = 0;
                    }
                    (Some(Arc::clone(r)), refresh)
                }
                _ => (None, false),
            }
        });
        if let Some(r) = last {
            if refresh {
                self.lock().touch(index);
            }
            return (Some(r), local);
        }
        let r = self.fetch(index, t32);
        if let Some(r) = &r {
            LAST.with(|l| l.borrow_mut()[slot] = Some((self.id, index, Arc::clone(r), 0)));
        }
        (r, local)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The record of tile `t` (index `index`), from the cache or read;
    /// `None` once its read has failed.
    fn fetch(&self, index: usize, t: [u32; 3]) -> Option<Record> {
        {
            let mut inner = self.lock();
            if inner.failed.contains(&index) {
                return None;
            }
            if let Some(r) = inner.touch(index) {
                return Some(r);
            }
        }
        // Read outside the lock: other threads sample on meanwhile.
        let mut bytes = vec![0u8; self.layout.record_bytes()];
        if let Err(e) = self.source.read_brick(t, &mut bytes) {
            let mut inner = self.lock();
            inner.failed.insert(index);
            inner.error.get_or_insert_with(|| {
                format!("reading brick {t:?} of {}: {e}", self.source.describe())
            });
            return None;
        }
        let mut values = vec![0.0f32; self.layout.record_voxels()];
        voxel_values(self.layout.voxel, &bytes, &mut values);
        let record: Record = values.into();
        self.reads.fetch_add(1, Ordering::Relaxed);
        self.bytes_read
            .fetch_add(bytes.len() as u64, Ordering::Relaxed);
        let size = record.len() * 4;
        let mut inner = self.lock();
        if let Some(r) = inner.touch(index) {
            // Another thread read it meanwhile.
            return Some(r);
        }
        while inner.bytes + size > self.budget {
            let Some((_, oldest)) = inner.order.pop_first() else {
                break;
            };
            if let Some((r, _)) = inner.records.remove(&oldest) {
                inner.bytes -= r.len() * 4;
            }
        }
        inner.clock += 1;
        let now = inner.clock;
        inner.bytes += size;
        inner.records.insert(index, (Arc::clone(&record), now));
        inner.order.insert(now, index);
        Some(record)
    }

    /// The eight voxels of a trilinear sample with lower corner `i0` and
    /// upper corner `i1` (each `i0` or `i0 + 1` per axis), in the order
    /// `[x][y][z]` (index `x + 2y + 4z`); NaN when the read failed.
    pub fn corners(&self, i0: [usize; 3], i1: [usize; 3]) -> [f32; 8] {
        let (record, l0) = self.record_at(i0);
        let Some(record) = record else {
            let failed = self
                .source
                .ranges()
                .has_data(i0.map(|c| (c / self.layout.tile as usize) as u32));
            return [if failed { f32::NAN } else { 0.0 }; 8];
        };
        let side = self.layout.record_side() as usize;
        let l1: [usize; 3] = std::array::from_fn(|a| l0[a] + (i1[a] - i0[a]));
        crate::integrator::corners(l0, l1, |x, y, z| record[(z * side + y) * side + x])
    }

    /// The first read that failed since the last call, if any.
    pub fn take_error(&self) -> Option<String> {
        self.lock().error.take()
    }

    /// Reads and holdings so far.
    pub fn stats(&self) -> CacheStats {
        let inner = self.lock();
        CacheStats {
            reads: self.reads.load(Ordering::Relaxed),
            bytes_read: self.bytes_read.load(Ordering::Relaxed),
            held: inner.records.len(),
            held_bytes: inner.bytes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexblock_partition::{procedural, VolumeBricks};

    #[test]
    fn corners_equal_the_volume_and_the_cache_keeps_its_budget() {
        let v = procedural::demo(40);
        let values = v.scalar_values().expect("values");
        let src: Arc<dyn BrickSource> =
            Arc::new(VolumeBricks::new(&v, 8, "demo".into()).expect("bricks"));
        let record = src.layout().record_voxels() * 4;
        let budget = 8 * rayon::current_num_threads().max(1) * record;
        let cache = BrickCache::new(Arc::clone(&src), budget as u64).expect("cache");
        let at = |i: [usize; 3]| values[(i[2] * 40 + i[1]) * 40 + i[0]];
        for z in (0..40).step_by(3) {
            for y in (0..40).step_by(5) {
                for x in 0..40 {
                    let i0 = [x, y, z];
                    let i1 = i0.map(|c| (c + 1).min(39));
                    let c = cache.corners(i0, i1);
                    let want = [
                        at([i0[0], i0[1], i0[2]]),
                        at([i1[0], i0[1], i0[2]]),
                        at([i0[0], i1[1], i0[2]]),
                        at([i1[0], i1[1], i0[2]]),
                        at([i0[0], i0[1], i1[2]]),
                        at([i1[0], i0[1], i1[2]]),
                        at([i0[0], i1[1], i1[2]]),
                        at([i1[0], i1[1], i1[2]]),
                    ];
                    assert_eq!(c, want, "{i0:?}");
                }
            }
        }
        let s = cache.stats();
        assert!(s.held_bytes <= budget, "{s:?} over {budget}");
        assert!(
            s.reads > s.held as u64,
            "records were evicted and read again: {s:?}"
        );
        assert!(cache.take_error().is_none());
        // A budget below a few records per thread is refused by name.
        let e = BrickCache::new(src, 1000).expect_err("too small");
        assert!(e.to_string().contains("at least"), "{e}");
    }
}
