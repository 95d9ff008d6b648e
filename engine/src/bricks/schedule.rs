//! What one frame of bricked ray casting does, decided on the host before
//! any GPU work (docs/algorithms.md §12): which tiles are skipped (grown range
//! transparent under the transfer function), which are sampled as a
//! constant without upload, the visibility order of the rest, and its cut
//! into batches that fit the pool — one pass per batch.

use flexblock_partition::{BlockRanges, BrickLayout, Range};
use flexblock_raytrace::{RayGenerator, TransferFunction, VolumeGeometry};
use glam::Vec3;

/// What a tile is in a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TileClass {
    /// Every sample it owns is transparent: rays jump over it.
    Skip,
    /// One non-transparent value over its grown box: sampled as that value
    /// (in data units), without upload.
    Constant(f32),
    /// Sampled from its brick in the pool.
    Upload,
}

/// True when every value in `r` (widened by a relative 1e-5, so that a
/// GPU's rounding of a value at the end of the range cannot reach an
/// opacity the host did not see) is transparent under `tf`.
pub fn transparent(tf: &TransferFunction, r: Range) -> bool {
    if r.is_empty() {
        return true;
    }
    let pad = |v: f32| 1e-5 * v.abs().max(1.0);
    tf.max_alpha(r.lo - pad(r.lo), r.hi + pad(r.hi)) <= 0.0
}

/// A transfer function as a per-frame table (the classification knob):
/// `n` entries from the first control point's value to the last, colour
/// and opacity with the step's opacity correction baked in, interpolated
/// linearly by the shader; outside, the end entries hold.
#[derive(Clone, Debug, PartialEq)]
pub struct TfTable {
    /// Value of entry 0.
    pub v0: f32,
    /// Entries per data unit.
    pub per_unit: f32,
    pub entries: Vec<[f32; 4]>,
}

impl TfTable {
    /// The table of `n` (≥ 2) entries for `tf` at opacity exponent
    /// `Δs / Δs_ref`.
    pub fn new(tf: &TransferFunction, n: u32, exponent: f32) -> Self {
        let n = n.max(2);
        let v0 = tf.points.first().map_or(0.0, |p| p.value);
        let v1 = tf.points.last().map_or(1.0, |p| p.value);
        let span = if v1 > v0 { v1 - v0 } else { 1.0 };
        let entries = (0..n)
            .map(|i| {
                let v = v0 + span * i as f32 / (n - 1) as f32;
                let [r, g, b, a] = tf.eval(v);
                let alpha = if a >= 1.0 {
                    1.0
                } else {
                    1.0 - (1.0 - a).powf(exponent)
                };
                [r, g, b, alpha]
            })
            .collect();
        Self {
            v0,
            per_unit: (n - 1) as f32 / span,
            entries,
        }
    }

    /// True when every value in `r` reads only fully transparent entries.
    pub fn transparent(&self, r: Range) -> bool {
        if r.is_empty() {
            return true;
        }
        let last = (self.entries.len() - 1) as f32;
        let x = |v: f32| ((v - self.v0) * self.per_unit).clamp(0.0, last);
        let (i0, i1) = (x(r.lo).floor() as usize, x(r.hi).ceil() as usize);
        self.entries[i0.saturating_sub(1)..=(i1 + 1).min(self.entries.len() - 1)]
            .iter()
            .all(|e| e[3] <= 0.0)
    }
}

/// How a frame classifies samples: the exact transfer function, or a table.
#[derive(Clone, Copy, Debug)]
pub enum Classifier<'a> {
    Exact(&'a TransferFunction),
    Table(&'a TfTable),
}

impl Classifier<'_> {
    /// True when every value in `r` is transparent as the shader will
    /// classify it.
    pub fn transparent(&self, r: Range) -> bool {
        match self {
            Classifier::Exact(tf) => transparent(tf, r),
            Classifier::Table(t) => t.transparent(r),
        }
    }
}

/// What a volume's block ranges say about its samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RangeMeaning {
    /// Scalar data: the ranges hold the sampled values.
    Scalar,
    /// Colour data, opacity from the TF over luminance: the ranges hold
    /// the luminance, so they decide transparency, but a tile is sampled
    /// as a constant only when it holds no data (colour 0).
    Luminance,
    /// Colour data, opacity from alpha: the ranges (luminance) say nothing
    /// about opacity; only tiles without data (alpha 0) are skipped.
    Alpha,
}

