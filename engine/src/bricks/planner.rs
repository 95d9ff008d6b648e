//! Planning one frame on the host, before a buffer is written or a command
//! recorded: the frame's checks, tile classes under the transfer function,
//! tiles out of view dropped, a region's cut, the visibility-ordered
//! batches, pool slots for every batch, and each pass's screen rectangle
//! and gradient slot list ([`PlannedFrame`]).

use super::options::{ColourOpacity, FrameStats};
use super::pool::Assignment;
use super::region::{Overlap, Region};
use super::renderer::{BrickRenderer, FRAMES_IN_FLIGHT};
use super::schedule::{
    classify, Classifier, FramePlan, RangeMeaning, TfTable, TileClass, Viewpoint,
};
use super::screen::{box_rect, intersect, tile_world_box, union};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::renderer::Frame;
use flexblock_raytrace::{Filter, RayGenerator};

/// Everything decided about one frame on the host.
#[derive(Debug)]
pub(super) struct PlannedFrame<'r> {
    /// The transfer function's table (when the options ask for one).
    pub table: Option<TfTable>,
    pub plan: FramePlan,
    /// Per tile: cut by the region's faces (its samples test the region).
    pub cut: Vec<bool>,
    pub region: Option<&'r Region>,
    /// The screen rectangle every pass stays within.
    pub region_rect: [u32; 4],
    /// The frame runs back to front (alternation).
    pub reverse: bool,
    /// Pool slots of every batch.
    pub assignments: Vec<Assignment>,
    /// Per tile: its batch (`usize::MAX`: none).
    pub batch_of: Vec<usize>,
    /// Each pass's screen rectangle (the last: the final pass's).
    pub rects: Vec<[u32; 4]>,
    /// Per pass: the byte offset (aligned for a storage-buffer binding)
    /// and the slots of the bricks it uploads, whose gradients it computes.
    pub grad_lists: Vec<(u64, Vec<u32>)>,
    pub stats: FrameStats,
}

impl BrickRenderer {
    /// What this volume's block ranges mean for skipping.
    pub(super) fn range_meaning(&self) -> RangeMeaning {
        match (
            self.layout.voxel.channels() > 1,
            self.options.colour_opacity,
        ) {
            (false, _) => RangeMeaning::Scalar,
            (true, ColourOpacity::Luminance) => RangeMeaning::Luminance,
            (true, ColourOpacity::Alpha) => RangeMeaning::Alpha,
        }
    }

    /// Refuses a frame this renderer cannot take now (bad settings, a
    /// filter the device lacks, every frame-in-flight slot taken, another
    /// size while frames are pending) before anything is planned or
    /// assigned: a refused frame leaves the pool and the readers as they
    /// were. A region render takes a frame-in-flight slot too.
    pub(super) fn check_frame(&self, device: &Device, frame: &Frame<'_>) -> Result<()> {
        let s = &frame.settings;
        s.validate()?;
        s.check_range(&self.geometry, frame.camera.eye)?;
        frame.tf.validate()?;
        if s.filter == Filter::Hardware && !device.supports_linear_filter(self.format.format) {
            return Err(Error::Unsupported(format!(
                "hardware filtering of {:?} is not supported on {}; use exact filtering",
                self.format.format,
                device.info().name
            )));
        }
        let (w, h) = (frame.width, frame.height);
        if self.pending >= FRAMES_IN_FLIGHT {
            return Err(Error::Unsupported(format!(
                "{FRAMES_IN_FLIGHT} frames are already pending: finish one first"
            )));
        }
        if self.pending > 0 && self.targets.as_ref().is_some_and(|t| t.size != (w, h)) {
            return Err(Error::Unsupported(format!(
                "a {w}x{h} frame was submitted while {} frame(s) of another size are pending: finish them first",
                self.pending
            )));
        }
        Ok(())
    }

