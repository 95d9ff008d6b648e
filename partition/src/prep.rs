//! `prep`: one streaming pass over the input (plus region growing's second
//! pass over its own temporary bits) that segments, crops and writes the
//! store, its slab projections and base bricks, and optionally exports the
//! mask. Raw slices are read exactly once: with region growing, pass 1
//! stashes each slice's candidate voxels (cropped to the qualifying
//! rectangle) in a temporary file that pass 2 combines with the final mask.

use crate::grow::{
    grow_with, qualify_value, GrowHooks, GrowParams, GrowReport, SliceBits, TempDir,
};
use crate::store::{Manifest, Rect, StoreWriter};
use crate::{BrickBuilder, Error, Result, SlabBuilder, SliceSource, VoxelData};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// A set of labels, parsed from `3,7-9`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelSet(Vec<(u32, u32)>);

impl LabelSet {
    /// Parses comma-separated labels and inclusive ranges `a-b`.
    pub fn parse(s: &str) -> Result<Self> {
        let bad = |reason: &str| Error::Parse {
            field: "labels",
            value: s.to_string(),
            reason: reason.into(),
        };
        let mut v = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            let a: u32 = a
                .trim()
                .parse()
                .map_err(|_| bad("expected labels like 3,7-9"))?;
            let b: u32 = b
                .trim()
                .parse()
                .map_err(|_| bad("expected labels like 3,7-9"))?;
            if a > b {
                return Err(bad("a range must run low-high"));
            }
            v.push((a, b));
        }
        if v.is_empty() {
            return Err(bad("no label given"));
        }
        Ok(Self(v))
    }
    /// True when label `l` is selected.
    pub fn contains(&self, l: f64) -> bool {
        l >= 0.0
            && l.fract() == 0.0
            && self
                .0
                .iter()
                .any(|&(a, b)| f64::from(a) <= l && l <= f64::from(b))
    }
}

/// How the region of interest is chosen.
#[derive(Debug)]
pub enum Segmentation {
    /// Mask slices (same dimensions); voxels whose label is in the set.
    Mask {
        source: Box<dyn SliceSource>,
        labels: LabelSet,
    },
    /// Seeded region growing.
    Grow(GrowParams),
}

/// Parameters of `prep`.
#[derive(Debug)]
pub struct PrepParams {
    pub out: PathBuf,
    pub segmentation: Segmentation,
    pub brick_size: u32,
    pub slab_min: u32,
    pub slab_max: u32,
    /// Memory budget in bytes (region growing's slab is sized to it).
    pub memory: Option<u64>,
    pub temp_dir: PathBuf,
    /// Write the mask here as NRRD (`.nrrd`) or raw u8 (anything else).
    pub export_mask: Option<PathBuf>,
    /// Crash-test hook: fail after this many stored pieces.
    pub fail_after_pieces: Option<usize>,
    /// Pyramid levels above level 0 (`None`: up to the first level that
    /// fits in one tile).
    pub levels: Option<u32>,
}

impl PrepParams {
    /// Parameters with the CLI's defaults: 32³ bricks, slabs of 8 to 64
    /// slices, no memory budget, no mask export.
    pub fn new(out: PathBuf, segmentation: Segmentation, temp_dir: PathBuf) -> Self {
        Self {
            out,
            segmentation,
            brick_size: 32,
            slab_min: 8,
            slab_max: 64,
            memory: None,
            temp_dir,
            export_mask: None,
            fail_after_pieces: None,
            levels: None,
        }
    }
}

impl Segmentation {
    /// The non-zero voxels of an in-memory volume (it is its own mask).
    pub fn nonzero(volume: crate::Volume) -> Self {
        Segmentation::Mask {
            source: Box::new(crate::OwnedSlices(volume)),
            labels: LabelSet(vec![(1, u32::MAX)]),
        }
    }
}

/// Progress of a run, for bars.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    pub phase: &'static str,
    pub done: u32,
    pub total: u32,
    /// Input bytes read so far.
    pub bytes: u64,
}

