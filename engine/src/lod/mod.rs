//! Output-sensitive ray casting (`render --lod auto`): every sample takes
//! the pyramid level its pixel footprint wants ([`bands`]), a frame is one
//! pass over whatever the pool holds, and the rays request what they miss
//! (reading a coarser level meanwhile). Between frames the host answers
//! the requests ([`cache`]): uploads under a per-frame byte budget,
//! least-recently-used eviction, and a global bias raised by whole levels
//! when the wanted set does not fit the pool. A frame's cost follows the
//! screen, not the volume: host work is bounded by the requests and the
//! resident bricks, the upload by the budget.
//!
//! The exact multipass renderer (`BrickRenderer`, `--lod N`) stays the
//! oracle: a view that wants level 0 everywhere gives its bits.

pub mod bands;
pub mod cache;
mod frame;
mod gpu;
pub mod nodes;

pub use bands::{bands, Bands};
pub use cache::{Changes, LodCache, Request};
pub use nodes::{LodNodeStats, LodNodes};

use crate::bricks::schedule::{Classifier, RangeMeaning, TfTable};
use crate::bricks::stream::{Readers, StagingRing};
use crate::bricks::{BrickPool, TileClass};
use crate::conv::{brick_format, VoxelFormat};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::profiler::Profiler;
use flexblock_partition::{BrickLayout, BrickSource};
use flexblock_raytrace::{Camera, TransferFunction, VolumeGeometry};
use flexblock_shaders::MAX_LOD_LEVELS;
use std::sync::Arc;
use std::time::Instant;

/// How a level-of-detail renderer works.
#[derive(Clone, Copy, Debug)]
pub struct LodOptions {
    /// Device memory for the pool (default: half the device-local heap).
    pub device_memory: Option<u64>,
    /// Host memory for read-ahead buffers.
    pub host_memory: u64,
    /// Skip transparent bricks and blocks.
    pub skipping: bool,
    /// Classify through a table of this many entries per level.
    pub tf_table: Option<u32>,
    /// Levels added to every sample's wanted level (positive: coarser).
    pub bias: f32,
    /// Bytes of bricks uploaded per frame at most (the pinned level's
    /// first upload excepted).
    pub stream_bytes: u64,
    /// Reader threads per level.
    pub readers: usize,
    /// Requests one frame can list (more are counted as dropped and made
    /// again by the next frame).
    pub max_requests: usize,
    /// Shading normals: `Exact` central differences of the trilinear
    /// field, or `Filtered` (of the texture unit's samples: 6 reads for
    /// 48); `Auto` is filtered where the device filters the voxel format.
    /// Precomputed gradients need every brick in the pool: refused.
    pub gradient: crate::bricks::Gradient,
    /// Wait for the bricks a frame uploads to be read (`render`: each
    /// frame streams its whole budget). Without, a frame uploads only
    /// records the reader threads already hold and asks for the rest, so
    /// it never waits on the disk (the viewer).
    pub wait_for_reads: bool,
}

impl Default for LodOptions {
    fn default() -> Self {
        Self {
            device_memory: None,
            host_memory: 512 << 20,
            skipping: true,
            tf_table: Some(4096),
            bias: 0.0,
            stream_bytes: 64 << 20,
            readers: 2,
            max_requests: 1 << 16,
            gradient: crate::bricks::Gradient::Auto,
            wait_for_reads: true,
        }
    }
}

/// What one level-of-detail frame did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LodStats {
    /// Samples per level their data came from (finest first).
    pub levels_sampled: Vec<u64>,
    pub samples: u64,
    /// Samples whose wanted brick was missing (read from a coarser level).
    pub samples_fallback: u64,
    /// Bricks the frame's rays requested (distinct page entries).
    pub lod_requests: u64,
    /// Requests beyond the list's capacity (made again next frame).
    pub lod_requests_dropped: u64,
    /// Earlier requests this frame answered: uploads, transparent or
    /// constant bricks, and those the byte budget left for later.
    pub lod_uploads: usize,
    pub lod_classified: usize,
    pub lod_deferred: usize,
    pub lod_bytes_uploaded: u64,
    /// At most this many bytes of bricks are still wanted (the requests
    /// made, some of which turn out transparent or constant).
    pub lod_bytes_wanted: u64,
    pub lod_evicted: usize,
    /// The bias this frame sampled at (the option's plus whole levels
    /// added while the wanted set did not fit).
    pub lod_bias: f32,
    /// Samples per band (`M`) and the levels sampled.
    pub lod_band: u32,
    pub lod_levels: [u32; 2],
    /// The frame requested nothing: every sample read its wanted level.
    pub converged: bool,
    /// The wanted set did not fit the pool (the bias rises).
    pub lod_budget_limited: bool,
    pub resident: usize,
    pub pool_slots: usize,
    pub pool_bytes: u64,
    /// Device memory of the pool and the frame's buffers.
    pub device_bytes: u64,
    pub page_entries_written: usize,
    pub gpu_ms: Option<f64>,
    pub frame_ms: f64,
    pub interval_ms: f64,
    /// Host time before the submission: answering requests, reading and
    /// staging bricks, writing buffers, recording.
    pub submit_ms: f64,
    pub read_ms: f64,
    pub stage_ms: f64,
    #[serde(flatten)]
    pub host: crate::HostCounters,
}

