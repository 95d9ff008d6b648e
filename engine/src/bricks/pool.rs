//! The device brick pool (docs/algorithms.md §12): slots of one size, `(P + 4)³`
//! texels, in one 3D atlas laid out as a grid of slots within
//! `maxImageDimension3D` and `maxMemoryAllocationSize`, under a budget
//! (`--device-memory`). [`Residency`] maps tiles to slots across frames and
//! evicts by Belady over the rest of this frame and the predicted next
//! frame (a pool smaller than the visible set makes every frame a cyclic
//! scan, on which LRU never hits).

use crate::conv::VoxelFormat;
use crate::device::{Device, Submission};
use crate::error::{Error, Result};
use crate::memory::{GpuImage, ImageDesc};
use crate::Wait;
use ash::vk;
use flexblock_partition::BrickLayout;
use std::collections::HashMap;

/// Which tile each slot holds and where each resident tile is.
#[derive(Clone, Debug)]
pub struct Residency {
    slots: Vec<Option<usize>>,
    of_tile: HashMap<usize, u32>,
}

/// The slots of one batch, and what it cost.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Assignment {
    /// `(tile, slot)` for every tile of the batch, in batch order.
    pub slots: Vec<(usize, u32)>,
    /// Tiles that must be uploaded (not resident before), with their slot.
    pub uploads: Vec<(usize, u32)>,
    /// Resident tiles evicted to make room.
    pub evicted: usize,
}