/// Classifies every tile of `ranges` under `tf`. With `skipping` off
/// nothing is skipped and every tile with data is uploaded; tiles without
/// data (0 everywhere, no record) are constants either way (skipped when
/// opacity comes from alpha, which is then 0).
pub fn classify(
    ranges: &BlockRanges,
    tf: Classifier<'_>,
    skipping: bool,
    meaning: RangeMeaning,
) -> Vec<TileClass> {
    let l = ranges.layout();
    (0..l.tile_count())
        .map(|i| {
            let t = l.tile_at(i);
            classify_tile(
                ranges.has_data(t),
                || ranges.grown_tile(t),
                tf,
                skipping,
                meaning,
            )
        })
        .collect()
}

/// The class of one tile (as [`classify`]): whether it holds data, and its
/// grown range (asked for only when skipping needs it).
pub fn classify_tile(
    data: bool,
    grown: impl FnOnce() -> Range,
    tf: Classifier<'_>,
    skipping: bool,
    meaning: RangeMeaning,
) -> TileClass {
    if meaning == RangeMeaning::Alpha {
        return if data {
            TileClass::Upload
        } else {
            TileClass::Skip
        };
    }
    if !skipping {
        return if data {
            TileClass::Upload
        } else {
            TileClass::Constant(0.0)
        };
    }
    let grown = grown();
    if tf.transparent(grown) {
        TileClass::Skip
    } else {
        match grown.constant() {
            Some(v) if meaning == RangeMeaning::Scalar || !data => TileClass::Constant(v),
            _ => TileClass::Upload,
        }
    }
}

/// One bit per global 8³ block: set when the block's grown range is
/// transparent (rays jump over it inside resident bricks). Only blocks of
/// tiles in `upload` are decided; the rest stay 0 (sampled).
pub fn block_skip_bits(ranges: &BlockRanges, tf: Classifier<'_>, upload: &[usize]) -> Vec<u32> {
    let g = ranges.block_grid();
    let n = g.iter().map(|&v| v as usize).product::<usize>();
    let mut bits = vec![0u32; n.div_ceil(32).max(1)];
    let l = ranges.layout();
    let bpt = l.blocks_per_tile();
    for &i in upload {
        let t = l.tile_at(i);
        for z in t[2] * bpt..((t[2] + 1) * bpt).min(g[2]) {
            for y in t[1] * bpt..((t[1] + 1) * bpt).min(g[1]) {
                for x in t[0] * bpt..((t[0] + 1) * bpt).min(g[0]) {
                    if tf.transparent(ranges.grown_block([x, y, z])) {
                        let b =
                            (z as usize * g[1] as usize + y as usize) * g[0] as usize + x as usize;
                        bits[b / 32] |= 1 << (b % 32);
                    }
                }
            }
        }
    }
    bits
}

/// Tiles per side of a macro cell (`MACRO` in `glsl/brick_params.glsl`).
pub const MACRO: u32 = 4;

/// One bit per macro cell of `MACRO³` tiles: set when every tile in it is
/// skipped, so rays jump over the cell whole.
pub fn macro_skip_bits(layout: &BrickLayout, classes: &[TileClass]) -> Vec<u32> {
    let t = layout.tiles();
    let g = t.map(|v| v.div_ceil(MACRO));
    let n = g.iter().map(|&v| v as usize).product::<usize>();
    let mut all_skip = vec![true; n];
    for (i, c) in classes.iter().enumerate() {
        if *c != TileClass::Skip {
            let tile = layout.tile_at(i);
            let m = tile.map(|v| v / MACRO);
            all_skip
                [(m[2] as usize * g[1] as usize + m[1] as usize) * g[0] as usize + m[0] as usize] =
                false;
        }
    }
    let mut bits = vec![0u32; n.div_ceil(32).max(1)];
    for (i, _) in all_skip.iter().enumerate().filter(|(_, &s)| s) {
        bits[i / 32] |= 1 << (i % 32);
    }
    bits
}

/// Where rays come from, in tile-grid units (tile faces at integers).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Viewpoint {
    /// A perspective eye.
    Eye(Vec3),
    /// An orthographic view direction.
    Direction(Vec3),
}

