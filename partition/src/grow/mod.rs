//! Out-of-core seeded region growing that equals the in-core result exactly
//! (docs/algorithms.md §3, "beyond").
//!
//! Pass 1 streams the slices once: each slab's qualifying voxels
//! (`lo ≤ v ≤ hi`) are labelled in memory; components touching no slab face
//! are settled inside the slab (in the mask iff they hold a seed); the
//! others get global ids and are unioned across slab faces in a union-find
//! over component ids, so regions that leave a slab and come back (U-shapes,
//! helices) join. The 1-bit qualify mask of each slab goes to a temporary
//! file. Pass 2 reads those bits back slab by slab, relabels them with the
//! same deterministic labelling, and emits the mask slice by slice, with
//! split and merge events between slabs. Qualify bits are packed 64 to a
//! word and labelling works on runs (`bits.rs`, `labels.rs`), so empty
//! space costs a compare per 64 voxels. Memory: a slab's bits and runs
//! plus tables proportional to the components that touch slab faces.

mod bits;
mod labels;
mod temp;

pub(crate) use labels::{
    label_slice, label_slice_bits, mask_spans, LabelRun, SlabLabels as Labels,
};

use crate::{Error, Result, SliceSource, VoxelData};
pub use bits::SliceBits;
use labels::{label_slab_bits, SlabLabels};
use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
pub use temp::TempDir;

/// Which voxels are neighbours.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Connectivity {
    /// Face neighbours (the default).
    #[default]
    Six,
    /// Face, edge and corner neighbours.
    TwentySix,
}

/// What an all-empty slice (no qualifying voxel) means for continuity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum EmptySlices {
    /// It separates what lies before from what lies after (the default).
    #[default]
    Break,
    /// It is skipped: the slices on either side count as adjacent (bridges
    /// missing or damaged slices).
    Bridge,
}

/// Which value of a multichannel (rgb8, rgba8) voxel thresholding sees;
/// scalar data is used as it is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Channel {
    /// Rec. 709 luminance `0.2126 R + 0.7152 G + 0.0722 B` (the default).
    #[default]
    Luminance,
    /// One channel: 0 = R, 1 = G, 2 = B, 3 = A.
    Index(u8),
}

/// Parameters of region growing.
#[derive(Clone, Debug)]
pub struct GrowParams {
    /// The value of multichannel voxels that is thresholded.
    pub channel: Channel,
    /// Inclusive threshold range in data units (luminance for rgb data).
    pub lo: f64,
    pub hi: f64,
    pub seeds: Vec<[u32; 3]>,
    pub connectivity: Connectivity,
    /// Slices per slab (≥ 1).
    pub slab: u32,
    pub empty: EmptySlices,
    /// Where the temporary qualify bits go (a subdirectory is made and
    /// removed on success, error and cancellation).
    pub temp_dir: PathBuf,
}

/// What region growing found.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct GrowReport {
    pub slabs: u32,
    /// Components labelled over all slabs (a region crossing k slabs counts k times).
    pub components: u64,
    /// Components that touch a slab face (the union-find's size).
    pub face_components: u64,
    /// Unions across slab faces that joined two different sets.
    pub face_unions: u64,
    /// Mask regions of a slab's last slice touching two or more of the next slab's.
    pub splits: u64,
    /// Mask regions of a slab's first slice touched by two or more of the previous slab's.
    pub merges: u64,
    pub mask_voxels: u64,
    pub empty_slices: u32,
    pub temp_bytes: u64,
}

/// Bytes of memory one slab of `slab` slices of `x × y` needs while
/// labelled, at worst (one run per two voxels of a row, every run its own
/// provisional label): the packed bits (one bit per voxel, rows in whole
/// words), and per run of the slab its 16-byte labelled run plus 14 bytes
/// of label tables (union-find parent, final-label map, face ranks and
/// flags, pass 2's in-mask flag), and the 12-byte working runs of the two
/// slices the labelling holds.
pub fn slab_memory(x: u32, y: u32, slab: u32) -> u64 {
    let bits = bits::SliceBits::wpr(x as usize) as u64 * 8 * u64::from(y);
    let runs = u64::from(x.div_ceil(2)) * u64::from(y);
    (bits + runs * 30) * u64::from(slab) + 2 * runs * 12
}

