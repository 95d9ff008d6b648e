//! What a GPU-traced frame leaves for the next one: its device buffers,
//! the descriptor sets bound to them and the queue readback (reused by a
//! frame of the same sizes and march variant, so an orbit allocates and
//! binds nothing per frame), and the cell pool's contents — which cell's
//! voxels each pool slot holds — so a cell fetched again (the schedule
//! counts it a fetch, as the CPU tracer does) whose voxels are still in
//! its slot is not uploaded again, and a GPU-scheduled frame whose cells
//! all fit the pool does not stop for the host at all after the first.
//!
//! Held between frames by [`GpuWalker`](super::GpuWalker); released when
//! a frame does not match, when a frame fails (the pool's contents are not
//! known then), on [`GpuWalker::forget`](super::GpuWalker::forget) and on
//! destroy.

use super::buffers::Buffers;
use super::{Walk, BINDINGS};
use crate::device::Device;
use crate::memory::Buffer;
use crate::trace::cells::{CellRegions, Region, Slots};
use crate::trace::scene::SceneJob;
use ash::vk;
use flexblock_partition::BrickSource;
use std::sync::Arc;

/// A frame's device state, kept for the next.
pub(super) struct Kept {
    /// The buffers' names and sizes and the march variant: the key.
    pub sizes: [(&'static str, u64); BINDINGS],
    pub variant: Walk,
    pub buffers: Buffers,
    pub dpool: vk::DescriptorPool,
    pub sets: Vec<vk::DescriptorSet>,
    pub readback: Buffer,
    /// Whose voxels the cell pool (binding 19) holds, and where.
    pub cells: Option<KeptCells>,
    /// Scheduler iterations the last GPU-scheduled frame ran (sizes the
    /// next frame's first submission).
    pub iterations: u32,
}

/// The cell pool's contents: the volumes and regions they were cut from,
/// and the cell each slot holds.
pub(super) struct KeptCells {
    sources: Vec<Arc<dyn BrickSource>>,
    regions: Vec<Vec<Region>>,
    slot_voxels: Vec<u64>,
    capacity: usize,
    pub slots: Slots,
}

impl KeptCells {
    /// Empty slots for `scene`'s volumes cut into `regions`, `capacity`
    /// cells resident.
    pub fn new(scene: &SceneJob, regions: &CellRegions, capacity: usize) -> Self {
        Self {
            sources: scene.sources.clone(),
            regions: regions.regions.clone(),
            slot_voxels: regions.slot_voxels.clone(),
            capacity,
            slots: Slots::new(capacity),
        }
    }

    /// Whether these slots hold voxels of `scene`'s volumes cut into
    /// `regions` (the same volume objects, not merely equal ones).
    pub fn holds(&self, scene: &SceneJob, regions: &CellRegions, capacity: usize) -> bool {
        self.capacity == capacity
            && self.sources.len() == scene.sources.len()
            && self
                .sources
                .iter()
                .zip(&scene.sources)
                .all(|(a, b)| Arc::ptr_eq(a, b))
            && self.regions == regions.regions
            && self.slot_voxels == regions.slot_voxels
    }
}

impl std::fmt::Debug for Kept {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Kept")
            .field("variant", &self.variant)
            .field("bytes", &self.sizes.iter().map(|s| s.1).sum::<u64>())
            .field(
                "cells",
                &self.cells.as_ref().map(|c| c.slots.held().to_vec()),
            )
            .finish_non_exhaustive()
    }
}

impl Kept {
    /// Whether a frame of `sizes` running `variant` can reuse this state.
    pub fn fits(&self, sizes: &[(&'static str, u64); BINDINGS], variant: Walk) -> bool {
        self.sizes == *sizes && self.variant == variant
    }

    /// Frees everything once the work submitted so far completes.
    pub fn release(self, device: &Device) {
        let last = device.last_submission();
        self.buffers.release(device);
        device.release_buffer_after(self.readback, last);
        device.release_descriptor_pool_after(self.dpool, last);
    }
}
