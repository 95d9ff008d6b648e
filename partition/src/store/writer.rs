//! Writing a store: pieces as slices arrive, slabs and bricks at the end,
//! the manifest last.

use super::{crop_rects_of, Manifest, Piece, SlabEntry, StoreStats, FORMAT, VERSION};
use crate::{BaseBrick, Error, Result, SlabProjection, VoxelData, VoxelType};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Writes a store directory.
#[derive(Debug)]
pub struct StoreWriter {
    dir: PathBuf,
    pieces: BufWriter<File>,
    offset: u64,
    manifest: Manifest,
    /// Fail (as a crash would) after this many pieces (crash tests).
    fail_after: Option<usize>,
    /// The generation of the complete store this run replaces, if any.
    replaces: Option<u32>,
    /// Pyramid levels above level 0 (`None`: up to one tile, see
    /// `auto_levels`).
    levels: Option<u32>,
    /// The finite extremes of the region's values so far.
    extremes: crate::bricksrc::Range,
    /// Removes this run's files unless the store is published.
    unpublished: Unpublished,
    /// Held until the store is published.
    _lock: super::StoreLock,
}

/// The files of generation `generation` in `dir` that a run is writing:
/// removed when it is dropped before [`Unpublished::published`], so that a
/// run that fails (a full disk, a bad slice) leaves only the store that was
/// there. A killed run's are removed by the next run (`remove_leftovers`).
#[derive(Debug)]
pub(super) struct Unpublished {
    dir: PathBuf,
    generation: Option<u32>,
}

impl Unpublished {
    pub(super) fn new(dir: &Path, generation: u32) -> Self {
        Self {
            dir: dir.to_path_buf(),
            generation: Some(generation),
        }
    }

    /// The run published: its files stay.
    pub(super) fn published(&mut self) {
        self.generation = None;
    }
}

impl Drop for Unpublished {
    fn drop(&mut self) {
        if let Some(g) = self.generation {
            let _ = remove_leftovers(&self.dir, g);
        }
    }
}

/// The data files of a store generation (level files: see `data_files`).
const DATA_FILES: [&str; 5] = [
    "pieces.bin",
    "sps.bin",
    "bricks.bin",
    "ranges.bin",
    "ranges.cache",
];

/// Levels a store can have at most (a side of 2^32 voxels halves to one
/// 8-voxel tile in 29; voxel coordinates shift by the level, so it stays
/// below 32).
pub const MAX_LEVELS: u32 = 31;

/// Every data file name a store generation may hold: [`DATA_FILES`], and
/// each level's bricks, ranges and scratch slices.
pub(super) fn data_files() -> impl Iterator<Item = String> {
    let levels = (1..=MAX_LEVELS).flat_map(|l| {
        ["bricks.bin", "ranges.bin", "levels.tmp"].map(|b| super::manifest::level_file(b, l))
    });
    DATA_FILES.iter().map(|s| s.to_string()).chain(levels)
}