/// Renders level-of-detail frames of one pyramid.
#[derive(Debug)]
pub struct LodRenderer {
    levels: Vec<Arc<dyn BrickSource>>,
    /// First page entry of each level, then the total.
    first: Vec<u32>,
    geometry: VolumeGeometry,
    format: VoxelFormat,
    options: LodOptions,
    pool: BrickPool,
    ring: StagingRing,
    readers: Vec<Readers>,
    cache: LodCache,
    buffers: gpu::Buffers,
    passes: gpu::Passes,
    targets: Option<gpu::Targets>,
    profiler: Option<Profiler>,
    /// Block-bit words per slot.
    words: u32,
    capacity: u32,
    /// The previous frame's requests, answered by the next.
    requests: Vec<Request>,
    /// The previous frame listed fewer requests than it made.
    clear_requests: bool,
    /// The transfer function the entries were classified under.
    classified_under: Option<TransferFunction>,
    /// The camera and size of the last frame (the bias is kept while it
    /// rests).
    last_view: Option<(Camera, u32, u32)>,
    extra_bias: u32,
    /// The pinned levels (this one and every coarser one) are in the pool.
    pinned: bool,
    /// The finest pinned level: the coarsest, and finer ones while their
    /// bricks with data take at most a sixteenth of the pool (a better
    /// first image, and coarse data that skips well).
    pinned_level: usize,
    /// The GPU state is unknown after a failed frame: start over.
    broken: bool,
    /// The frame being rendered (the cache's clock), counted here or, for
    /// render nodes, set by [`LodRenderer::set_frame`].
    frame_id: u64,
    shared_frames: bool,
    /// Targets made so far (their generation).
    targets_made: u64,
    last_finish: Option<Instant>,
}

impl LodRenderer {
    /// A renderer over `levels` (level 0 first, each half the resolution
    /// of the one before, bricked alike) placed by `geometry` (level 0's).
    pub fn new(
        device: &Device,
        levels: Vec<Arc<dyn BrickSource>>,
        geometry: VolumeGeometry,
        options: LodOptions,
    ) -> Result<Self> {
        let layout = *levels
            .first()
            .ok_or_else(|| Error::Unsupported("a level-of-detail render needs a level".into()))?
            .layout();
        check_levels(&levels, &layout, &geometry)?;
        let format = brick_format(layout.voxel);
        let mut options = options;
        options.gradient = match options.gradient {
            crate::bricks::Gradient::Precomputed => {
                return Err(Error::Unsupported(
                    "precomputed gradients need every brick in the pool; --lod auto shades with --gradient exact or filtered".into(),
                ))
            }
            crate::bricks::Gradient::Auto if device.supports_linear_filter(format.format) => {
                crate::bricks::Gradient::Filtered
            }
            crate::bricks::Gradient::Auto => crate::bricks::Gradient::Exact,
            g => g,
        };
        let budget = options
            .device_memory
            .unwrap_or(device.info().device_local_heap / 2);
        let pool = BrickPool::new(device, &layout, format, budget, false)?;
        let mut first = vec![0u32];
        for l in &levels {
            let n = u32::try_from(l.layout().tile_count())
                .ok()
                .and_then(|n| first.last().and_then(|&f| f.checked_add(n)))
                .ok_or_else(|| Error::Unsupported("too many tiles for one page table".into()))?;
            first.push(n);
        }
        let entries = u64::from(*first.last().unwrap_or(&0));
        let bpt = layout.blocks_per_tile();
        let words = (bpt * bpt * bpt).div_ceil(32).max(1);
        let capacity = (options.max_requests as u64).clamp(64, entries.max(64)) as u32;
        let sizes = gpu::Sizes {
            entries,
            slots: pool.capacity() as u64,
            words: u64::from(words),
            capacity: u64::from(capacity),
        };
        let buffers = gpu::Buffers::new(device, sizes)?;
        let passes = gpu::Passes::new(device)?;
        let record = (layout.record_voxels() * format.bytes) as u64;
        let chunks = (options.stream_bytes / record).clamp(16, 1 << 16) as usize;
        let ring = StagingRing::new(device, record, chunks)?;
        // Read-ahead buffers per level: a frame's uploads come mostly from
        // one or two levels, and a reader refills its buffers as they are
        // taken, so a few dozen keep the threads busy.
        let per_reader = (options.host_memory / levels.len() as u64 / layout.record_bytes() as u64)
            .clamp(4, 64) as usize;
        let readers = levels
            .iter()
            .map(|l| Readers::new(Arc::clone(l), options.readers, per_reader))
            .collect();
        let cache = LodCache::new(pool.capacity(), pool.per_atlas());
        let data = |l: usize| levels[l].ranges().data_tiles().len();
        let mut pinned_level = levels.len() - 1;
        let mut pinned_bricks = data(pinned_level);
        while pinned_level > 0 && pinned_bricks + data(pinned_level - 1) <= pool.capacity() / 16 {
            pinned_level -= 1;
            pinned_bricks += data(pinned_level);
        }
        let mut r = Self {
            levels,
            first,
            geometry,
            format,
            options,
            pool,
            ring,
            readers,
            cache,
            buffers,
            passes,
            targets: None,
            profiler: Profiler::new(device, 4)?,
            words,
            capacity,
            requests: Vec::new(),
            clear_requests: false,
            classified_under: None,
            last_view: None,
            extra_bias: 0,
            pinned: false,
            pinned_level,
            broken: true,
            frame_id: 0,
            shared_frames: false,
            targets_made: 0,
            last_finish: None,
        };
        r.start_over(device)?;
        Ok(r)
    }