/// Slices read and qualified ahead of labelling in pass 1.
pub const AHEAD: usize = 4;

/// Pass 1's hook: slice `z` as read, and its qualify bits.
pub type ReadHook<'a> = &'a mut dyn FnMut(u32, &VoxelData, &SliceBits) -> Result<()>;

/// What a caller sees of pass 1 (each slice as read, with its qualify
/// bits) and of pass 2 (each mask slice, in z order, on = in a region).
#[allow(missing_debug_implementations, reason = "holds closures")]
pub struct GrowHooks<'a> {
    /// Called once per slice in pass 1, before region growing uses it: the
    /// only time raw data is read.
    pub read: ReadHook<'a>,
    /// Called once per slice in pass 2 with the final mask.
    pub emit: &'a mut dyn FnMut(u32, &SliceBits) -> Result<()>,
}

/// Grows the seeded regions of `source` and hands each mask slice, in z
/// order, to `emit` (`true` = in a region). `cancel` is polled between
/// slices; setting it ends the run with an error after cleaning up.
pub fn grow(
    source: &mut dyn SliceSource,
    params: &GrowParams,
    cancel: Option<&AtomicBool>,
    emit: &mut dyn FnMut(u32, &[bool]) -> Result<()>,
) -> Result<GrowReport> {
    grow_with(
        source,
        params,
        cancel,
        GrowHooks {
            read: &mut |_, _, _| Ok(()),
            emit: &mut |z, mask| emit(z, &mask.to_bools()),
        },
    )
}

/// [`grow`] with a hook on pass 1 as well.
pub fn grow_with(
    source: &mut dyn SliceSource,
    params: &GrowParams,
    cancel: Option<&AtomicBool>,
    hooks: GrowHooks<'_>,
) -> Result<GrowReport> {
    let dims = source.dims();
    check_params(params, dims)?;
    let temp = TempDir::new(&params.temp_dir, "grow")?;
    let needed =
        SliceBits::wpr(dims[0] as usize) as u64 * 8 * u64::from(dims[1]) * u64::from(dims[2]);
    temp.check_free_space(needed)?;
    let mut g = Grower::new(dims, params, temp)?;
    // Reading and qualifying run on their own thread, up to `AHEAD`
    // slices ahead of labelling (each slice, values and bits, is counted
    // in `prep::fixed_memory`'s slices in flight).
    let stop = AtomicBool::new(false);
    let stop_ref = &stop;
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<(u32, VoxelData, SliceBits)>>(AHEAD);
        // Slices the labeller is done with come back to be read into again
        // (no allocation, no fresh pages per slice).
        let (back_tx, back_rx) = std::sync::mpsc::channel::<VoxelData>();
        scope.spawn(move || {
            for z in 0..dims[2] {
                if stop_ref.load(Ordering::Relaxed) {
                    return;
                }
                let mut slice = back_rx
                    .try_recv()
                    .unwrap_or_else(|_| VoxelData::U8(Vec::new()));
                let read = source
                    .read_slice_into(z, &mut slice)
                    .and_then(|()| qualify(params, dims, &slice, z).map(|bits| (z, slice, bits)));
                let failed = read.is_err();
                if tx.send(read).is_err() || failed {
                    return;
                }
            }
        });
        let mut run = || -> Result<()> {
            for read in rx.iter() {
                if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(Error::Invalid(
                        "interrupted: temporary files removed".into(),
                    ));
                }
                let (z, slice, bits) = read?;
                (hooks.read)(z, &slice, &bits)?;
                g.push_slice(z, bits)?;
                // The reader may have finished: a slice not taken back is dropped.
                let _ = back_tx.send(slice);
            }
            Ok(())
        };
        let result = run();
        // On an error, the reader stops at its next slice (and its send
        // fails once the receiver is gone).
        stop_ref.store(true, Ordering::Relaxed);
        drop(rx);
        result
    })?;
    g.finish_pass1()?;
    g.pass2(cancel, hooks.emit)
}