impl Viewpoint {
    /// The viewpoint of `rays` over a volume placed by `geometry` and cut
    /// into tiles of side `tile`.
    pub fn of(rays: &RayGenerator, geometry: &VolumeGeometry, tile: u32) -> Self {
        if rays.perspective {
            let u = (rays.eye - geometry.origin) / geometry.spacing;
            Viewpoint::Eye((u + 0.5) / tile as f32)
        } else {
            Viewpoint::Direction(rays.forward / geometry.spacing)
        }
    }

    /// How directly rays cross the region `lo..hi` along each axis: the
    /// direction from the eye to the region's centre, or the view direction.
    fn direction(&self, lo: [u32; 3], hi: [u32; 3]) -> Vec3 {
        match *self {
            Viewpoint::Eye(e) => {
                let c = Vec3::from(std::array::from_fn::<f32, 3, _>(|a| {
                    0.5 * (lo[a] + hi[a]) as f32
                }));
                c - e
            }
            Viewpoint::Direction(d) => d,
        }
    }

    /// True when the lower side of the plane `x[axis] = s` is met first.
    fn lower_first(&self, axis: usize, s: u32) -> bool {
        match *self {
            Viewpoint::Eye(e) => e[axis] < s as f32,
            Viewpoint::Direction(d) => d[axis] >= 0.0,
        }
    }
}

/// Front-to-back order of the tiles of a `tiles` grid for `view` (linear
/// tile indices): the grid as a kd-tree with a cut at every tile face,
/// traversed eye side first. Any cut axis gives a valid order (for
/// perspective and orthographic rays alike); cutting first across the
/// axis the rays travel along most (halving that side) puts whole front
/// layers first, so early ray termination empties the screen rectangles
/// of the batches behind them and those are left out.
pub fn visibility_order(tiles: [u32; 3], view: Viewpoint) -> Vec<usize> {
    let mut out = Vec::with_capacity(tiles.iter().map(|&t| t as usize).product());
    let mut stack = vec![([0u32; 3], tiles)];
    // Depth first with an explicit stack: push the far side, then the near.
    while let Some((lo, hi)) = stack.pop() {
        let size: [u32; 3] = std::array::from_fn(|a| hi[a] - lo[a]);
        if size.contains(&0) {
            continue;
        }
        if size == [1, 1, 1] {
            out.push(((lo[2] * tiles[1] + lo[1]) * tiles[0] + lo[0]) as usize);
            continue;
        }
        let d = view.direction(lo, hi).abs();
        let axis = (0..3)
            .filter(|&a| size[a] > 1)
            .max_by(|&a, &b| {
                d[a].total_cmp(&d[b])
                    .then(size[a].cmp(&size[b]))
                    .then(b.cmp(&a))
            })
            .unwrap_or(0);
        let s = lo[axis] + size[axis] / 2;
        let (mut lower_hi, mut upper_lo) = (hi, lo);
        lower_hi[axis] = s;
        upper_lo[axis] = s;
        let (near, far) = if view.lower_first(axis, s) {
            ((lo, lower_hi), (upper_lo, hi))
        } else {
            ((upper_lo, hi), (lo, lower_hi))
        };
        stack.push(far);
        stack.push(near);
    }
    out
}

/// A frame's plan: classes, the ordered tiles to upload and their batches.
#[derive(Clone, Debug)]
pub struct FramePlan {
    pub classes: Vec<TileClass>,
    /// Tiles to upload, in visibility order.
    pub order: Vec<usize>,
    /// Batch `p` is `order[batches[p].clone()]`: at most `capacity` tiles.
    pub batches: Vec<std::ops::Range<usize>>,
}

impl FramePlan {
    /// Plans a frame: classify, order (back to front when `reverse`), cut
    /// into batches of `capacity`.
    pub fn new(
        classes: Vec<TileClass>,
        layout: &BrickLayout,
        view: Viewpoint,
        capacity: usize,
        reverse: bool,
    ) -> Self {
        let mut order: Vec<usize> = visibility_order(layout.tiles(), view)
            .into_iter()
            .filter(|&i| classes[i] == TileClass::Upload)
            .collect();
        if reverse {
            order.reverse();
        }
        let cap = capacity.max(1);
        let batches = (0..order.len())
            .step_by(cap)
            .map(|s| s..(s + cap).min(order.len()))
            .collect();
        Self {
            classes,
            order,
            batches,
        }
    }