/// What `prep` did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PrepReport {
    pub dims: [u32; 3],
    pub voxel: String,
    pub nonempty_voxels: u64,
    pub nonempty_fraction: f64,
    pub input_bytes: u64,
    pub stored_bytes: u64,
    /// 1 − stored/input.
    pub reduction: f64,
    pub slabs: usize,
    pub bricks: usize,
    pub blocks: usize,
    pub block_groups: usize,
    /// Pyramid levels written above level 0.
    pub levels: usize,
    pub grow: Option<GrowReport>,
    /// Slices per region-growing slab actually used.
    pub grow_slab: Option<u32>,
    pub memory_budget: Option<u64>,
    pub seconds: f64,
}

/// Memory `prep` needs beyond region growing's slabs, for slices of
/// `area` voxels of `bpv` bytes: slice buffers, projection counts and
/// labels, the slices in flight to the sink thread, and I/O buffers.
pub fn fixed_memory(area: u64, bpv: u64) -> u64 {
    // Slices, counts and labels; the slice's labelled runs (16 bytes per
    // two voxels at most); the slices in flight to the sink thread.
    area * (4 * bpv + 4 + 8 + 2) + area * 8 + PIPELINE as u64 * area * (1 + bpv) + (8 << 20)
}

/// Runs `prep` on `source`; returns the report and the store's manifest.
pub fn prep(
    source: &mut dyn SliceSource,
    params: PrepParams,
    cancel: Option<&AtomicBool>,
    progress: &mut dyn FnMut(Progress),
) -> Result<(PrepReport, Manifest)> {
    let start = Instant::now();
    let dims = source.dims();
    let voxel = source.voxel_type();
    let area = u64::from(dims[0]) * u64::from(dims[1]);
    let bpv = voxel.bytes() as u64;
    let fixed = fixed_memory(area, bpv);
    if let Some(l) = params.levels.filter(|&l| l > crate::store::MAX_LEVELS) {
        return Err(Error::Parse {
            field: "levels",
            value: l.to_string(),
            reason: format!("at most {}", crate::store::MAX_LEVELS),
        });
    }
    let mut segmentation = params.segmentation;
    let mut grow_slab = None;
    if let Some(budget) = params.memory {
        if budget < fixed {
            return Err(too_little(budget, fixed, "the slice buffers alone"));
        }
        // Brick records are cut after the pieces, one tile layer of slices
        // (side + 2·apron) at a time, when the other buffers are gone,
        // while the pyramid's levels are summed from the same slices.
        let levels = params
            .levels
            .unwrap_or_else(|| crate::store::auto_levels(dims, params.brick_size));
        let cut = u64::from(params.brick_size + 2 * crate::bricksrc::APRON) * area * bpv
            + crate::store::downsampler_memory(dims, voxel, levels)
            + (8 << 20);
        if budget < cut {
            return Err(too_little(
                budget,
                cut,
                "one tile layer of slices for the brick records and the pyramid's sums",
            ));
        }
        if let Segmentation::Grow(g) = &mut segmentation {
            let per = crate::grow::slab_memory(dims[0], dims[1], 1);
            let fits = ((budget - fixed) / per).min(u64::from(u32::MAX)) as u32;
            if fits == 0 {
                return Err(too_little(
                    budget,
                    fixed + per,
                    "one region-growing slab of one slice",
                ));
            }
            g.slab = g.slab.min(fits);
        }
    }
    if let Segmentation::Grow(g) = &segmentation {
        grow_slab = Some(g.slab);
    }
    let seg_text = match &segmentation {
        Segmentation::Mask { source, labels } => {
            format!("mask {} labels {:?}", source.describe(), labels.0)
        }
        Segmentation::Grow(g) => format!(
            "region growing [{}, {}] seeds {:?} {:?} slab {} {:?}",
            g.lo, g.hi, g.seeds, g.connectivity, g.slab, g.empty
        ),
    };
    let mut writer = StoreWriter::create(
        &params.out,
        dims,
        voxel,
        source.spacing(),
        source.describe(),
        seg_text,
        params.brick_size,
    )?;
    if let Some(n) = params.fail_after_pieces {
        writer.inject_failure_after(n);
    }
    if let Some(l) = params.levels {
        writer.set_levels(l)?;
    }
    let sink = Sink {
        writer,
        slabs: SlabBuilder::new(dims[0], dims[1], params.slab_min, params.slab_max),
        bricks: BrickBuilder::new(dims[0], dims[1], params.brick_size),
        export: match &params.export_mask {
            Some(p) => Some(MaskExport::create(p, dims, source.spacing())?),
            None => None,
        },
        regions: Default::default(),
        spans: Vec::new(),
    };
    let total = dims[2];
    let slice_bytes = area * bpv;
    // The sink runs on its own thread, fed in slice order (see `Feed`).
    let (grow_report, sink) = std::thread::scope(|scope| -> Result<_> {
        match segmentation {
            Segmentation::Mask {
                source: mut mask_src,
                labels,
            } => {
                if mask_src.dims() != dims {
                    return Err(Error::Invalid(format!(
                        "{}: mask is {:?}, the volume {:?}",
                        mask_src.describe(),
                        mask_src.dims(),
                        dims
                    )));
                }
                let feed = Feed::spawn(scope, sink, None);
                let mut run = || -> Result<()> {
                    for z in 0..dims[2] {
                        check_cancel(cancel)?;
                        let values = source.read_slice(z)?;
                        let m = mask_src.read_slice(z)?;
                        let mask = SliceBits::from_fn(dims[0] as usize, dims[1] as usize, |i| {
                            labels.contains(qualify_value(&m, i))
                        });
                        feed.send(z, Some(values), mask)?;
                        progress(Progress {
                            phase: "prep",
                            done: z + 1,
                            total,
                            bytes: u64::from(z + 1) * slice_bytes,
                        });
                    }
                    Ok(())
                };
                let ran = run();
                let ((), sink) = feed.finish(ran)?;
                Ok((None, sink))
            }
            Segmentation::Grow(g) => {
                let temp = TempDir::new(&params.temp_dir, "prep")?;
                temp.check_free_space(u64::from(dims[2]) * slice_bytes)?;
                // Both hooks report progress and share the stash (pass 1
                // writes it, pass 2's sink thread reads it back); they
                // never run at the same time.
                let stash = std::cell::RefCell::new(Stash::create(temp.path(), voxel)?);
                let progress = std::cell::RefCell::new(progress);
                let mut waiting = Some(sink);
                let mut feed: Option<Feed<'_>> = None;
                let report = grow_with(
                    source,
                    &g,
                    cancel,
                    GrowHooks {
                        read: &mut |z, values, bits| {
                            stash.borrow_mut().write(values, bits)?;
                            let p = Progress {
                                phase: "read + label",
                                done: z + 1,
                                total,
                                bytes: u64::from(z + 1) * slice_bytes,
                            };
                            (progress.borrow_mut())(p);
                            Ok(())
                        },
                        emit: &mut |z, mask| {
                            if feed.is_none() {
                                let reader = stash
                                    .borrow_mut()
                                    .finish_and_read(dims[0], dims[1], voxel)?;
                                if let Some(sink) = waiting.take() {
                                    feed = Some(Feed::spawn(scope, sink, Some(reader)));
                                }
                            }
                            if let Some(f) = &feed {
                                f.send(z, None, mask.clone())?;
                            }
                            let p = Progress {
                                phase: "mask + store",
                                done: z + 1,
                                total,
                                bytes: u64::from(total) * slice_bytes,
                            };
                            (progress.borrow_mut())(p);
                            Ok(())
                        },
                    },
                );
                let (report, sink) = match (feed, waiting) {
                    (Some(f), _) => f.finish(report)?,
                    (None, Some(sink)) => (report?, sink),
                    (None, None) => {
                        return Err(Error::Invalid("prep lost its store writer".into()))
                    }
                };
                temp.remove()?;
                Ok((Some(report), sink))
            }
        }
    })?;
    let Sink {
        writer,
        slabs,
        bricks,
        export,
        ..
    } = sink;
    let (slabs, blocks) = slabs.finish_with_blocks();
    let mut writer = writer;
    writer.set_blocks(blocks);
    let manifest = writer.finish(&slabs, bricks.finish())?;
    // The mask is published after the store it was made with.
    if let Some(e) = export {
        e.finish()?;
    }
    let s = &manifest.stats;
    let report = PrepReport {
        dims,
        voxel: voxel.name().into(),
        nonempty_voxels: s.nonempty_voxels,
        nonempty_fraction: s.nonempty_voxels as f64 / (area * u64::from(dims[2])) as f64,
        input_bytes: s.input_bytes,
        stored_bytes: s.stored_bytes,
        reduction: 1.0 - s.stored_bytes as f64 / s.input_bytes.max(1) as f64,
        slabs: manifest.slabs.len(),
        bricks: manifest.bricks.len(),
        blocks: manifest.blocks.blocks.len(),
        block_groups: manifest.blocks.groups.len(),
        levels: manifest.levels.len(),
        grow: grow_report,
        grow_slab,
        memory_budget: params.memory,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((report, manifest))
}

fn too_little(budget: u64, need: u64, what: &str) -> Error {
    Error::Parse {
        field: "memory",
        value: format!("{} MiB", budget >> 20),
        reason: format!("too small: {what} need {} MiB", need.div_ceil(1 << 20)),
    }
}

fn check_cancel(cancel: Option<&AtomicBool>) -> Result<()> {
    if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
        return Err(Error::Invalid("interrupted".into()));
    }
    Ok(())
}