    /// Forgets everything resident and classified (the GPU state too).
    fn start_over(&mut self, device: &Device) -> Result<()> {
        let capacity = self.capacity;
        let b = &self.buffers;
        device.submit("lod init", |cmd| {
            sync_after_previous(device, cmd);
            b.record_init(device, cmd, capacity);
            Ok(())
        })?;
        self.cache = LodCache::new(self.pool.capacity(), self.pool.per_atlas());
        self.requests.clear();
        self.clear_requests = false;
        self.classified_under = None;
        self.pinned = false;
        self.broken = false;
        Ok(())
    }

    /// Renders the next calls as frame `id` (render nodes: every run of a
    /// frame is one frame for the eviction clock, so a node's runs do not
    /// evict each other's bricks); from then on the caller sets the clock.
    pub fn set_frame(&mut self, id: u64) {
        self.shared_frames = true;
        self.frame_id = id;
    }

    /// Whole levels added to the bias while the wanted set does not fit.
    pub fn extra_bias(&self) -> u32 {
        self.extra_bias
    }

    /// Sets the added levels (render nodes share one bias, so a sample's
    /// level stays a function of its ray and distance on every node).
    pub fn set_extra_bias(&mut self, levels: u32) {
        self.extra_bias = levels;
    }

    /// The level count.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// Slots in the pool.
    pub fn pool_slots(&self) -> usize {
        self.pool.capacity()
    }

    /// The gradient mode in use (`Auto` resolved).
    pub fn gradient(&self) -> crate::bricks::Gradient {
        self.options.gradient
    }

    /// The finest level's bricks.
    pub fn layout(&self) -> &BrickLayout {
        self.levels[0].layout()
    }

    /// The last frame's requests as (level, tile index in the level).
    pub fn last_requests(&self) -> Vec<(usize, usize)> {
        self.requests
            .iter()
            .map(|r| Self::locate(&self.first, r.entry))
            .collect()
    }

    /// Every resident brick as (level, tile index in the level), pinned
    /// ones included.
    pub fn resident(&self) -> Vec<(usize, usize)> {
        self.cache
            .resident_entries()
            .map(|(e, _)| Self::locate(&self.first, e))
            .collect()
    }

    /// Bricks of the pinned levels in the pool.
    pub fn pinned(&self) -> usize {
        self.cache.pinned()
    }

    /// The pyramid's levels (level 0 first), as the renderer reads them.
    pub fn sources(&self) -> &[Arc<dyn BrickSource>] {
        &self.levels
    }

    /// The finest pinned level (every coarser one is pinned too).
    pub fn pinned_level(&self) -> usize {
        self.pinned_level
    }