/// Slice `z`'s qualify bits (`true`: in the threshold range); a seed
/// outside the range is an error naming it.
fn qualify(params: &GrowParams, dims: [u32; 3], slice: &VoxelData, z: u32) -> Result<SliceBits> {
    let (lo, hi) = (params.lo, params.hi);
    let (nx, ny) = (dims[0] as usize, dims[1] as usize);
    let bits = match slice {
        // 8-bit scalars: the values that qualify are one integer range
        // (the same test on integers), checked by one wrapping compare
        // per voxel, which vectorizes.
        VoxelData::U8(v) => match u8_range(lo, hi) {
            Some((a, span)) => SliceBits::from_bytes(nx, ny, v, |x| x.wrapping_sub(a) <= span),
            None => SliceBits::from_fn(nx, ny, |_| false),
        },
        _ => SliceBits::from_fn(nx, ny, |i| {
            let v = channel_value(slice, i, params.channel);
            lo <= v && v <= hi
        }),
    };
    for s in params.seeds.iter().filter(|s| s[2] == z) {
        let i = s[1] as usize * dims[0] as usize + s[0] as usize;
        if !bits.get(i) {
            return Err(Error::Parse {
                field: "seed",
                value: format!("{},{},{}", s[0], s[1], s[2]),
                reason: format!(
                    "its value {} is outside the threshold range [{}, {}]",
                    channel_value(slice, i, params.channel),
                    lo,
                    hi
                ),
            });
        }
    }
    Ok(bits)
}

/// The u8 values `x` with `lo ≤ x ≤ hi` as `(first, last − first)`, or
/// `None` when there are none.
fn u8_range(lo: f64, hi: f64) -> Option<(u8, u8)> {
    let a = lo.ceil().max(0.0);
    let b = hi.floor().min(255.0);
    (a <= b).then_some((a as u8, (b - a) as u8))
}

fn check_params(p: &GrowParams, dims: [u32; 3]) -> Result<()> {
    if p.slab == 0 {
        return Err(Error::Parse {
            field: "slab",
            value: "0".into(),
            reason: "a slab holds at least one slice".into(),
        });
    }
    if p.lo.is_nan() || p.hi.is_nan() || p.lo > p.hi {
        return Err(Error::Parse {
            field: "threshold",
            value: format!("{}:{}", p.lo, p.hi),
            reason: "expected LO ≤ HI".into(),
        });
    }
    if p.seeds.is_empty() {
        return Err(Error::Invalid(
            "region growing needs at least one --seed X,Y,Z".into(),
        ));
    }
    for s in &p.seeds {
        if (0..3).any(|a| s[a] >= dims[a]) {
            return Err(Error::Parse {
                field: "seed",
                value: format!("{},{},{}", s[0], s[1], s[2]),
                reason: format!("outside the volume of {}x{}x{}", dims[0], dims[1], dims[2]),
            });
        }
    }
    Ok(())
}

/// The value thresholding sees: the scalar, or Rec. 709 luminance of rgb(a).
pub fn qualify_value(data: &VoxelData, i: usize) -> f64 {
    channel_value(data, i, Channel::Luminance)
}

/// The value of voxel `i` that `channel` selects (scalars: the value; a
/// channel beyond the type's count reads as NaN, which never qualifies).
pub fn channel_value(data: &VoxelData, i: usize, channel: Channel) -> f64 {
    match data {
        VoxelData::Rgb8(v) | VoxelData::Rgba8(v) => {
            let c = if matches!(data, VoxelData::Rgb8(_)) {
                3
            } else {
                4
            };
            let p = &v[i * c..(i + 1) * c];
            match channel {
                Channel::Luminance => {
                    0.2126 * f64::from(p[0]) + 0.7152 * f64::from(p[1]) + 0.0722 * f64::from(p[2])
                }
                Channel::Index(k) => p.get(k as usize).map_or(f64::NAN, |&x| f64::from(x)),
            }
        }
        _ => data.scalar(i).map_or(f64::NAN, f64::from),
    }
}