impl Residency {
    /// An empty pool of `capacity` slots.
    pub fn new(capacity: usize) -> Self {
        Self {
            slots: vec![None; capacity],
            of_tile: HashMap::new(),
        }
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// The slot holding `tile`, if resident.
    pub fn slot_of(&self, tile: usize) -> Option<u32> {
        self.of_tile.get(&tile).copied()
    }

    /// Makes every tile of `batch` (at most `capacity`, no repeats)
    /// resident. Free slots are used first; then the resident tile outside
    /// the batch whose `next_use` is farthest is evicted (Belady);
    /// `next_use` returns `u64::MAX` for a tile not needed again.
    pub fn assign(
        &mut self,
        batch: &[usize],
        next_use: impl Fn(usize) -> u64,
    ) -> Result<Assignment> {
        if batch.len() > self.slots.len() {
            return Err(Error::Unsupported(format!(
                "a batch of {} bricks does not fit a pool of {} slots",
                batch.len(),
                self.slots.len()
            )));
        }
        let mut out = Assignment::default();
        let in_batch: std::collections::HashSet<usize> = batch.iter().copied().collect();
        // Victims: free slots first, then resident tiles outside the batch,
        // farthest next use first.
        let mut free: Vec<u32> = (0..self.slots.len() as u32)
            .filter(|&s| self.slots[s as usize].is_none())
            .rev()
            .collect();
        let mut victims: Vec<(u64, u32)> = self
            .slots
            .iter()
            .enumerate()
            .filter_map(|(s, t)| {
                t.filter(|t| !in_batch.contains(t))
                    .map(|t| (next_use(t), s as u32))
            })
            .collect();
        victims.sort_unstable_by_key(|&(n, s)| (std::cmp::Reverse(n), s));
        let mut victims = victims.into_iter();
        for &tile in batch {
            if let Some(s) = self.slot_of(tile) {
                out.slots.push((tile, s));
                continue;
            }
            let slot = match free.pop() {
                Some(s) => s,
                None => {
                    let (_, s) = victims.next().ok_or_else(|| {
                        Error::Unsupported(
                            "brick pool: no slot to evict (repeated tile in a batch?)".into(),
                        )
                    })?;
                    if let Some(old) = self.slots[s as usize].take() {
                        self.of_tile.remove(&old);
                    }
                    out.evicted += 1;
                    s
                }
            };
            self.slots[slot as usize] = Some(tile);
            self.of_tile.insert(tile, slot);
            out.slots.push((tile, slot));
            out.uploads.push((tile, slot));
        }
        Ok(out)
    }

    /// Slots for every batch of `plan` (over `tiles` tiles), in order, by
    /// Belady over the rest of this frame and the next, predicted to repeat
    /// this one (or, `alternate`, to run the other way); and each tile's
    /// batch (`usize::MAX`: none).
    pub fn assign_plan(
        &mut self,
        plan: &super::schedule::FramePlan,
        tiles: usize,
        alternate: bool,
    ) -> Result<(Vec<Assignment>, Vec<usize>)> {
        let mut pos = vec![u64::MAX; tiles];
        for (i, &t) in plan.order.iter().enumerate() {
            pos[t] = i as u64;
        }
        let n = plan.order.len() as u64;
        let mut batch_of = vec![usize::MAX; tiles];
        let mut assignments = Vec::with_capacity(plan.batches.len());
        for (b, range) in plan.batches.iter().enumerate() {
            let batch = &plan.order[range.clone()];
            batch.iter().for_each(|&t| batch_of[t] = b);
            let end = range.end as u64;
            assignments.push(self.assign(batch, |t| match pos[t] {
                u64::MAX => u64::MAX,
                p if p >= end => p,
                // Used: next in the next frame, which runs the other way
                // when frames alternate.
                p if alternate => n + (n - 1 - p),
                p => n + p,
            })?);
        }
        Ok((assignments, batch_of))
    }

    /// Forgets `tile` (its slot becomes free): its upload was left out.
    pub fn forget(&mut self, tile: usize) {
        if let Some(s) = self.of_tile.remove(&tile) {
            self.slots[s as usize] = None;
        }
    }

    /// Forgets every resident tile (e.g. when the source changes).
    pub fn clear(&mut self) {
        self.slots.iter_mut().for_each(|s| *s = None);
        self.of_tile.clear();
    }
}

/// Most atlas images a pool holds: each is bound on its own and chosen
/// by a switch on a page entry's atlas bits (`page::ATLAS_SHIFT`).
pub const MAX_ATLASES: usize = 8;

/// Slots of one atlas at most (a page entry's slot-in-atlas bits).
const MAX_ATLAS_SLOTS: u64 = 1 << flexblock_shaders::page::ATLAS_SHIFT;

/// The atlases and their slot grid. One atlas is capped by the device's
/// largest allocation (`maxMemoryAllocationSize`, about 4 GiB on many
/// drivers) and its 3D texture size: a budget beyond it gets further
/// atlases of the same grid, up to [`MAX_ATLASES`]. Slot `s` lives in
/// atlas `s / per_atlas` at its slot `s % per_atlas`.
#[derive(Debug)]
pub struct BrickPool {
    pub atlases: Vec<GpuImage>,
    /// Per-voxel gradients (RGBA16F, same slot grid), one per atlas, when
    /// they are precomputed (else empty).
    pub gradients: Vec<GpuImage>,
    /// Slots per axis of each atlas.
    pub grid: [u32; 3],
    /// Texels per slot side.
    pub side: u32,
    pub format: VoxelFormat,
    pub residency: Residency,
    /// Per slot: the submission that last sampled it (or laid the atlas
    /// out), which an upload lane's copy into the slot waits for.
    pub read_by: Vec<Submission>,
    /// Bytes of device memory the atlases hold.
    pub bytes: u64,
}

impl BrickPool {
    /// The slot grid for `budget` bytes of slots of `side³ × bytes_per_texel`
    /// under `max_dim` texels per side and `max_alloc` bytes: as many slots
    /// as fit, x then y then z. Errors name the flag when not one fits.
    pub fn plan(
        side: u32,
        texel_bytes: usize,
        budget: u64,
        max_dim: u32,
        max_alloc: u64,
    ) -> Result<[u32; 3]> {
        Self::plan_capped(side, texel_bytes, budget, max_dim, max_alloc, u64::MAX)
    }

    fn plan_capped(
        side: u32,
        texel_bytes: usize,
        budget: u64,
        max_dim: u32,
        max_alloc: u64,
        most: u64,
    ) -> Result<[u32; 3]> {
        let slot = u64::from(side).pow(3) * texel_bytes as u64;
        let per_axis = u64::from(max_dim / side.max(1));
        let cap = (budget.min(max_alloc) / slot)
            .min(per_axis.pow(3))
            .min(most)
            .min(MAX_ATLAS_SLOTS);
        if cap == 0 {
            return Err(Error::Unsupported(format!(
                "--device-memory {budget} bytes is below one brick slot of {side}³ texels ({slot} bytes){}",
                if per_axis == 0 { "; the slot exceeds the device's 3D texture limit" } else { "" }
            )));
        }
        let a = cap.min(per_axis);
        let b = (cap / a).min(per_axis);
        let c = (cap / (a * b)).min(per_axis);
        Ok([a as u32, b as u32, c as u32])
    }