/// Everything that consumes final mask slices.
struct Sink {
    writer: StoreWriter,
    slabs: SlabBuilder,
    bricks: BrickBuilder,
    export: Option<MaskExport>,
    /// The current slice's regions and their runs' spans (reused).
    regions: crate::grow::Labels,
    spans: Vec<(usize, usize)>,
}

impl Sink {
    fn add(&mut self, z: u32, values: &VoxelData, mask: &SliceBits) -> Result<()> {
        // One labelling of the slice's regions serves cropping, the slab
        // projections, blocks and bricks: all of them work on its runs.
        crate::grow::label_slice_bits(mask, &mut self.regions);
        self.writer.add_slice_labelled(z, values, &self.regions)?;
        self.slabs.push_labelled(z, &self.regions);
        self.spans.clear();
        self.spans.extend(self.regions.spans());
        self.bricks.push_runs(z, &self.spans);
        if let Some(e) = &mut self.export {
            e.write(mask)?;
        }
        Ok(())
    }
}

/// Mask slices in flight to the sink at most (each holds its mask and
/// values; counted in [`fixed_memory`]).
pub const PIPELINE: usize = 4;

/// A job for the sink thread: slice `z`'s mask, and its values (or `None`:
/// read them from the stash).
struct Job {
    z: u32,
    values: Option<VoxelData>,
    mask: SliceBits,
}