/// A union-find over global face-component ids with a seeded flag per set.
#[derive(Debug, Default)]
struct Faces {
    parent: Vec<u32>,
    seeded: Vec<bool>,
}

impl Faces {
    fn add(&mut self) -> u32 {
        let id = self.parent.len() as u32;
        self.parent.push(id);
        self.seeded.push(false);
        id
    }
    fn find(&mut self, mut a: u32) -> u32 {
        while self.parent[a as usize] != a {
            let p = self.parent[a as usize];
            self.parent[a as usize] = self.parent[p as usize];
            a = p;
        }
        a
    }
    /// Joins the sets of `a` and `b`; true when they were different.
    fn union(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        let (lo, hi) = (ra.min(rb), ra.max(rb));
        self.parent[hi as usize] = lo;
        self.seeded[lo as usize] |= self.seeded[hi as usize];
        true
    }
    fn seed(&mut self, a: u32) {
        let r = self.find(a);
        self.seeded[r as usize] = true;
    }
    fn is_seeded(&mut self, a: u32) -> bool {
        let r = self.find(a);
        self.seeded[r as usize]
    }
}

/// One slab as stored between the passes.
#[derive(Debug)]
struct SlabRecord {
    /// The z of each of its slices.
    zs: Vec<u32>,
    /// Global id of its first face component.
    face_base: u32,
}

struct Grower<'p> {
    dims: [u32; 3],
    params: &'p GrowParams,
    temp: TempDir,
    writer: temp::BitWriter,
    /// The open slab's packed bits, slice after slice.
    bits: Vec<u64>,
    zs: Vec<u32>,
    labels: SlabLabels,
    faces: Faces,
    /// The runs of the previous slab's last slice, labelled with their
    /// global face-component ids.
    prev_last: Vec<LabelRun>,
    slabs: Vec<SlabRecord>,
    report: GrowReport,
}

impl<'p> Grower<'p> {
    fn new(dims: [u32; 3], params: &'p GrowParams, temp: TempDir) -> Result<Self> {
        let writer = temp.writer("qualify.bits")?;
        Ok(Self {
            dims,
            params,
            temp,
            writer,
            bits: Vec::new(),
            zs: Vec::new(),
            labels: SlabLabels::default(),
            faces: Faces::default(),
            prev_last: Vec::new(),
            slabs: Vec::new(),
            report: GrowReport::default(),
        })
    }

    fn area(&self) -> usize {
        self.dims[0] as usize * self.dims[1] as usize
    }

    fn push_slice(&mut self, z: u32, bits: SliceBits) -> Result<()> {
        if !bits.any() {
            self.report.empty_slices += 1;
            if self.params.empty == EmptySlices::Bridge {
                return Ok(());
            }
        }
        self.writer.write(&bits.words)?;
        self.bits.extend_from_slice(&bits.words);
        self.zs.push(z);
        if self.zs.len() == self.params.slab as usize {
            self.close_slab();
        }
        Ok(())
    }

