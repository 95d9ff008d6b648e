//! What a [`super::BrickRenderer`] is asked to do and what it reports: the
//! accuracy knobs, memory budgets and skipping, and one frame's figures
//! (docs/algorithms.md §12).

/// How shading normals are computed (an accuracy-for-time knob).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Gradient {
    /// Central differences of the exact trilinear field (48 texel fetches).
    #[default]
    Exact,
    /// `Precomputed` when the pool, gradients included, holds every brick
    /// with data (so each brick's gradients are computed once), else
    /// `Exact`; decided when the renderer is created.
    Auto,
    /// Central differences of hardware-filtered samples (6 fetches).
    Filtered,
    /// Per-voxel central differences computed on the GPU after upload into
    /// an RGBA16F atlas (8 bytes per voxel of pool memory), filtered in
    /// the shader from 8 fetched texels per shaded sample (the sampler's
    /// weights would depend on the atlas's extent).
    Precomputed,
}

/// Where the opacity of a colour volume (rgb8, rgba8) comes from; its
/// colour always comes from the data.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum ColourOpacity {
    /// The transfer function's opacity over the luminance.
    #[default]
    Luminance,
    /// The data's alpha channel, as opacity per reference length.
    Alpha,
}

/// How a [`super::BrickRenderer`] uses memory, skips and classifies.
#[derive(Clone, Copy, Debug)]
pub struct BrickOptions {
    /// Device memory for the pool (`None`: half the device-local heap).
    pub device_memory: Option<u64>,
    /// Host memory for read-ahead buffers and the staging ring.
    pub host_memory: u64,
    /// Empty-space skipping (tiles and 8³ blocks); off samples everything.
    pub skipping: bool,
    /// Reader threads.
    pub readers: usize,
    pub gradient: Gradient,
    /// Classify through a per-frame table of this many entries (opacity
    /// correction baked in) instead of the exact transfer function.
    pub tf_table: Option<u32>,
    /// Colour volumes only.
    pub colour_opacity: ColourOpacity,
    /// Odd frames run back to front, so each frame begins with the bricks
    /// the previous one ended with: pool hits across frames when the pool
    /// is smaller than the visible set. Back-to-front frames cannot stop
    /// rays early (set the early-termination threshold to 1 for frames
    /// that agree).
    pub alternate: bool,
    /// At most this many new bricks per frame when the pool holds the
    /// view (the rest come in later frames, see `FrameStats::tiles_deferred`);
    /// `None` streams every brick a frame needs before it finishes. The
    /// viewer sets it so streaming never stalls the window.
    pub upload_cap: Option<usize>,
}

impl Default for BrickOptions {
    fn default() -> Self {
        Self {
            device_memory: None,
            host_memory: 256 << 20,
            skipping: true,
            readers: 2,
            gradient: Gradient::Exact,
            tf_table: None,
            colour_opacity: ColourOpacity::Luminance,
            alternate: false,
            upload_cap: None,
        }
    }
}

/// What one frame did: its tiles, uploads, passes, times and round trips.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct FrameStats {
    pub tiles_total: usize,
    pub tiles_with_data: usize,
    /// Tiles whose box projects into the image (any class).
    pub tiles_visible: usize,
    pub tiles_skipped: usize,
    pub tiles_constant: usize,
    /// Tiles sampled from bricks this frame.
    pub tiles_bricked: usize,
    /// Tiles with data this frame skipped because `upload_cap` new bricks
    /// were already streamed (the image is incomplete until this is 0).
    pub tiles_deferred: usize,
    pub uploaded: usize,
    /// Host time `submit` waited for the frame two frames back to release
    /// its frame-in-flight buffers (0 while frames are finished in time).
    pub frame_wait_ms: f64,
    /// The uploads went to the upload lane (`UploadQueue`), not inline in
    /// the passes' submissions; their GPU time is then not measured
    /// (`upload_gpu_ms` is 0).
    pub upload_lane: bool,
    /// Batches left out by the host because no live ray reached their
    /// screen rectangle two passes before (bricks behind opaque matter;
    /// decided only when those bits were already back, never waited for),
    /// and the uploads that saved.
    pub batches_left_out: usize,
    pub uploads_left_out: usize,
    /// Passes whose ray cast the GPU left off (0 groups): the liveness
    /// after the pass before found no live ray in their rectangle.
    pub batches_skipped_on_gpu: usize,
    pub evicted: usize,
    pub resident_hits: usize,
    pub bytes_uploaded: u64,
    pub passes: usize,
    pub pool_slots: usize,
    pub pool_bytes: u64,
    /// Atlas images the pool is split into (one per allocation the device
    /// allows, up to 8; `FLEXBLOCK_MAX_ALLOCATION` lowers the cap).
    pub pool_atlases: usize,
    /// GPU time of each ray-cast pass (the last finishes constant tiles).
    pub pass_ms: Vec<f64>,
    /// GPU time of the buffer→atlas copies, all passes.
    pub upload_gpu_ms: f64,
    /// GPU time of the gradient precomputation, all passes.
    pub gradient_gpu_ms: f64,
    /// All of the frame's GPU time (ray casts, copies, gradients, liveness).
    pub gpu_ms: Option<f64>,
    /// Wall time from `submit` to the image on the host (the frame's
    /// latency: with frames pipelined it includes the GPU finishing the
    /// frame before it).
    pub frame_ms: f64,
    /// Wall time from the later of this frame's `submit` and the previous
    /// frame's image on the host, to this frame's image on the host: the
    /// steady-state frame time of an orbit (equal to `frame_ms` when frames
    /// are not pipelined).
    pub interval_ms: f64,
    /// Wall time `submit` took: planning, host buffers, reading and
    /// staging bricks, recording (and any wait for staging or the GPU two
    /// passes back, counted again in `staging_wait_ms`).
    pub submit_ms: f64,
    /// Host time reading records (summed over reader threads).
    pub read_ms: f64,
    /// Host time waiting for records and converting them into staging
    /// (waits for the GPU to free staging excluded).
    pub stage_ms: f64,
    /// Host time waiting for the GPU: to free staging chunks, and to keep
    /// the host at most two passes ahead.
    pub staging_wait_ms: f64,
    /// Bytes read from the source per second of reader time.
    pub read_gbps: f64,
    /// Bytes uploaded per second of frame time spent staging.
    pub store_to_slot_gbps: f64,
    pub samples: u64,
    /// Iterations of the rays' loop (the ray caster's own count): jumps
    /// over skipped space and runs of samples.
    pub lookups: u64,
    /// The gradient mode used (`auto` resolved) and the TF table's entries
    /// (0: the exact transfer function).
    pub gradient: Gradient,
    pub tf_table: u32,
    /// The frame ran back to front (alternation).
    pub back_to_front: bool,
    /// Rays that met a tile of an earlier pass (must be 0).
    pub earlier_pass_hits: u32,
    /// The frame's descriptor pools: what each holds and what the frame
    /// took (sized from the frame's plan, so one pool that fits).
    pub descriptor_pools: Vec<super::descriptors::PoolUsage>,
    /// Bytes of page tables the frame wrote: a header per pass and one
    /// table over the tiles, O(tiles + passes).
    pub page_table_bytes: u64,
    /// The frame's submissions and host waits (in `submit` and `finish`;
    /// `--json` has them at the top level of `stats`).
    #[serde(flatten)]
    pub host: crate::HostCounters,
}