    /// The level and the tile index (in that level's layout) of an entry.
    fn locate(first: &[u32], entry: u32) -> (usize, usize) {
        let l = first.partition_point(|&f| f <= entry).saturating_sub(1);
        (l, (entry - first[l]) as usize)
    }

    /// Destroys the renderer's GPU resources after all submitted work.
    pub fn destroy(self, device: &Device) -> Result<()> {
        device.wait_idle()?;
        self.passes.destroy(device);
        self.buffers.destroy(device);
        self.pool.release(device);
        self.ring.release(device);
        if let Some(t) = self.targets {
            t.release_after(device, device.last_submission());
        }
        if let Some(p) = self.profiler {
            p.destroy(device);
        }
        device.collect_garbage();
        Ok(())
    }
}

/// Refuses levels that are not one pyramid of scalar bricks over `geometry`.
fn check_levels(
    levels: &[Arc<dyn BrickSource>],
    layout: &BrickLayout,
    geometry: &VolumeGeometry,
) -> Result<()> {
    if levels.len() > MAX_LOD_LEVELS {
        return Err(Error::Unsupported(format!(
            "{} levels; a level-of-detail render samples at most {MAX_LOD_LEVELS}",
            levels.len()
        )));
    }
    if geometry.dims != layout.dims {
        return Err(Error::Unsupported(
            "geometry and level 0 disagree on the dimensions".into(),
        ));
    }
    if layout.voxel.channels() > 1 {
        return Err(Error::Unsupported(format!(
            "--lod auto renders scalar volumes; this one is {} (render it with --lod N)",
            layout.voxel
        )));
    }
    for (i, l) in levels.iter().enumerate().skip(1) {
        let (a, b) = (l.layout(), levels[i - 1].layout());
        let halved = (0..3).all(|k| a.dims[k] == b.dims[k].div_ceil(2));
        if a.tile != layout.tile || a.voxel != layout.voxel || !halved {
            return Err(Error::Unsupported(format!(
                "level {i} ({:?}, tile {}) is not level {} halved with the same bricks",
                a.dims,
                a.tile,
                i - 1
            )));
        }
    }
    Ok(())
}

/// The class of page `entry` (see [`LodRenderer::class_of`]).
fn class_of(
    levels: &[Arc<dyn BrickSource>],
    first: &[u32],
    format: &VoxelFormat,
    skipping: bool,
    entry: u32,
    classifier: Classifier<'_>,
) -> (TileClass, bool) {
    let (l, i) = LodRenderer::locate(first, entry);
    let ranges = levels[l].ranges();
    let t = ranges.layout().tile_at(i);
    let data = ranges.has_data(t);
    let class = crate::bricks::schedule::classify_tile(
        data,
        || ranges.grown_tile_now(t),
        classifier,
        skipping,
        RangeMeaning::Scalar,
    );
    let texel = match class {
        TileClass::Constant(v) => TileClass::Constant((v - format.bias) / format.scale),
        c => c,
    };
    (texel, data)
}

/// One bit per 8³ block of tile `t` of `level` (x fastest), set when its
/// grown range is transparent: the slot's words.
fn block_bits(
    source: &dyn BrickSource,
    t: [u32; 3],
    classifier: Classifier<'_>,
    words: usize,
) -> Vec<u32> {
    let ranges = source.ranges();
    let bpt = ranges.layout().blocks_per_tile();
    let g = ranges.block_grid();
    let mut bits = vec![0u32; words];
    for z in 0..bpt {
        for y in 0..bpt {
            for x in 0..bpt {
                let b = [t[0] * bpt + x, t[1] * bpt + y, t[2] * bpt + z];
                if (0..3).any(|a| b[a] >= g[a]) {
                    continue;
                }
                if classifier.transparent(ranges.grown_block_now(b)) {
                    let i = ((z * bpt + y) * bpt + x) as usize;
                    bits[i / 32] |= 1 << (i % 32);
                }
            }
        }
    }
    bits
}

/// The TF tables of levels `0..levels` (each with its step's opacity
/// correction), one after another.
fn level_tables(tf: &TransferFunction, n: u32, exponent0: f32, levels: usize) -> Vec<TfTable> {
    (0..levels)
        .map(|l| TfTable::new(tf, n, exponent0 * (1u64 << l) as f32))
        .collect()
}

/// Orders a new submission's transfers after everything submitted before.
fn sync_after_previous(device: &Device, cmd: ash::vk::CommandBuffer) {
    crate::sync::memory(
        device,
        cmd,
        crate::sync::PREVIOUS_FRAME,
        crate::sync::TRANSFER_WRITE,
    );
}