    fn close_slab(&mut self) {
        if self.zs.is_empty() {
            return;
        }
        let t = self.zs.len();
        let dims = [self.dims[0] as usize, self.dims[1] as usize, t];
        label_slab_bits(&self.bits, dims, self.params.connectivity, &mut self.labels);
        let face_base = self.faces.parent.len() as u32;
        let gids = face_ids(&self.labels, dims, face_base);
        let conn = self.params.connectivity;
        for _ in 0..gids.count {
            self.faces.add();
        }
        let area = self.area();
        // Seeds mark face components globally; interior ones are settled
        // in pass 2 from the seeds directly.
        for s in &self.params.seeds {
            if let Some(k) = self.zs.iter().position(|&z| z == s[2]) {
                let i = k * area + s[1] as usize * dims[0] + s[0] as usize;
                if let Some(g) = gids.of(self.labels.label_at(i)) {
                    self.faces.seed(g);
                }
            }
        }
        // Union across the face shared with the previous slab: every pair
        // of runs touching across it (the union's result does not depend
        // on the order, nor does the count of unions that joined sets).
        let first = slice_runs(self.labels.runs_in(0, area), 0, |l| gids.of(l));
        across_pairs(&self.prev_last, &first, dims, conn, |p, g| {
            if self.faces.union(g, p) {
                self.report.face_unions += 1;
            }
        });
        let last = (t - 1) * area;
        self.prev_last = slice_runs(self.labels.runs_in(last, last + area), last, |l| gids.of(l));
        self.report.components += u64::from(self.labels.count);
        self.report.face_components += u64::from(gids.count);
        self.slabs.push(SlabRecord {
            zs: std::mem::take(&mut self.zs),
            face_base,
        });
        self.bits.clear();
    }

    fn finish_pass1(&mut self) -> Result<()> {
        self.close_slab();
        self.report.slabs = self.slabs.len() as u32;
        self.report.temp_bytes = self.writer.finish()?;
        Ok(())
    }

    fn pass2(
        mut self,
        cancel: Option<&AtomicBool>,
        emit: &mut dyn FnMut(u32, &SliceBits) -> Result<()>,
    ) -> Result<GrowReport> {
        let words = SliceBits::wpr(self.dims[0] as usize) * self.dims[1] as usize;
        let mut reader = self.temp.reader("qualify.bits", words)?;
        let area = self.area();
        let (nx, ny) = (self.dims[0] as usize, self.dims[1] as usize);
        let empty = SliceBits::empty(nx, ny);
        let mut next_z = 0u32;
        let mut prev_mask: Vec<LabelRun> = Vec::new();
        let slabs = std::mem::take(&mut self.slabs);
        let mut mask = SliceBits::empty(nx, ny);
        for slab in &slabs {
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                return Err(Error::Invalid(
                    "interrupted: temporary files removed".into(),
                ));
            }
            let t = slab.zs.len();
            let dims = [self.dims[0] as usize, self.dims[1] as usize, t];
            self.bits.clear();
            for _ in 0..t {
                self.bits.extend_from_slice(reader.read()?);
            }
            label_slab_bits(&self.bits, dims, self.params.connectivity, &mut self.labels);
            let gids = face_ids(&self.labels, dims, slab.face_base);
            let mut in_mask = vec![false; self.labels.count as usize + 1];
            for l in 1..=self.labels.count {
                if let Some(g) = gids.of(l) {
                    in_mask[l as usize] = self.faces.is_seeded(g);
                }
            }
            for s in &self.params.seeds {
                if let Some(k) = slab.zs.iter().position(|&z| z == s[2]) {
                    let l = self
                        .labels
                        .label_at(k * area + s[1] as usize * dims[0] + s[0] as usize);
                    in_mask[l as usize] = true;
                }
            }
            let masked = |l: u32| in_mask[l as usize].then_some(l);
            let first = slice_runs(self.labels.runs_in(0, area), 0, masked);
            let (s, m) = split_merge(&prev_mask, &first, dims, self.params.connectivity);
            self.report.splits += s;
            self.report.merges += m;
            for (k, &z) in slab.zs.iter().enumerate() {
                while next_z < z {
                    emit(next_z, &empty)?;
                    next_z += 1;
                }
                // The mask slice is its runs in a region.
                mask.words.fill(0);
                for r in self.labels.runs_in(k * area, (k + 1) * area) {
                    if in_mask[r.label as usize] {
                        let s = r.start - k * area;
                        mask.set_range(s / nx, s % nx, s % nx + r.len as usize);
                        self.report.mask_voxels += u64::from(r.len);
                    }
                }
                emit(z, &mask)?;
                next_z = z + 1;
            }
            let last = (t - 1) * area;
            prev_mask = slice_runs(self.labels.runs_in(last, last + area), last, masked);
        }
        while next_z < self.dims[2] {
            emit(next_z, &empty)?;
            next_z += 1;
        }
        drop(reader);
        self.temp.remove()?;
        Ok(self.report)
    }
}