impl StoreWriter {
    /// Starts a store in `dir` (created if missing). A complete store
    /// already there stays untouched and valid: this run writes the other
    /// generation's data files beside it, and [`StoreWriter::finish`]
    /// publishes them by replacing the manifest atomically, then removes
    /// the old files. Nothing there, or an interrupted first run (no
    /// manifest), is written from scratch; a manifest that cannot be read
    /// stops the run and is left as it is. The store's lock is held from
    /// here until the writer is dropped: a second writer fails at once.
    pub fn create(
        dir: &Path,
        dims: [u32; 3],
        voxel: VoxelType,
        spacing: [f32; 3],
        source: String,
        segmentation: String,
        brick_size: u32,
    ) -> Result<Self> {
        let lock = super::StoreLock::acquire(dir)?;
        let replaces = replaced_generation(dir)?;
        let generation = replaces.map_or(0, |g| u32::from(g == 0));
        remove_leftovers(dir, generation)?;
        sync_dir(dir)?;
        let path = dir.join(super::manifest::file_of("pieces.bin", generation));
        let f = File::create(&path).map_err(|e| Error::io(&path, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            pieces: BufWriter::with_capacity(1 << 20, f),
            offset: 0,
            manifest: Manifest {
                format: FORMAT.into(),
                version: VERSION,
                generation,
                dims,
                voxel,
                spacing,
                source,
                segmentation,
                brick_size,
                stats: StoreStats {
                    input_bytes: dims.iter().map(|&d| u64::from(d)).product::<u64>()
                        * voxel.bytes() as u64,
                    ..Default::default()
                },
                pieces: Vec::new(),
                slabs: Vec::new(),
                bricks: Vec::new(),
                blocks: Default::default(),
                records: Vec::new(),
                ranges: None,
                levels: Vec::new(),
                histogram: None,
            },
            fail_after: None,
            replaces,
            levels: None,
            extremes: crate::bricksrc::Range::EMPTY,
            unpublished: Unpublished::new(dir, generation),
            _lock: lock,
        })
    }

    /// Makes the writer fail, as a crash midway would, once `pieces` pieces
    /// are written: the hook for crash tests (the CLI sets it from
    /// `FLEXBLOCK_INJECT_STORE_FAILURE_AFTER`).
    pub fn inject_failure_after(&mut self, pieces: usize) {
        self.fail_after = Some(pieces);
    }

    /// Asks for `levels` pyramid levels above level 0 instead of the
    /// default (up to the first level that fits in one tile).
    pub fn set_levels(&mut self, levels: u32) -> Result<()> {
        if levels > MAX_LEVELS {
            return Err(Error::Parse {
                field: "levels",
                value: levels.to_string(),
                reason: format!("at most {MAX_LEVELS}"),
            });
        }
        self.levels = Some(levels);
        Ok(())
    }

    /// Crops slice `z` by the store's rule and appends its pieces: values
    /// outside the mask are stored as 0, and the mask bits are kept.
    pub fn add_slice(&mut self, z: u32, values: &VoxelData, mask: &[bool]) -> Result<()> {
        let [nx, ny, _] = self.manifest.dims;
        let mut regions = crate::grow::Labels::default();
        crate::grow::label_slice(mask, nx as usize, ny as usize, &mut regions);
        self.add_slice_labelled(z, values, &regions)
    }

    /// [`StoreWriter::add_slice`] with the mask's 8-connected regions
    /// (`label_slice`) already computed (prep labels each slice once for
    /// cropping and slab projections): the mask is the regions' runs.
    pub(crate) fn add_slice_labelled(
        &mut self,
        z: u32,
        values: &VoxelData,
        regions: &crate::grow::Labels,
    ) -> Result<()> {
        let [nx, _, _] = self.manifest.dims;
        let bpv = self.manifest.voxel.bytes();
        let bytes = values.le_bytes();
        for rect in crop_rects_of(regions, nx as usize) {
            if self
                .fail_after
                .is_some_and(|n| self.manifest.pieces.len() >= n)
            {
                return Err(Error::Invalid(format!(
                    "{}: injected failure after {} pieces",
                    self.dir.display(),
                    self.manifest.pieces.len()
                )));
            }
            // The piece: the rectangle's values (0 outside the mask), then
            // one bit per voxel, filled from the mask's runs in each row.
            let area = rect.area() as usize;
            let w = (rect.x1 - rect.x0) as usize;
            let mut buf = vec![0u8; area * bpv + area.div_ceil(8)];
            let (vals, bits) = buf.split_at_mut(area * bpv);
            for y in rect.y0..rect.y1 {
                let row = (y * nx) as usize;
                for r in regions.runs_in(row, row + nx as usize) {
                    let a = (r.start - row).max(rect.x0 as usize);
                    let b = (r.start - row + r.len as usize).min(rect.x1 as usize);
                    if a >= b {
                        continue;
                    }
                    let k0 = (y - rect.y0) as usize * w + (a - rect.x0 as usize);
                    let run = &bytes[(row + a) * bpv..(row + b) * bpv];
                    vals[k0 * bpv..(k0 + b - a) * bpv].copy_from_slice(run);
                    include_run(&mut self.extremes, self.manifest.voxel, run);
                    for k in k0..k0 + b - a {
                        bits[k / 8] |= 1 << (k % 8);
                    }
                    self.manifest.stats.nonempty_voxels += (b - a) as u64;
                }
            }
            let path = self.dir.join(self.manifest.file("pieces.bin"));
            store_write(&mut self.pieces, &path, &buf)?;
            self.manifest.pieces.push(Piece {
                z,
                rect,
                offset: self.offset,
                len: buf.len() as u64,
                crc32: crc32fast::hash(&buf),
            });
            self.offset += buf.len() as u64;
        }
        Ok(())
    }

