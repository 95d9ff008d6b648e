//! Bricks out of a store (docs/algorithms.md §12). Version 2 keeps one record
//! per tile that can hold data in `bricks.bin`, so a brick is one read, and
//! the block ranges in `ranges.bin`; `prep` cuts both from the cropped
//! slices it has just written, one tile layer at a time. A version-1 store
//! still renders: bricks are cut from the pieces row by row (cost in
//! proportion to the brick), and its ranges are computed once and cached
//! beside the store in `ranges.cache`.
//!
//! Rendering opens a store without reading its data; each record's (or, in
//! version 1, each piece's) checksum is verified when it is first read.

use super::manifest::level_file;
use super::pyramid::{level_spacing, read_scratch_slice, Downsampler, LevelSlices};
use super::writer::store_write;
use super::{BrickRecord, Histogram, LevelEntry, Manifest, RangesEntry, Store, HISTOGRAM_BINS};
use crate::bricksrc::{
    cut_layers, data_tiles, fill_record, voxel_values, BlockRanges, BrickLayout, BrickSource,
};
use crate::{BaseBrick, Box3, Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// The store's brick layout, or why it has none.
pub(super) fn layout_of(m: &Manifest) -> Result<BrickLayout> {
    BrickLayout::new(m.dims, m.voxel, m.spacing, m.brick_size)
}

/// Writes `bricks.bin` and `ranges.bin` for the store in `dir` whose pieces
/// are complete, and the pyramid's `levels` levels above them (each
/// `bricks.L<l>.bin`, `ranges.L<l>.bin`), all from one pass over the
/// pieces; records them and the histogram of the region's values, whose
/// finite extremes are `extremes`, in `manifest` (synced before return).
/// Stores whose brick size is not a multiple of 8 get no records.
pub(super) fn write_records(
    store: &Store,
    manifest: &mut Manifest,
    levels: u32,
    extremes: Option<(f32, f32)>,
) -> Result<()> {
    pyramid_pass(store, manifest, levels, extremes, true)
}

/// Writes the pyramid's `levels` levels and the histogram (over
/// `extremes`) of the store whose level 0 is complete, from one pass over
/// its pieces; records them in `manifest`.
pub(super) fn write_levels(
    store: &Store,
    manifest: &mut Manifest,
    levels: u32,
    extremes: Option<(f32, f32)>,
) -> Result<()> {
    pyramid_pass(store, manifest, levels, extremes, false)
}

/// One pass over the pieces of `store` in z order: level 0's records cut
/// (`cut_level0`), the pyramid's levels summed and cut, the histogram
/// binned.
fn pyramid_pass(
    store: &Store,
    manifest: &mut Manifest,
    levels: u32,
    extremes: Option<(f32, f32)>,
    cut_level0: bool,
) -> Result<()> {
    let Ok(layout) = layout_of(manifest) else {
        return Ok(());
    };
    let dir = store.dir();
    let scratch = |l: u32| dir.join(manifest.file(&level_file("levels.tmp", l)));
    // Every level's scratch slices go when this returns, whatever happens.
    let _scratch = ScratchFiles((1..=levels).map(scratch).collect());
    let mut down = Downsampler::new(manifest.dims, manifest.voxel, levels, scratch)?;
    let mut hist = extremes.map(|(min, max)| Histogram {
        min,
        max,
        bins: vec![0; HISTOGRAM_BINS],
        non_finite: 0,
    });
    // Every slice reaches the downsampler and the histogram in z order,
    // also those of tile layers whose records are all 0 (cut_layers reads
    // the others, in increasing z).
    let mut feed = SliceFeed {
        store,
        next: 0,
        down: &mut down,
        hist: hist.as_mut(),
    };
    if cut_level0 {
        let wanted = data_tiles(&layout, &manifest.bricks);
        let files = (manifest.file("bricks.bin"), manifest.file("ranges.bin"));
        let (records, ranges) = write_bricks(dir, files, &layout, &wanted, |z, buf| {
            feed.read(z, buf).map(std::borrow::Cow::Owned)
        })?;
        manifest.records = records;
        manifest.ranges = Some(ranges);
    }
    let mut spare = Vec::new();
    for z in feed.next..manifest.dims[2] {
        spare = feed.read(z, spare)?;
    }
    manifest.histogram = hist;
    manifest.levels = Vec::new();
    for level in down.finish()? {
        let entry = write_level(store, manifest, &layout, &level)?;
        super::writer::remove_if_present(&level.path)?;
        manifest.levels.push(entry);
    }
    Ok(())
}

/// The finite extremes of the region's values in `store` (one pass over
/// its pieces; `None` when the region holds no finite value).
pub(super) fn region_extremes(store: &Store) -> Result<Option<(f32, f32)>> {
    let voxel = store.manifest.voxel;
    let bpv = voxel.bytes();
    let mut r = crate::bricksrc::Range::EMPTY;
    let mut vals = [0f32; 256];
    let mut buf = Vec::new();
    for z in 0..store.manifest.dims[2] {
        buf = store.read_slice_with(z, buf, &mut |piece, bits| {
            for (c, chunk) in piece.chunks(256 * bpv).enumerate() {
                let n = chunk.len() / bpv;
                voxel_values(voxel, chunk, &mut vals[..n]);
                for (k, &v) in vals[..n].iter().enumerate() {
                    let i = c * 256 + k;
                    if bits[i / 8] >> (i % 8) & 1 == 1 && v.is_finite() {
                        r.include(v);
                    }
                }
            }
        })?;
    }
    Ok((!r.is_empty()).then_some((r.lo, r.hi)))
}

/// Scratch files removed on drop (what is already gone is fine).
struct ScratchFiles(Vec<PathBuf>);

impl Drop for ScratchFiles {
    fn drop(&mut self) {
        for p in &self.0 {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Level-0 slices read in increasing z, each handed to the downsampler
/// and the histogram once, those skipped over read on the way.
struct SliceFeed<'a> {
    store: &'a Store,
    next: u32,
    down: &'a mut Downsampler,
    hist: Option<&'a mut Histogram>,
}

impl SliceFeed<'_> {
    /// Slice `z` (into `buf`'s allocation), after every slice before it.
    fn read(&mut self, z: u32, mut buf: Vec<u8>) -> Result<Vec<u8>> {
        while self.next < z {
            buf = self.one(self.next, buf)?;
        }
        self.one(z, buf)
    }

    fn one(&mut self, z: u32, buf: Vec<u8>) -> Result<Vec<u8>> {
        let voxel = self.store.manifest.voxel;
        let hist = &mut self.hist;
        let slice = self.store.read_slice_with(z, buf, &mut |vals, bits| {
            if let Some(h) = hist.as_deref_mut() {
                add_to_histogram(h, voxel, vals, bits);
            }
        })?;
        self.down.push(z, &slice)?;
        self.next = z + 1;
        Ok(slice)
    }
}

/// Adds a piece's values inside its mask (`bits`, one per voxel) to `h`.
fn add_to_histogram(h: &mut Histogram, voxel: crate::VoxelType, vals: &[u8], bits: &[u8]) {
    let bpv = voxel.bytes();
    let mut row = [0f32; 256];
    for (c, chunk) in vals.chunks(256 * bpv).enumerate() {
        let n = chunk.len() / bpv;
        voxel_values(voxel, chunk, &mut row[..n]);
        for (k, &v) in row[..n].iter().enumerate() {
            let i = c * 256 + k;
            if bits[i / 8] >> (i % 8) & 1 == 0 {
                continue;
            }
            if v.is_finite() {
                let b = h.bin_of(v);
                h.bins[b] += 1;
            } else {
                h.non_finite += 1;
            }
        }
    }
}

/// Cuts level `level`'s bricks from its scratch slices into its files.
fn write_level(
    store: &Store,
    manifest: &Manifest,
    base: &BrickLayout,
    level: &LevelSlices,
) -> Result<LevelEntry> {
    let layout = BrickLayout::new(
        level.dims,
        base.voxel,
        level_spacing(base.spacing, level.level),
        base.tile,
    )?;
    let bricks = level_bricks(&manifest.bricks, level.level);
    let wanted = data_tiles(&layout, &bricks);
    let f = File::open(&level.path).map_err(|e| Error::io(&level.path, e))?;
    let slice_bytes = level.dims[0] as usize * level.dims[1] as usize * base.voxel.bytes();
    let files = (
        manifest.file(&level_file("bricks.bin", level.level)),
        manifest.file(&level_file("ranges.bin", level.level)),
    );
    let (records, ranges) = write_bricks(store.dir(), files, &layout, &wanted, |z, buf| {
        read_scratch_slice(&f, &level.path, z, slice_bytes, buf).map(std::borrow::Cow::Owned)
    })?;
    Ok(LevelEntry {
        level: level.level,
        dims: level.dims,
        records,
        ranges,
    })
}

/// The base bricks' tight boxes at level `l`: a level-`l` voxel can hold
/// data only where one of its level-0 voxels does.
pub(crate) fn level_bricks(bricks: &[BaseBrick], l: u32) -> Vec<BaseBrick> {
    bricks
        .iter()
        .filter(|b| !b.bbox.is_empty())
        .map(|b| {
            // Only the box matters to `data_tiles`.
            let mut b = *b;
            b.bbox = Box3::new(
                b.bbox.lo.map(|v| v >> l),
                b.bbox.hi.map(|v| ((v - 1) >> l) + 1),
            );
            b
        })
        .collect()
}

/// Cuts the records of the `wanted` tiles of `layout` from the slices
/// `read_slice` yields and writes them and their block ranges to `files`
/// (bricks, ranges) in `dir`, synced; returns what the manifest lists.
fn write_bricks<'a>(
    dir: &Path,
    (bricks, ranges_file): (String, String),
    layout: &BrickLayout,
    wanted: &[bool],
    read_slice: impl FnMut(u32, Vec<u8>) -> Result<std::borrow::Cow<'a, [u8]>>,
) -> Result<(Vec<BrickRecord>, RangesEntry)> {
    let path = dir.join(bricks);
    let mut out = BufWriter::with_capacity(
        1 << 20,
        File::create(&path).map_err(|e| Error::io(&path, e))?,
    );
    let mut ranges = BlockRanges::new(*layout);
    let mut records = Vec::new();
    let mut offset = 0u64;
    cut_layers(layout, wanted, read_slice, |b| {
        store_write(&mut out, &path, b.record)?;
        records.push(BrickRecord {
            tile: b.tile,
            offset,
            crc32: crc32fast::hash(b.record),
        });
        offset += b.record.len() as u64;
        ranges.insert(b.tile, b.ranges)
    })?;
    out.flush().map_err(|e| Error::io(&path, e))?;
    out.get_ref().sync_all().map_err(|e| Error::io(&path, e))?;
    let bytes = ranges.to_bytes();
    let rpath = dir.join(ranges_file);
    let mut f = File::create(&rpath).map_err(|e| Error::io(&rpath, e))?;
    store_write(&mut f, &rpath, &bytes)?;
    f.sync_all().map_err(|e| Error::io(&rpath, e))?;
    Ok((
        records,
        RangesEntry {
            len: bytes.len() as u64,
            crc32: crc32fast::hash(&bytes),
        },
    ))
}

/// Checks `bricks.bin` and `ranges.bin` (version 2), and every level's
/// (version 3), against the manifest.
pub(super) fn verify_records(store: &Store) -> Result<()> {
    let m = &store.manifest;
    // Level 0 has no records in version 1 (or without a renderable brick
    // size); the pyramid's levels are checked regardless.
    let first = u32::from(m.records.is_empty());
    for level in first..=m.levels.len() as u32 {
        let (layout, records, _) = level_of(store, level)?;
        let bricks = StoreBricks::records_file(store, &layout, level, records)?;
        let mut buf = vec![0u8; layout.record_bytes()];
        for (i, r) in records.iter().enumerate() {
            read_record(&bricks, r, i, &mut buf)?;
        }
        read_ranges(store, &layout, level)?;
    }
    Ok(())
}

/// Level `level` of `store`: its layout, brick records and ranges entry.
fn level_of(
    store: &Store,
    level: u32,
) -> Result<(BrickLayout, &[BrickRecord], Option<&RangesEntry>)> {
    let m = &store.manifest;
    let base = layout_of(m)?;
    if level == 0 {
        return Ok((base, &m.records, m.ranges.as_ref()));
    }
    let Some(e) = m.levels.get(level as usize - 1) else {
        return Err(Error::Invalid(format!(
            "{}: the store has no level {level} (it has levels 0 to {}); add levels with `flexblock pyramid {} --levels {level}`",
            store.dir().display(),
            m.levels.len(),
            store.dir().display(),
        )));
    };
    let mpath = store.dir().join("manifest.json");
    if e.level != level || e.dims != super::level_dims(m.dims, level) {
        return Err(Error::Invalid(format!(
            "{}: level entry {} is level {} of {:?} voxels; level {level} of this store is {:?}",
            mpath.display(),
            level - 1,
            e.level,
            e.dims,
            super::level_dims(m.dims, level)
        )));
    }
    let layout = BrickLayout::new(
        e.dims,
        m.voxel,
        level_spacing(m.spacing, level),
        m.brick_size,
    )?;
    Ok((layout, &e.records, Some(&e.ranges)))
}

fn read_record(f: &(File, PathBuf), r: &BrickRecord, i: usize, buf: &mut [u8]) -> Result<()> {
    f.0.read_exact_at(buf, r.offset)
        .map_err(|e| Error::io(&f.1, e))?;
    if crc32fast::hash(buf) != r.crc32 {
        return Err(Error::Invalid(format!(
            "{}: brick record {i} (tile {:?}, offset {}): checksum mismatch",
            f.1.display(),
            r.tile,
            r.offset
        )));
    }
    Ok(())
}

fn read_ranges(store: &Store, layout: &BrickLayout, level: u32) -> Result<BlockRanges> {
    let (_, records, entry) = level_of(store, level)?;
    let path = store.file(&level_file("ranges.bin", level));
    let entry = entry.ok_or_else(|| {
        Error::Invalid(format!(
            "{}: manifest lists no block ranges",
            path.display()
        ))
    })?;
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
    if bytes.len() as u64 != entry.len || crc32fast::hash(&bytes) != entry.crc32 {
        return Err(Error::Invalid(format!(
            "{}: {} bytes, checksum {:08x}; the manifest lists {} bytes, {:08x}",
            path.display(),
            bytes.len(),
            crc32fast::hash(&bytes),
            entry.len,
            entry.crc32
        )));
    }
    let tiles: Vec<[u32; 3]> = records.iter().map(|r| r.tile).collect();
    BlockRanges::from_bytes(*layout, &tiles, &bytes)
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

/// A store served as bricks.
#[derive(Debug)]
pub struct StoreBricks {
    store: Store,
    /// The pyramid level served (0: full resolution).
    level: u32,
    layout: BrickLayout,
    ranges: BlockRanges,
    kind: Kind,
}

#[derive(Debug)]
enum Kind {
    /// Version 2: record index per tile (u32::MAX: none) and first-read flags.
    Records {
        file: (File, PathBuf),
        by_tile: Vec<u32>,
        verified: Vec<AtomicBool>,
    },
    /// Version 1: pieces per slice and first-read flags per piece.
    Rows {
        file: (File, PathBuf),
        by_z: Vec<Vec<usize>>,
        verified: Vec<AtomicBool>,
    },
}

impl StoreBricks {
    /// Opens the store in `dir` for rendering (manifest and sizes checked,
    /// data verified as it is first read). A version-1 store's ranges come
    /// from `ranges.cache`, computed now (one pass over the pieces) when
    /// missing or stale.
    pub fn open(dir: &Path) -> Result<Self> {
        Self::open_level(dir, 0)
    }

    /// Opens pyramid level `level` of the store in `dir` (0: as
    /// [`StoreBricks::open`]); a level the store lacks is an error naming
    /// `flexblock pyramid`. Its layout has the level's dimensions and
    /// spacing (voxel `i` centred at `(i + ½)·2^level − ½` level-0 voxels).
    pub fn open_level(dir: &Path, level: u32) -> Result<Self> {
        let store = Store::open_manifest(dir)?;
        if level > 0 {
            let (layout, records, _) = level_of(&store, level)?;
            let file = Self::records_file(&store, &layout, level, records)?;
            let (by_tile, verified) = index_records(dir, &layout, records)?;
            let ranges = read_ranges(&store, &layout, level)?;
            return Ok(Self {
                store,
                level,
                layout,
                ranges,
                kind: Kind::Records {
                    file,
                    by_tile,
                    verified,
                },
            });
        }
        let m = &store.manifest;
        let layout = layout_of(m).map_err(|e| {
            Error::Invalid(format!(
                "{}: bricks of {}³ cannot be rendered ({e}); run prep with --brick 64",
                dir.display(),
                m.brick_size
            ))
        })?;
        let (ranges, kind) = if m.version >= 2 && m.ranges.is_some() {
            let file = Self::records_file(&store, &layout, 0, &m.records)?;
            let (by_tile, verified) = index_records(dir, &layout, &m.records)?;
            (
                read_ranges(&store, &layout, 0)?,
                Kind::Records {
                    file,
                    by_tile,
                    verified,
                },
            )
        } else {
            let path = dir.join(m.file("pieces.bin"));
            let f = File::open(&path).map_err(|e| Error::io(&path, e))?;
            let size = f.metadata().map_err(|e| Error::io(&path, e))?.len();
            let bpv = m.voxel.bytes() as u64;
            let mut by_z = vec![Vec::new(); m.dims[2] as usize];
            for (i, p) in m.pieces.iter().enumerate() {
                let r = p.rect;
                let area = r.area();
                if p.z >= m.dims[2]
                    || r.x1 > m.dims[0]
                    || r.y1 > m.dims[1]
                    || p.len != area * bpv + area.div_ceil(8)
                    || p.offset.checked_add(p.len).is_none_or(|end| end > size)
                {
                    return Err(
                        store.bad_piece(i, "rectangle, length or offset does not fit the store")
                    );
                }
                by_z[p.z as usize].push(i);
            }
            let verified = m.pieces.iter().map(|_| AtomicBool::new(false)).collect();
            (
                v1_ranges(&store, &layout)?,
                Kind::Rows {
                    file: (f, path),
                    by_z,
                    verified,
                },
            )
        };
        Ok(Self {
            store,
            level: 0,
            layout,
            ranges,
            kind,
        })
    }

    fn records_file(
        store: &Store,
        layout: &BrickLayout,
        level: u32,
        records: &[BrickRecord],
    ) -> Result<(File, PathBuf)> {
        let path = store.file(&level_file("bricks.bin", level));
        let f = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let size = f.metadata().map_err(|e| Error::io(&path, e))?.len();
        let need = records.len() as u64 * layout.record_bytes() as u64;
        if size != need {
            return Err(Error::FileSize {
                path,
                what: format!("{} brick records", records.len()),
                expected: need,
                actual: size,
            });
        }
        Ok((f, path))
    }

    /// The store's manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.store.manifest
    }

    /// True when bricks are single records (version 2).
    pub fn has_records(&self) -> bool {
        matches!(self.kind, Kind::Records { .. })
    }

    /// The pyramid level served.
    pub fn level(&self) -> u32 {
        self.level
    }

    /// The records of the level served.
    fn records(&self) -> &[BrickRecord] {
        match self.level {
            0 => &self.store.manifest.records,
            l => &self.store.manifest.levels[l as usize - 1].records,
        }
    }
}

/// Per tile of `layout`, the index of its record (`u32::MAX`: none), and
/// a first-read flag per record; a record outside the grid is an error.
fn index_records(
    dir: &Path,
    layout: &BrickLayout,
    records: &[BrickRecord],
) -> Result<(Vec<u32>, Vec<AtomicBool>)> {
    let mut by_tile = vec![u32::MAX; layout.tile_count()];
    for (i, r) in records.iter().enumerate() {
        if (0..3).any(|a| r.tile[a] >= layout.tiles()[a]) {
            return Err(Error::Invalid(format!(
                "{}: brick record {i}: tile {:?} outside the grid {:?}",
                dir.join("manifest.json").display(),
                r.tile,
                layout.tiles()
            )));
        }
        by_tile[layout.tile_index(r.tile)] = i as u32;
    }
    let verified = records.iter().map(|_| AtomicBool::new(false)).collect();
    Ok((by_tile, verified))
}

impl BrickSource for StoreBricks {
    fn layout(&self) -> &BrickLayout {
        &self.layout
    }

    fn ranges(&self) -> &BlockRanges {
        &self.ranges
    }

    fn read_brick(&self, t: [u32; 3], out: &mut [u8]) -> Result<()> {
        match &self.kind {
            Kind::Records {
                file,
                by_tile,
                verified,
            } => {
                let i = by_tile[self.layout.tile_index(t)];
                if i == u32::MAX {
                    // No record: the tile and its apron hold only 0.
                    out.fill(0);
                    return Ok(());
                }
                let r = &self.records()[i as usize];
                if verified[i as usize].load(Ordering::Acquire) {
                    return file
                        .0
                        .read_exact_at(out, r.offset)
                        .map_err(|e| Error::io(&file.1, e));
                }
                read_record(file, r, i as usize, out)?;
                verified[i as usize].store(true, Ordering::Release);
                Ok(())
            }
            Kind::Rows {
                file,
                by_z,
                verified,
            } => {
                let m = &self.store.manifest;
                let bpv = m.voxel.bytes();
                fill_record(&self.layout, t, out, |x0, x1, y, z, line| {
                    line.fill(0);
                    for &i in &by_z[z as usize] {
                        let p = &m.pieces[i];
                        let r = p.rect;
                        let (a, b) = (x0.max(r.x0), x1.min(r.x1));
                        if y < r.y0 || y >= r.y1 || a >= b {
                            continue;
                        }
                        if !verified[i].load(Ordering::Acquire) {
                            let mut whole = vec![0u8; p.len as usize];
                            file.0
                                .read_exact_at(&mut whole, p.offset)
                                .map_err(|e| Error::io(&file.1, e))?;
                            if crc32fast::hash(&whole) != p.crc32 {
                                return Err(self.store.bad_piece(i, "checksum mismatch"));
                            }
                            verified[i].store(true, Ordering::Release);
                        }
                        let w = u64::from(r.x1 - r.x0);
                        let at =
                            p.offset + (u64::from(y - r.y0) * w + u64::from(a - r.x0)) * bpv as u64;
                        let dst = &mut line[(a - x0) as usize * bpv..(b - x0) as usize * bpv];
                        file.0
                            .read_exact_at(dst, at)
                            .map_err(|e| Error::io(&file.1, e))?;
                    }
                    Ok(())
                })
            }
        }
    }

    fn describe(&self) -> String {
        match self.level {
            0 => format!(
                "store {} (version {})",
                self.store.dir().display(),
                self.store.manifest.version
            ),
            l => format!(
                "store {} (version {}, level {l})",
                self.store.dir().display(),
                self.store.manifest.version
            ),
        }
    }
}

const CACHE_MAGIC: &[u8; 8] = b"FBRCACH1";

/// A version-1 store's ranges: from `ranges.cache` when it matches the
/// manifest, else computed (one pass over the pieces) and cached. A store
/// on read-only media keeps them in memory only.
fn v1_ranges(store: &Store, layout: &BrickLayout) -> Result<BlockRanges> {
    let mpath = store.dir().join("manifest.json");
    let key = crc32fast::hash(&std::fs::read(&mpath).map_err(|e| Error::io(&mpath, e))?);
    let path = store.file("ranges.cache");
    if let Ok(bytes) = std::fs::read(&path) {
        if let Some(r) = parse_cache(&bytes, key, layout) {
            return Ok(r);
        }
        log::warn!("{}: stale or damaged, recomputing", path.display());
    }
    let mut ranges = BlockRanges::new(*layout);
    cut_layers(
        layout,
        &data_tiles(layout, &store.manifest.bricks),
        |z, buf| {
            store
                .read_slice_bytes_into(z, buf)
                .map(std::borrow::Cow::Owned)
        },
        |b| ranges.insert(b.tile, b.ranges),
    )?;
    let mut bytes = CACHE_MAGIC.to_vec();
    bytes.extend_from_slice(&key.to_le_bytes());
    bytes.extend_from_slice(&(ranges.data_tiles().len() as u64).to_le_bytes());
    for t in ranges.data_tiles() {
        for v in t {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    bytes.extend_from_slice(&ranges.to_bytes());
    let crc = crc32fast::hash(&bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());
    let tmp = store.dir().join("ranges.cache.tmp");
    if std::fs::write(&tmp, &bytes)
        .and_then(|()| std::fs::rename(&tmp, &path))
        .is_err()
    {
        let _ = std::fs::remove_file(&tmp);
        log::info!(
            "{}: cannot write the range cache; keeping it in memory",
            path.display()
        );
    }
    Ok(ranges)
}

fn parse_cache(bytes: &[u8], key: u32, layout: &BrickLayout) -> Option<BlockRanges> {
    let (body, crc) = bytes.split_at(bytes.len().checked_sub(4)?);
    if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().ok()?) {
        return None;
    }
    let (magic, rest) = body.split_at_checked(8)?;
    let (k, rest) = rest.split_at_checked(4)?;
    let (n, rest) = rest.split_at_checked(8)?;
    if magic != CACHE_MAGIC || u32::from_le_bytes(k.try_into().ok()?) != key {
        return None;
    }
    let n = usize::try_from(u64::from_le_bytes(n.try_into().ok()?)).ok()?;
    let (tiles, ranges) = rest.split_at_checked(n.checked_mul(12)?)?;
    let tiles: Vec<[u32; 3]> = tiles
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|a| {
                u32::from_le_bytes([c[4 * a], c[4 * a + 1], c[4 * a + 2], c[4 * a + 3]])
            })
        })
        .collect();
    BlockRanges::from_bytes(*layout, &tiles, ranges).ok()
}
