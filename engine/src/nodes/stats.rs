//! What a frame over render nodes cost: per node, per image, in all.

use crate::composite::CompositeStats;

/// One node's share of a frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct NodeStats {
    /// Images it produced (runs on screen).
    pub images: usize,
    /// Its runs' GPU time (timestamps), ms.
    pub gpu_ms: f64,
    /// Host time of its runs, ms.
    pub wall_ms: f64,
    /// Ray-cast passes over its runs.
    pub passes: usize,
    pub uploaded: usize,
    pub bytes_uploaded: u64,
    pub samples: u64,
    /// Cells assigned to it.
    pub cells: usize,
}

/// What a frame over render nodes cost.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct NodeFrameStats {
    pub nodes: Vec<NodeStats>,
    /// Images composited.
    pub images: usize,
    pub composite: CompositeStats,
    /// Sum of every node's GPU time and the compositing (measured, one
    /// device, one node after another), ms.
    pub serial_gpu_ms: f64,
    /// Computed: the slowest node's GPU time plus the compositing critical
    /// path, as if every node had its own device, ms.
    pub parallel_gpu_ms: f64,
    /// Host time of the whole frame, ms.
    pub frame_ms: f64,
    /// Bytes of data tiles that more than one node uploads (each extra
    /// node counted), for the whole volume.
    pub duplicated_bytes: u64,
    /// Every image, in composite order.
    pub runs: Vec<RunStats>,
    /// The nodes took turns on one pool (their shares were too small).
    pub turns: bool,
    /// Brick grouping: bytes of data tiles whose node changed since the
    /// previous frame (the orbit crossed a view octant).
    pub reassigned_bytes: u64,
    /// The frame's submissions and host waits, every node and the
    /// compositing together (at the top level of `--json`'s `stats`).
    #[serde(flatten)]
    pub host: crate::HostCounters,
}

/// One node image (a run of a node's cells) of a frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RunStats {
    pub node: u32,
    /// The run's cells (tree cell indices), front to back.
    pub cells: Vec<u32>,
    /// GPU time of its passes, ms.
    pub gpu_ms: f64,
    /// Pixels of its screen rectangle.
    pub pixels: u64,
    /// Samples its rays took (the ray caster's own count).
    pub samples: u64,
    /// Iterations of its rays' loop (the ray caster's own count).
    pub lookups: u64,
}