/// Global ids of a slab's face components: `base + rank` in label order.
struct FaceIds {
    rank: Vec<u32>, // 0: not a face component, else rank + 1
    base: u32,
    count: u32,
}

impl FaceIds {
    fn of(&self, label: u32) -> Option<u32> {
        match self.rank.get(label as usize) {
            Some(&r) if r > 0 => Some(self.base + r - 1),
            _ => None,
        }
    }
}

fn face_ids(labels: &SlabLabels, dims: [usize; 3], base: u32) -> FaceIds {
    let area = dims[0] * dims[1];
    let mut is_face = vec![false; labels.count as usize + 1];
    let last = (dims[2] - 1) * area;
    for r in labels
        .runs_in(0, area)
        .iter()
        .chain(labels.runs_in(last, last + area))
    {
        is_face[r.label as usize] = true;
    }
    let mut rank = vec![0u32; labels.count as usize + 1];
    let mut count = 0;
    for l in 1..=labels.count as usize {
        if is_face[l] {
            count += 1;
            rank[l] = count;
        }
    }
    FaceIds { rank, base, count }
}

/// `runs` of the slice starting at index `base`, made relative to it and
/// relabelled by `label` (runs it maps to `None` are left out).
fn slice_runs(runs: &[LabelRun], base: usize, label: impl Fn(u32) -> Option<u32>) -> Vec<LabelRun> {
    runs.iter()
        .filter_map(|r| {
            label(r.label).map(|l| LabelRun {
                start: r.start - base,
                len: r.len,
                label: l,
            })
        })
        .collect()
}

/// Calls `f(p, c)` for every pair of a run `p` of the slice before and a
/// run `c` of the slice after a face (both slice-relative, in scan order)
/// with voxels that are neighbours across it: the same voxel (6-connected)
/// or one of the nine nearest (26). A pair may be reported more than once.
fn across_pairs(
    prev: &[LabelRun],
    cur: &[LabelRun],
    dims: [usize; 3],
    conn: Connectivity,
    mut f: impl FnMut(u32, u32),
) {
    if prev.is_empty() {
        return;
    }
    let [nx, ny, _] = dims;
    let wide = usize::from(conn == Connectivity::TwentySix);
    for c in cur {
        let (y, x0) = (c.start / nx, c.start % nx);
        let x1 = x0 + c.len as usize;
        let (lo, hi) = (x0.saturating_sub(wide), (x1 + wide).min(nx));
        for yy in y.saturating_sub(wide)..(y + wide + 1).min(ny) {
            let (a, b) = (yy * nx + lo, yy * nx + hi);
            let k = prev.partition_point(|p| p.start + p.len as usize <= a);
            for p in prev[k..].iter().take_while(|p| p.start < b) {
                f(p.label, c.label);
            }
        }
    }
}

/// Split and merge counts between two adjacent slices' region runs.
fn split_merge(
    prev: &[LabelRun],
    cur: &[LabelRun],
    dims: [usize; 3],
    conn: Connectivity,
) -> (u64, u64) {
    let mut pairs = HashSet::new();
    across_pairs(prev, cur, dims, conn, |p, c| {
        pairs.insert((p, c));
    });
    let mut from_prev = std::collections::HashMap::<u32, u32>::new();
    let mut into_cur = std::collections::HashMap::<u32, u32>::new();
    for &(p, c) in &pairs {
        *from_prev.entry(p).or_default() += 1;
        *into_cur.entry(c).or_default() += 1;
    }
    let splits = from_prev.values().filter(|&&n| n >= 2).count() as u64;
    let merges = into_cur.values().filter(|&&n| n >= 2).count() as u64;
    (splits, merges)
}

#[cfg(test)]
mod tests;