    /// Streams at most `cap` new bricks this frame: when every tile to
    /// upload fits the pool at once (one batch), the tiles past the first
    /// `cap` not `resident` (in visibility order) are skipped this frame
    /// and come in later frames, front first. A plan of several batches
    /// is kept whole (its bricks cycle through the pool, so deferring
    /// would never finish). Returns the tiles deferred.
    pub fn defer_uploads(&mut self, cap: usize, resident: impl Fn(usize) -> bool) -> usize {
        if self.batches.len() > 1 {
            return 0;
        }
        let mut new = 0;
        let mut deferred = 0;
        let classes = &mut self.classes;
        self.order.retain(|&t| {
            if resident(t) {
                return true;
            }
            new += 1;
            if new <= cap {
                return true;
            }
            classes[t] = TileClass::Skip;
            deferred += 1;
            false
        });
        self.batches.clear();
        if !self.order.is_empty() {
            self.batches.push(0..self.order.len());
        }
        deferred
    }

    /// Tiles skipped and sampled as constants.
    pub fn counts(&self) -> (usize, usize) {
        let skip = self
            .classes
            .iter()
            .filter(|c| **c == TileClass::Skip)
            .count();
        let constant = self
            .classes
            .iter()
            .filter(|c| matches!(c, TileClass::Constant(_)))
            .count();
        (skip, constant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: for random rays, tiles in the order in which the ray
    /// enters them must appear in the same order in the visibility order.
    fn check_rays(tiles: [u32; 3], view: Viewpoint, rays: &[(Vec3, Vec3)]) {
        let order = visibility_order(tiles, view);
        assert_eq!(
            order.len(),
            tiles.iter().map(|&t| t as usize).product::<usize>()
        );
        let mut pos = vec![0usize; order.len()];
        for (p, &t) in order.iter().enumerate() {
            pos[t] = p;
        }
        for &(o, d) in rays {
            let mut last = None;
            for k in 0..4000 {
                let p = o + d * (k as f32 * 0.005);
                if (0..3).any(|a| p[a] < 0.0 || p[a] >= tiles[a] as f32) {
                    continue;
                }
                let t = ((p.z as u32 * tiles[1] + p.y as u32) * tiles[0] + p.x as u32) as usize;
                if let Some(l) = last {
                    assert!(pos[t] >= l, "ray {o:?} {d:?} meets tile {t} out of order");
                }
                last = Some(pos[t]);
            }
        }
    }

    fn rng(seed: &mut u64) -> f32 {
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        (*seed >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn deferred_uploads_come_front_first_over_frames_and_only_when_the_pool_holds_the_view() {
        use flexblock_partition::VoxelType;
        let layout = BrickLayout::new([32, 32, 32], VoxelType::U8, [1.0; 3], 8).expect("layout");
        let n = layout.tile_count();
        // Every other tile has data.
        let classes: Vec<TileClass> = (0..n)
            .map(|i| {
                if i % 2 == 0 {
                    TileClass::Upload
                } else {
                    TileClass::Skip
                }
            })
            .collect();
        let want = classes.iter().filter(|c| **c == TileClass::Upload).count();
        let view = Viewpoint::Direction(Vec3::new(0.3, -0.5, 0.8));
        let full = FramePlan::new(classes.clone(), &layout, view, n, false);
        // Frames with a cap of 5: resident tiles stay, at most 5 new ones.
        let mut resident = std::collections::HashSet::new();
        let mut frames = 0;
        loop {
            let mut p = FramePlan::new(classes.clone(), &layout, view, n, false);
            let deferred = p.defer_uploads(5, |t| resident.contains(&t));
            let new: Vec<usize> = p
                .order
                .iter()
                .copied()
                .filter(|t| !resident.contains(t))
                .collect();
            assert!(new.len() <= 5);
            assert_eq!(p.order.len() + deferred, want);
            // The kept tiles keep visibility order; the new ones are the
            // frontmost not yet resident.
            let pos = |t: usize| full.order.iter().position(|&u| u == t).expect("in plan");
            assert!(p.order.windows(2).all(|w| pos(w[0]) < pos(w[1])));
            let first_missing: Vec<usize> = full
                .order
                .iter()
                .copied()
                .filter(|t| !resident.contains(t))
                .take(5)
                .collect();
            assert_eq!(new, first_missing);
            assert_eq!(p.batches.len(), usize::from(!p.order.is_empty()));
            resident.extend(new);
            frames += 1;
            if deferred == 0 {
                break;
            }
        }
        assert_eq!(frames, want.div_ceil(5));
        // A view that needs several batches is never deferred.
        let mut p = FramePlan::new(classes, &layout, view, 4, false);
        assert_eq!(p.defer_uploads(1, |_| false), 0);
        assert_eq!(p.order.len(), want);
    }

    #[test]
    fn perspective_order_is_front_to_back_along_every_ray() {
        let tiles = [5, 3, 4];
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..20 {
            let eye = Vec3::new(
                rng(&mut s) * 9.0 - 2.0,
                rng(&mut s) * 7.0 - 2.0,
                rng(&mut s) * 8.0 - 2.0,
            );
            let rays: Vec<_> = (0..50)
                .map(|_| {
                    let d = Vec3::new(rng(&mut s) - 0.5, rng(&mut s) - 0.5, rng(&mut s) - 0.5);
                    (eye, d.normalize_or(Vec3::X))
                })
                .collect();
            check_rays(tiles, Viewpoint::Eye(eye), &rays);
        }
    }

    #[test]
    fn orthographic_order_is_front_to_back_along_every_ray() {
        let tiles = [4, 4, 3];
        let mut s = 0x1234_5678_9abc_def1u64;
        for _ in 0..20 {
            let d = Vec3::new(rng(&mut s) - 0.5, rng(&mut s) - 0.5, rng(&mut s) - 0.5)
                .normalize_or(Vec3::Z);
            let rays: Vec<_> = (0..50)
                .map(|_| {
                    let o = Vec3::new(rng(&mut s) * 4.0, rng(&mut s) * 4.0, rng(&mut s) * 3.0)
                        - d * 10.0;
                    (o, d)
                })
                .collect();
            check_rays(tiles, Viewpoint::Direction(d), &rays);
        }
    }

    #[test]
    fn table_transparency_covers_the_entries_the_shader_reads() {
        let tf = TransferFunction::new(
            "step",
            vec![
                flexblock_raytrace::ControlPoint {
                    value: 0.0,
                    rgba: [0.0; 4],
                },
                flexblock_raytrace::ControlPoint {
                    value: 100.0,
                    rgba: [0.0; 4],
                },
                flexblock_raytrace::ControlPoint {
                    value: 101.0,
                    rgba: [1.0, 1.0, 1.0, 0.5],
                },
                flexblock_raytrace::ControlPoint {
                    value: 200.0,
                    rgba: [1.0, 1.0, 1.0, 0.5],
                },
            ],
        )
        .expect("tf");
        let t = TfTable::new(&tf, 201, 0.5);
        assert!(t.transparent(Range { lo: 0.0, hi: 90.0 }));
        // Table entries at 100 and 101 straddle the step: 99.5 reads entry 100
        // and its neighbour 101, which is opaque.
        assert!(!t.transparent(Range { lo: 0.0, hi: 99.5 }));
        assert!(!t.transparent(Range {
            lo: 150.0,
            hi: 150.0
        }));
        // Against brute force: for values densely sampled in a range the
        // table calls transparent, the interpolated opacity is 0.
        for lo in (0..200).step_by(7) {
            let r = Range {
                lo: lo as f32,
                hi: lo as f32 + 3.0,
            };
            if t.transparent(r) {
                for k in 0..=30 {
                    let v = r.lo + 0.1 * k as f32;
                    let x = ((v - t.v0) * t.per_unit).clamp(0.0, 200.0);
                    let i = (x as usize).min(199);
                    let f = x - i as f32;
                    let a = t.entries[i][3] * (1.0 - f) + t.entries[i + 1][3] * f;
                    assert!(a <= 0.0, "{v}: {a}");
                }
            }
        }
    }

    #[test]
    fn transparency_is_widened_and_exact_at_steps() {
        let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
        assert!(transparent(&tf, Range::ZERO));
        assert!(transparent(&tf, Range::EMPTY));
        assert!(!transparent(&tf, Range { lo: 0.0, hi: 255.0 }));
    }
}