    /// Creates a pool for `layout`'s bricks in `format` within `budget`
    /// bytes; with `gradients`, a gradient atlas shares the budget.
    pub fn new(
        device: &Device,
        layout: &BrickLayout,
        format: VoxelFormat,
        budget: u64,
        gradients: bool,
    ) -> Result<Self> {
        let side = layout.record_side();
        let info = device.info();
        let desc = |grid: [u32; 3]| ImageDesc {
            extent: grid.map(|g| g * side),
            format: format.format,
            usage: vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST,
            ty: vk::ImageType::TYPE_3D,
        };
        let grad_desc = |grid: [u32; 3]| ImageDesc {
            extent: grid.map(|g| g * side),
            format: vk::Format::R16G16B16A16_SFLOAT,
            usage: vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::STORAGE,
            ty: vk::ImageType::TYPE_3D,
        };
        let texel_bytes = format.bytes + if gradients { 8 } else { 0 };
        // The driver's tiling may need more than the texels: shrink the
        // grid until one atlas's real size (with its gradient atlas) fits
        // the budget and one allocation.
        let limit = budget.min(info.max_allocation);
        let mut most = u64::MAX;
        let (grid, size) = loop {
            let grid = Self::plan_capped(
                side,
                texel_bytes,
                budget,
                info.max_image_dimension_3d,
                info.max_allocation,
                most,
            )?;
            let image = device.image_memory_size(&desc(grid))?;
            let grads = match gradients {
                true => device.image_memory_size(&grad_desc(grid))?,
                false => 0,
            };
            if image.max(grads) <= limit && image + grads <= budget {
                break (grid, image + grads);
            }
            let n = grid.iter().map(|&g| u64::from(g)).product::<u64>();
            if n == 1 {
                return Err(Error::Unsupported(format!(
                    "--device-memory {budget} bytes is below one brick slot: a {side}³ slot takes {size} bytes on {name}",
                    size = image + grads,
                    name = info.name
                )));
            }
            most = (n * limit / (image + grads).max(1)).min(n - 1);
        };
        let count = (budget / size).clamp(1, MAX_ATLASES as u64) as usize;
        let mut atlases = Vec::with_capacity(count);
        let mut grads = Vec::new();
        let made = (|| -> Result<()> {
            crate::fault::at_pool()?;
            for i in 0..count {
                atlases.push(
                    device
                        .create_image_for_uploads(&format!("brick pool atlas {i}"), desc(grid))?,
                );
                if gradients {
                    grads.push(
                        device.create_image(&format!("gradient atlas {i}"), grad_desc(grid))?,
                    );
                }
            }
            Ok(())
        })();
        let free = |atlases: Vec<GpuImage>, grads: Vec<GpuImage>| {
            for i in atlases.into_iter().chain(grads) {
                device.destroy_image(i);
            }
        };
        if let Err(e) = made {
            free(atlases, grads);
            if e.is_out_of_memory() {
                return Err(Error::Unsupported(format!(
                    "the brick pool: {budget} bytes of device memory (--device-memory) could not be allocated on {} ({e}): lower --device-memory",
                    info.name
                )));
            }
            return Err(e);
        }
        let bytes = atlases
            .iter()
            .chain(&grads)
            .map(|i| i.allocation.size())
            .sum();
        let capacity = count * grid.iter().map(|&g| g as usize).product::<usize>();
        // One layout for the atlases' whole life: copies and sampling both
        // work in GENERAL, so no per-upload layout transitions are needed.
        let sub = device.submit("brick pool layout", |cmd| {
            for image in atlases.iter().chain(&grads) {
                device.transition(
                    cmd,
                    image.raw,
                    vk::ImageLayout::UNDEFINED,
                    vk::ImageLayout::GENERAL,
                );
            }
            Ok(())
        });
        let laid_out = match sub.and_then(|s| device.wait(s, Wait::Setup).map(|()| s)) {
            Ok(s) => s,
            Err(e) => {
                free(atlases, grads);
                return Err(e);
            }
        };
        Ok(Self {
            atlases,
            gradients: grads,
            grid,
            side,
            format,
            residency: Residency::new(capacity),
            read_by: vec![laid_out; capacity],
            bytes,
        })
    }

    /// Slots in one atlas.
    pub fn per_atlas(&self) -> u32 {
        self.grid.iter().product()
    }

    /// The atlas that holds `slot`.
    pub fn atlas_of(&self, slot: u32) -> usize {
        (slot / self.per_atlas()) as usize
    }