    /// Plans `frame` (of `region` only, when given); `None` when the
    /// region projects off screen. Assigns pool slots and asks the readers
    /// for every brick to upload.
    pub(super) fn plan_frame<'r>(
        &mut self,
        frame: &Frame<'_>,
        region: Option<&'r Region>,
    ) -> Result<Option<PlannedFrame<'r>>> {
        let rays = frame.camera.rays(frame.width, frame.height)?;
        let table = self.options.tf_table.map(|n| {
            let s = &frame.settings;
            TfTable::new(frame.tf, n, s.step / s.step_ref)
        });
        let classifier = match &table {
            Some(t) => Classifier::Table(t),
            None => Classifier::Exact(frame.tf),
        };
        let ranges = self.source.ranges();
        let skipping = self.options.skipping;
        let mut classes = classify(ranges, classifier, skipping, self.range_meaning());
        // A tile whose box projects outside the image meets no ray: it is
        // neither uploaded nor looked at this frame.
        let visible = self.visible_tiles(&rays);
        for (c, v) in classes.iter_mut().zip(&visible) {
            if !v {
                *c = TileClass::Skip;
            }
        }
        // A tile the clip keeps nothing of is never sampled.
        let clip = frame.settings.clip;
        if !clip.is_none() {
            for (i, c) in classes.iter_mut().enumerate() {
                let (lo, hi) = tile_world_box(&self.layout, &self.geometry, self.layout.tile_at(i));
                if clip.excludes(lo, hi) {
                    *c = TileClass::Skip;
                }
            }
        }
        let Some((cut, region_rect)) = self.cut_by_region(frame, &rays, region, &mut classes)
        else {
            return Ok(None);
        };
        let view = Viewpoint::of(&rays, &self.geometry, self.layout.tile);
        // Alternate frames run back to front, so a frame starts with the
        // bricks the previous one ended with (still resident).
        let reverse = self.options.alternate && self.frames % 2 == 1;
        self.frames += 1;
        let capacity = self.pool.capacity();
        let mut plan = FramePlan::new(classes, &self.layout, view, capacity, reverse);
        let deferred = match self.options.upload_cap {
            Some(cap) => {
                let residency = &self.pool.residency;
                plan.defer_uploads(cap, |t| residency.slot_of(t).is_some())
            }
            None => 0,
        };
        let (skipped, constant) = plan.counts();
        let mut stats = FrameStats {
            tiles_total: self.layout.tile_count(),
            tiles_with_data: ranges.data_tiles().len(),
            tiles_skipped: skipped - deferred,
            tiles_deferred: deferred,
            tiles_constant: constant,
            tiles_visible: visible.iter().filter(|&&v| v).count(),
            tiles_bricked: plan.order.len(),
            passes: plan.batches.len() + 1,
            pool_slots: self.pool.capacity(),
            pool_bytes: self.pool.bytes,
            pool_atlases: self.pool.atlases.len(),
            gradient: self.options.gradient,
            tf_table: self.options.tf_table.unwrap_or(0),
            back_to_front: reverse,
            ..Default::default()
        };
        // Slots for every batch, decided before any upload.
        let (assignments, batch_of) = self.pool.residency.assign_plan(
            &plan,
            self.layout.tile_count(),
            self.options.alternate,
        )?;
        for a in &assignments {
            stats.resident_hits += a.slots.len() - a.uploads.len();
            stats.uploaded += a.uploads.len();
            stats.evicted += a.evicted;
        }
        stats.bytes_uploaded = stats.uploaded as u64 * self.record_texel_bytes();
        self.readers.want(
            assignments
                .iter()
                .flat_map(|a| a.uploads.iter().map(|&(t, _)| t))
                .collect::<Vec<_>>(),
        );
        let rects = self.pass_rects(&plan, &rays, region_rect);
        let grad_lists = gradient_lists(&assignments);
        Ok(Some(PlannedFrame {
            table,
            plan,
            cut,
            region,
            region_rect,
            reverse,
            assignments,
            batch_of,
            rects,
            grad_lists,
            stats,
        }))
    }

    /// Bytes of one brick's converted texels (what one upload copies).
    pub(super) fn record_texel_bytes(&self) -> u64 {
        (self.layout.record_voxels() * self.format.bytes) as u64
    }

    /// A region's cut: tiles outside it are skipped (in `classes`), tiles
    /// cut by its faces marked, and the screen rectangle no pass leaves.
    /// `None` when the region projects off screen.
    fn cut_by_region(
        &self,
        frame: &Frame<'_>,
        rays: &RayGenerator,
        region: Option<&Region>,
        classes: &mut [TileClass],
    ) -> Option<(Vec<bool>, [u32; 4])> {
        let mut cut = vec![false; self.layout.tile_count()];
        let Some(r) = region else {
            return Some((cut, [0, 0, frame.width, frame.height]));
        };
        let rect = r.screen_rect(&self.geometry, rays);
        if rect[2] <= rect[0] || rect[3] <= rect[1] {
            return None;
        }
        for (i, c) in classes.iter_mut().enumerate() {
            match r.overlap(&self.layout, self.layout.tile_at(i)) {
                Overlap::Outside => *c = TileClass::Skip,
                Overlap::Cut => cut[i] = true,
                Overlap::Inside => {}
            }
        }
        Some((cut, rect))
    }

    /// Per tile: whether its box projects into the image of `rays`
    /// (conservatively: see `screen::box_rect`).
    fn visible_tiles(&self, rays: &RayGenerator) -> Vec<bool> {
        (0..self.layout.tile_count())
            .map(|i| {
                let t = self.layout.tile_at(i);
                let (lo, hi) = tile_world_box(&self.layout, &self.geometry, t);
                let r = box_rect(rays, lo, hi);
                r[2] > r[0] && r[3] > r[1]
            })
            .collect()
    }

    /// Screen rectangle of each batch within `within` (the image, or a
    /// region's rectangle), then `within` itself (the final pass).
    fn pass_rects(&self, plan: &FramePlan, rays: &RayGenerator, within: [u32; 4]) -> Vec<[u32; 4]> {
        let mut rects: Vec<[u32; 4]> = plan
            .batches
            .iter()
            .map(|r| {
                plan.order[r.clone()].iter().fold([0; 4], |acc, &t| {
                    let (lo, hi) =
                        tile_world_box(&self.layout, &self.geometry, self.layout.tile_at(t));
                    union(acc, box_rect(rays, lo, hi))
                })
            })
            .map(|r| intersect(r, within))
            .collect();
        rects.push(within);
        rects
    }
}

/// Per pass: the byte offset (aligned for a storage-buffer binding) and
/// the slots of the bricks it uploads.
fn gradient_lists(assignments: &[Assignment]) -> Vec<(u64, Vec<u32>)> {
    let align = 256u64;
    let mut at = 0u64;
    assignments
        .iter()
        .map(|a| {
            let list: Vec<u32> = a.uploads.iter().map(|&(_, s)| s).collect();
            let off = at;
            at = (at + list.len() as u64 * 4).next_multiple_of(align);
            (off, list)
        })
        .collect()
}