/// The sink on its own thread, fed mask slices in z order through a
/// bounded channel: storing a slice (cropping, slab projections, bricks,
/// blocks, writing) overlaps reading, masking and region growing of the
/// next ones on a second core.
struct Feed<'scope> {
    tx: std::sync::mpsc::SyncSender<Job>,
    worker: std::thread::ScopedJoinHandle<'scope, Result<Sink>>,
    /// A send found the sink gone (it failed; `finish` returns its error).
    stopped: std::cell::Cell<bool>,
}

impl<'scope> Feed<'scope> {
    fn spawn<'env>(
        scope: &'scope std::thread::Scope<'scope, 'env>,
        mut sink: Sink,
        mut stash: Option<StashReader>,
    ) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(PIPELINE);
        let worker = scope.spawn(move || -> Result<Sink> {
            for job in rx {
                let values = match (job.values, stash.as_mut()) {
                    (Some(v), _) => v,
                    (None, Some(r)) => r.next()?,
                    (None, None) => {
                        return Err(Error::Invalid("a slice came without values".into()))
                    }
                };
                sink.add(job.z, &values, &job.mask)?;
            }
            Ok(sink)
        });
        Self {
            tx,
            worker,
            stopped: std::cell::Cell::new(false),
        }
    }

    fn send(&self, z: u32, values: Option<VoxelData>, mask: SliceBits) -> Result<()> {
        self.tx.send(Job { z, values, mask }).map_err(|_| {
            self.stopped.set(true);
            Error::Invalid("the store writer stopped".into())
        })
    }

    /// Waits for the sink to store every slice sent. Returns `ran` (what
    /// fed it) with the sink, or the first error: the sink's when it
    /// stopped the feeding, else `ran`'s.
    fn finish<T>(self, ran: Result<T>) -> Result<(T, Sink)> {
        drop(self.tx);
        let stored = self
            .worker
            .join()
            .unwrap_or_else(|_| Err(Error::Invalid("the store writer panicked".into())));
        match (ran, stored) {
            (Err(_), Err(e)) if self.stopped.get() => Err(e),
            (Err(e), _) => Err(e),
            (Ok(t), stored) => Ok((t, stored?)),
        }
    }
}