    /// Records the blocks and block groups (published with the manifest).
    pub fn set_blocks(&mut self, blocks: crate::Blocks) {
        self.manifest.blocks = blocks;
    }

    /// Syncs the data, writes the slabs, the base bricks, the brick records
    /// and their block ranges (cut from the pieces just written, one tile
    /// layer of slices in memory), and publishes the manifest by atomic
    /// rename. Returns it.
    pub fn finish(mut self, slabs: &[SlabProjection], bricks: Vec<BaseBrick>) -> Result<Manifest> {
        let pieces_path = self.dir.join(self.manifest.file("pieces.bin"));
        self.pieces
            .flush()
            .map_err(|e| Error::io(&pieces_path, e))?;
        self.pieces
            .get_ref()
            .sync_all()
            .map_err(|e| Error::io(&pieces_path, e))?;
        let sps_path = self.dir.join(self.manifest.file("sps.bin"));
        let mut sps = BufWriter::new(File::create(&sps_path).map_err(|e| Error::io(&sps_path, e))?);
        let mut at = 0u64;
        for s in slabs {
            let bytes: Vec<u8> = s.counts.iter().flat_map(|c| c.to_le_bytes()).collect();
            store_write(&mut sps, &sps_path, &bytes)?;
            self.manifest.slabs.push(SlabEntry {
                z0: s.z0,
                z1: s.z1,
                bbox: s.bbox,
                offset: at,
                len: bytes.len() as u64,
                crc32: crc32fast::hash(&bytes),
            });
            at += bytes.len() as u64;
        }
        sps.flush().map_err(|e| Error::io(&sps_path, e))?;
        sps.get_ref()
            .sync_all()
            .map_err(|e| Error::io(&sps_path, e))?;
        self.manifest.bricks = bricks;
        self.manifest.stats.stored_bytes = self.offset;
        let partial = super::Store::from_parts(&self.dir, self.manifest.clone());
        let m = &self.manifest;
        let levels = self
            .levels
            .unwrap_or_else(|| super::auto_levels(m.dims, m.brick_size));
        let extremes = (!self.extremes.is_empty()).then_some((self.extremes.lo, self.extremes.hi));
        super::bricks::write_records(&partial, &mut self.manifest, levels, extremes)?;
        publish(
            &self.dir,
            &self.manifest,
            self.replaces,
            &mut self.unpublished,
        )?;
        Ok(self.manifest)
    }
}