    /// `slot` as a page entry and the gradient pass name it: its atlas in
    /// the bits from `page::ATLAS_SHIFT` up, its slot in that atlas below.
    pub fn encoded(&self, slot: u32) -> u32 {
        let per = self.per_atlas();
        ((slot / per) << flexblock_shaders::page::ATLAS_SHIFT) | (slot % per)
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.residency.capacity()
    }

    /// Device memory an atlas of `slots` slots (in one row, as the pool
    /// lays them out first) of `layout`'s bricks in `format` takes on
    /// `device`, tiling included: the `--device-memory` that holds them.
    pub fn budget_for(
        device: &Device,
        layout: &BrickLayout,
        format: VoxelFormat,
        slots: u32,
    ) -> Result<u64> {
        let side = layout.record_side();
        device.image_memory_size(&ImageDesc {
            extent: [side * slots, side, side],
            format: format.format,
            usage: vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST,
            ty: vk::ImageType::TYPE_3D,
        })
    }

    /// Texel origin of `slot` in its atlas ([`Self::atlas_of`]).
    pub fn slot_origin(&self, slot: u32) -> [u32; 3] {
        let [a, b, _] = self.grid;
        let local = slot % self.per_atlas();
        [local % a, local / a % b, local / (a * b)].map(|v| v * self.side)
    }

    /// The copy of a staged brick at byte `offset` into `slot`, and the
    /// atlas that holds the slot.
    pub fn slot_copy(&self, slot: u32, offset: u64) -> (usize, vk::BufferImageCopy) {
        let (o, side) = (self.slot_origin(slot), self.side);
        (
            self.atlas_of(slot),
            vk::BufferImageCopy::default()
                .buffer_offset(offset)
                .image_subresource(crate::memory::color_layers())
                .image_offset(vk::Offset3D {
                    x: o[0] as i32,
                    y: o[1] as i32,
                    z: o[2] as i32,
                })
                .image_extent(vk::Extent3D {
                    width: side,
                    height: side,
                    depth: side,
                }),
        )
    }

    /// Releases the atlas once all submitted work has completed.
    pub fn release(self, device: &Device) {
        let after = device.last_submission();
        for i in self.atlases.into_iter().chain(self.gradients) {
            device.release_image_after(i, after);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_fits_budget_and_limits() {
        let g = BrickPool::plan(20, 1, 8000 * 10, 4096, u64::MAX).expect("plan");
        assert_eq!(g.iter().product::<u32>(), 10);
        let g = BrickPool::plan(68, 1, 1 << 31, 4096, 1 << 31).expect("plan");
        assert!(g.iter().all(|&v| v * 68 <= 4096));
        assert!(u64::from(g.iter().product::<u32>()) * 68u64.pow(3) <= 1 << 31);
        let e = BrickPool::plan(68, 1, 1000, 4096, u64::MAX).expect_err("below one slot");
        assert!(e.to_string().contains("--device-memory"), "{e}");
    }

    /// Belady with a two-frame horizon against the textbook Belady (full
    /// look-ahead over the whole access sequence), on a cyclic scan of 6
    /// tiles through 4 slots: the same misses, and far fewer than LRU's
    /// (which misses every access of a cyclic scan).
    #[test]
    fn belady_keeps_what_is_needed_soonest() {
        let (n, cap, frames) = (6usize, 4usize, 5usize);
        let seq: Vec<usize> = (0..frames * n).map(|i| i % n).collect();
        let mut oracle: Vec<usize> = Vec::new();
        let mut oracle_misses = 0;
        for (i, &t) in seq.iter().enumerate() {
            if oracle.contains(&t) {
                continue;
            }
            oracle_misses += 1;
            if oracle.len() == cap {
                let next = |x: usize| {
                    seq[i + 1..]
                        .iter()
                        .position(|&s| s == x)
                        .unwrap_or(usize::MAX)
                };
                let far = (0..cap).max_by_key(|&j| next(oracle[j])).unwrap_or(0);
                oracle.remove(far);
            }
            oracle.push(t);
        }
        let mut r = Residency::new(cap);
        let mut misses = 0;
        for (i, &t) in seq.iter().enumerate() {
            let k = i % n;
            let a = r
                .assign(&[t], |x| if x > k { x as u64 } else { (n + x) as u64 })
                .expect("assign");
            misses += a.uploads.len();
        }
        assert_eq!(misses, oracle_misses);
        assert!(
            2 * misses <= seq.len(),
            "{misses} misses; LRU misses all {}",
            seq.len()
        );
        assert!(
            r.assign(&[0, 1, 2, 3, 4], |_| 0).is_err(),
            "a batch larger than the pool"
        );
    }
}