/// Pass 1's candidate voxels: per slice the bounding rectangle of its
/// qualifying voxels and the values inside it (little-endian).
struct Stash {
    path: PathBuf,
    out: BufWriter<File>,
    bpv: usize,
}

impl Stash {
    fn create(dir: &Path, voxel: crate::VoxelType) -> Result<Self> {
        let path = dir.join("candidates.bin");
        let f = File::create(&path).map_err(|e| Error::io(&path, e))?;
        Ok(Self {
            path,
            out: BufWriter::with_capacity(1 << 20, f),
            bpv: voxel.bytes(),
        })
    }

    fn write(&mut self, values: &VoxelData, bits: &SliceBits) -> Result<()> {
        let nx = bits.nx;
        let [x0, y0, x1, y1] = bits.bounding().unwrap_or([0; 4]);
        let r = Rect { x0, y0, x1, y1 };
        let bytes = values.le_bytes();
        let mut head = [0u8; 16];
        for (i, v) in [r.x0, r.y0, r.x1, r.y1].into_iter().enumerate() {
            head[4 * i..4 * i + 4].copy_from_slice(&v.to_le_bytes());
        }
        let io = |e| Error::io(&self.path, e);
        self.out.write_all(&head).map_err(io)?;
        for y in r.y0..r.y1 {
            let a = (y as usize * nx + r.x0 as usize) * self.bpv;
            let b = (y as usize * nx + r.x1 as usize) * self.bpv;
            self.out.write_all(&bytes[a..b]).map_err(io)?;
        }
        Ok(())
    }

    fn finish_and_read(
        &mut self,
        nx: u32,
        ny: u32,
        voxel: crate::VoxelType,
    ) -> Result<StashReader> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        let f = File::open(&self.path).map_err(|e| Error::io(&self.path, e))?;
        Ok(StashReader {
            path: self.path.clone(),
            input: BufReader::with_capacity(1 << 20, f),
            nx,
            ny,
            voxel,
        })
    }
}

struct StashReader {
    path: PathBuf,
    input: BufReader<File>,
    nx: u32,
    ny: u32,
    voxel: crate::VoxelType,
}

impl StashReader {
    /// The next slice: candidate values in place, zeros elsewhere.
    fn next(&mut self) -> Result<VoxelData> {
        let bpv = self.voxel.bytes();
        let mut head = [0u8; 16];
        self.input
            .read_exact(&mut head)
            .map_err(|e| Error::io(&self.path, e))?;
        let w = |i: usize| {
            u32::from_le_bytes([
                head[4 * i],
                head[4 * i + 1],
                head[4 * i + 2],
                head[4 * i + 3],
            ])
        };
        let r = Rect {
            x0: w(0),
            y0: w(1),
            x1: w(2),
            y1: w(3),
        };
        let mut full = vec![0u8; self.nx as usize * self.ny as usize * bpv];
        let row = (r.x1 - r.x0) as usize * bpv;
        for y in r.y0..r.y1 {
            let a = (y as usize * self.nx as usize + r.x0 as usize) * bpv;
            self.input
                .read_exact(&mut full[a..a + row])
                .map_err(|e| Error::io(&self.path, e))?;
        }
        Ok(crate::source::decode(
            &full,
            self.voxel,
            crate::Endian::Little,
        ))
    }
}