/// Writes `bytes` to `out`, a store file at `path`: every write of a
/// store's data goes through here, so that `FLEXBLOCK_FAIL_WRITE_AFTER=N`
/// can make the N-th write of the process and all after it fail as a full
/// disk would (ENOSPC) — the hook of the tests that a run failing at any
/// write leaves the old store as it was.
pub(crate) fn store_write(out: &mut impl Write, path: &Path, bytes: &[u8]) -> Result<()> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static WRITES: AtomicU64 = AtomicU64::new(0);
    static FAIL_AT: std::sync::OnceLock<Option<u64>> = std::sync::OnceLock::new();
    let fail_at = *FAIL_AT.get_or_init(|| {
        std::env::var("FLEXBLOCK_FAIL_WRITE_AFTER")
            .ok()
            .and_then(|v| v.parse().ok())
    });
    let n = WRITES.fetch_add(1, Ordering::Relaxed) + 1;
    if fail_at.is_some_and(|f| n >= f) {
        const ENOSPC: i32 = 28;
        return Err(Error::io(path, std::io::Error::from_raw_os_error(ENOSPC)));
    }
    out.write_all(bytes).map_err(|e| Error::io(path, e))
}

/// Removes what an interrupted run left for generation `generation`: its
/// data files (they are written anew) and an unpublished manifest.
pub(super) fn remove_leftovers(dir: &Path, generation: u32) -> Result<()> {
    for base in data_files() {
        remove_if_present(&dir.join(super::manifest::file_of(&base, generation)))?;
    }
    remove_if_present(&dir.join("manifest.json.tmp"))
}

/// Publishes `manifest`, whose data files are complete and synced, in
/// `dir` by atomic rename, then removes the files of generation `replaces`
/// (the store it replaced, if any).
pub(super) fn publish(
    dir: &Path,
    manifest: &Manifest,
    replaces: Option<u32>,
    unpublished: &mut Unpublished,
) -> Result<()> {
    let text = serde_json::to_string(manifest).map_err(|e| Error::Invalid(e.to_string()))?;
    let tmp = dir.join("manifest.json.tmp");
    let dst = dir.join("manifest.json");
    {
        let mut f = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        store_write(&mut f, &tmp, text.as_bytes())?;
        f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    }
    // The switch: before this rename the old store (if any) opens, after
    // it the new one; both are complete on disk.
    std::fs::rename(&tmp, &dst).map_err(|e| Error::io(&dst, e))?;
    // From here the new store is the one that opens: its files stay.
    unpublished.published();
    sync_dir(dir)?;
    if let Some(old) = replaces.filter(|&g| g != manifest.generation) {
        for base in data_files() {
            remove_if_present(&dir.join(super::manifest::file_of(&base, old)))?;
        }
        sync_dir(dir)?;
    }
    Ok(())
}

/// The generation of the complete store in `dir` a run replaces: `None`
/// when there is none (no manifest: nothing there, or an interrupted first
/// run). A manifest that is there but cannot be read (damaged, a newer
/// version, an I/O error) stops the run: the store is left as it is.
fn replaced_generation(dir: &Path) -> Result<Option<u32>> {
    let mpath = dir.join("manifest.json");
    match std::fs::metadata(&mpath) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(&mpath, e)),
        Ok(_) => {}
    }
    match super::Store::open_manifest(dir) {
        Ok(s) => Ok(Some(s.manifest.generation)),
        Err(e) => Err(Error::Invalid(format!(
            "{}: a store is there whose manifest cannot be read ({e}); it is left as it is: write to another directory, or move it away first",
            dir.display()
        ))),
    }
}

/// Removes `path` unless it is already gone.
pub(super) fn remove_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(path, e)),
        _ => Ok(()),
    }
}

pub(crate) fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| Error::io(dir, e))
}

/// Widens `r` by the finite values rendering sees in a run of voxel bytes.
fn include_run(r: &mut crate::bricksrc::Range, voxel: VoxelType, run: &[u8]) {
    let mut vals = [0f32; 256];
    for chunk in run.chunks(256 * voxel.bytes()) {
        let n = chunk.len() / voxel.bytes();
        crate::bricksrc::voxel_values(voxel, chunk, &mut vals[..n]);
        for &v in &vals[..n] {
            if v.is_finite() {
                r.include(v);
            }
        }
    }
}