/// The mask as u8 0/1: a NRRD (`.nrrd`, raw encoding, attached) or plain
/// raw file, written to a temporary name and renamed at the end.
struct MaskExport {
    tmp: PathBuf,
    dst: PathBuf,
    out: BufWriter<File>,
}

impl MaskExport {
    fn create(path: &Path, dims: [u32; 3], spacing: [f32; 3]) -> Result<Self> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = path.with_file_name(format!(".{name}.tmp"));
        let f = File::create(&tmp).map_err(|e| Error::io(path, e))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        if name.to_ascii_lowercase().ends_with(".nrrd") {
            let h = format!(
                "NRRD0004\n# flexblock prep mask: 1 = region of interest\ntype: uchar\ndimension: 3\nsizes: {} {} {}\nspacings: {} {} {}\nencoding: raw\n\n",
                dims[0], dims[1], dims[2], spacing[0], spacing[1], spacing[2]
            );
            out.write_all(h.as_bytes())
                .map_err(|e| Error::io(path, e))?;
        }
        Ok(Self {
            tmp,
            dst: path.to_path_buf(),
            out,
        })
    }
    fn write(&mut self, mask: &SliceBits) -> Result<()> {
        let bytes: Vec<u8> = mask.to_bools().into_iter().map(u8::from).collect();
        self.out
            .write_all(&bytes)
            .map_err(|e| Error::io(&self.dst, e))
    }
    /// Syncs the mask and publishes it by rename (the caller does this
    /// after the store is published), then syncs its directory.
    fn finish(mut self) -> Result<()> {
        self.out.flush().map_err(|e| Error::io(&self.dst, e))?;
        self.out
            .get_ref()
            .sync_all()
            .map_err(|e| Error::io(&self.tmp, e))?;
        std::fs::rename(&self.tmp, &self.dst).map_err(|e| Error::io(&self.dst, e))?;
        let parent = self
            .dst
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        crate::store::sync_dir(parent)
    }
}

impl Drop for MaskExport {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.tmp);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grow::{Connectivity, EmptySlices};
    use crate::store::Store;
    use crate::{Volume, VoxelType};

    /// Counts reads per slice.
    #[derive(Debug)]
    struct Counting<'a> {
        inner: crate::VolumeSlices<'a>,
        reads: Vec<u32>,
    }
    impl SliceSource for Counting<'_> {
        fn dims(&self) -> [u32; 3] {
            self.inner.dims()
        }
        fn voxel_type(&self) -> VoxelType {
            self.inner.voxel_type()
        }
        fn spacing(&self) -> [f32; 3] {
            self.inner.spacing()
        }
        fn describe(&self) -> String {
            self.inner.describe()
        }
        fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
            self.reads[z as usize] += 1;
            self.inner.read_slice(z)
        }
    }

    fn grow_params(dir: &Path, seed: [u32; 3]) -> GrowParams {
        GrowParams {
            channel: Default::default(),
            lo: 60.0,
            hi: 255.0,
            seeds: vec![seed],
            connectivity: Connectivity::Six,
            slab: 5,
            empty: EmptySlices::Break,
            temp_dir: dir.to_path_buf(),
        }
    }

    fn params(out: PathBuf, seg: Segmentation, tmp: &Path) -> PrepParams {
        PrepParams {
            brick_size: 8,
            slab_min: 2,
            slab_max: 8,
            ..PrepParams::new(out, seg, tmp.to_path_buf())
        }
    }

    #[test]
    fn grow_prep_reads_once_and_stores_mask_times_input() {
        let v = crate::procedural::demo(32);
        let dir = tempfile::tempdir().expect("dir");
        let seed = [9, 9, 9]; // inside the big blob
        let mut src = Counting {
            inner: v.slices(),
            reads: vec![0; 32],
        };
        let mut p = params(
            dir.path().join("store"),
            Segmentation::Grow(grow_params(dir.path(), seed)),
            dir.path(),
        );
        let mask_path = dir.path().join("mask.nrrd");
        p.export_mask = Some(mask_path.clone());
        let (report, _) = prep(&mut src, p, None, &mut |_| {}).expect("prep");
        assert!(
            src.reads.iter().all(|&n| n == 1),
            "every raw slice read exactly once: {:?}",
            src.reads
        );
        // The mask from region growing alone, for comparison.
        let mut want = Vec::new();
        crate::grow::grow(
            &mut v.slices(),
            &grow_params(dir.path(), seed),
            None,
            &mut |_, m| {
                want.extend_from_slice(m);
                Ok(())
            },
        )
        .expect("grow");
        let store = Store::open(&dir.path().join("store")).expect("store");
        let VoxelData::U8(all) = &v.data else {
            panic!("u8")
        };
        let area = 32 * 32;
        for z in 0..32u32 {
            let (vals, mask) = store.read_slice(z).expect("slice");
            let zs = z as usize * area;
            assert_eq!(mask, want[zs..zs + area], "mask z={z}");
            let expect: Vec<u8> = (0..area)
                .map(|i| if want[zs + i] { all[zs + i] } else { 0 })
                .collect();
            assert_eq!(vals, VoxelData::U8(expect), "values z={z}");
        }
        assert_eq!(
            report.nonempty_voxels,
            want.iter().filter(|&&b| b).count() as u64
        );
        assert!(report.reduction > 0.5, "{report:?}");
        let exported = Volume::load(
            crate::formats::open_source(&mask_path, None)
                .expect("nrrd")
                .as_mut(),
        )
        .expect("load");
        assert_eq!(
            exported.data,
            VoxelData::U8(want.iter().map(|&b| u8::from(b)).collect())
        );
        // Only the store and the mask are left; temporary files are gone.
        let mut left: Vec<String> = std::fs::read_dir(dir.path())
            .expect("ls")
            .map(|e| e.expect("e").file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, vec!["mask.nrrd", "store"]);
    }

    #[test]
    fn mask_prep_selects_labels_on_the_real_frog() {
        let path = crate::test_data::real_data("frog_tissues.vti");
        let dir = tempfile::tempdir().expect("dir");
        let mut src = crate::formats::open_source(&path, None).expect("vti");
        let mask = crate::formats::open_source(&path, None).expect("vti");
        let seg = Segmentation::Mask {
            source: mask,
            labels: LabelSet::parse("1-29").expect("labels"),
        };
        let mut p = params(dir.path().join("frog"), seg, dir.path());
        p.brick_size = 64;
        p.slab_min = 4;
        p.slab_max = 32;
        let (r, m) = prep(src.as_mut(), p, None, &mut |_| {}).expect("prep");
        assert!((0.03..0.045).contains(&r.nonempty_fraction), "{r:?}");
        // The original reports 68% fewer bytes on average for cropped volumes.
        assert!(r.reduction > 0.68, "cropping removes most bytes: {r:?}");
        assert_eq!(
            m.bricks.iter().map(|b| b.count).sum::<u64>(),
            r.nonempty_voxels
        );
        println!(
            "frog: {:.2}% non-empty, {:.1}% fewer bytes, {} slabs, {} bricks",
            100.0 * r.nonempty_fraction,
            100.0 * r.reduction,
            r.slabs,
            r.bricks
        );
    }

    #[test]
    fn labels_parse_and_budget_errors_name_the_flag() {
        let l = LabelSet::parse("3, 7-9").expect("parse");
        assert!(l.contains(3.0) && l.contains(8.0) && !l.contains(5.0) && !l.contains(7.5));
        assert!(LabelSet::parse("9-7").is_err() && LabelSet::parse("x").is_err());
        let v = crate::procedural::demo(32);
        let dir = tempfile::tempdir().expect("dir");
        let mut p = params(
            dir.path().join("s"),
            Segmentation::Grow(grow_params(dir.path(), [9, 9, 9])),
            dir.path(),
        );
        p.memory = Some(1 << 20);
        let e = prep(&mut v.slices(), p, None, &mut |_| {})
            .expect_err("budget")
            .to_string();
        assert!(e.contains("memory") && e.contains("too small"), "{e}");
    }
}
