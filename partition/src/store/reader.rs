//! Opening a store: the manifest, then a full verification of every piece
//! and slab against its checksum.

use super::{Manifest, FORMAT, MIN_VERSION, VERSION};
use crate::source::decode;
use crate::{Endian, Error, Result, SlabProjection, VoxelData};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// What sees each piece of a slice read: its values and mask bits.
pub(crate) type PieceVisitor<'a> = dyn FnMut(&[u8], &[u8]) + 'a;

/// An opened, verified store.
#[derive(Debug)]
pub struct Store {
    dir: PathBuf,
    pub manifest: Manifest,
}

impl Store {
    /// Opens `dir` and verifies every piece, slab and brick record
    /// (CRC-32). Errors name the store and the first bad piece.
    pub fn open(dir: &Path) -> Result<Self> {
        let store = Self::open_manifest(dir)?;
        store.verify()?;
        Ok(store)
    }

    /// Opens `dir`'s manifest without reading the data: what rendering
    /// does, verifying each brick's checksum when it is first read instead.
    pub fn open_manifest(dir: &Path) -> Result<Self> {
        let mpath = dir.join("manifest.json");
        if !dir.is_dir() {
            return Err(Error::Invalid(format!(
                "{}: no such store directory",
                dir.display()
            )));
        }
        let text = match std::fs::read_to_string(&mpath) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(Error::Invalid(format!(
                    "{}: incomplete store: no manifest.json (prep was interrupted or failed); run prep again",
                    dir.display()
                )))
            }
            Err(e) => return Err(Error::io(&mpath, e)),
        };
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| Error::Invalid(format!("{}: bad manifest: {e}", mpath.display())))?;
        if manifest.format != FORMAT || !(MIN_VERSION..=VERSION).contains(&manifest.version) {
            return Err(Error::Invalid(format!(
                "{}: format `{}` version {} (this flexblock reads `{FORMAT}` versions {MIN_VERSION} to {VERSION})",
                mpath.display(),
                manifest.format,
                manifest.version
            )));
        }
        validate(dir, &manifest)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// A store from its parts, for the writer (nothing is checked).
    pub(super) fn from_parts(dir: &Path, manifest: Manifest) -> Self {
        Self {
            dir: dir.to_path_buf(),
            manifest,
        }
    }

    /// The store's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The path of data file `base` (`pieces.bin`, `sps.bin`, `bricks.bin`,
    /// `ranges.bin`, `ranges.cache`) of this store's generation.
    pub fn file(&self, base: &str) -> PathBuf {
        self.dir.join(self.manifest.file(base))
    }

    /// Checks file sizes and every checksum; names the first bad piece.
    pub fn verify(&self) -> Result<()> {
        let path = self.file("pieces.bin");
        let mut f = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let size = f.metadata().map_err(|e| Error::io(&path, e))?.len();
        let expected: u64 = self.manifest.pieces.iter().map(|p| p.len).sum();
        if size != expected {
            return Err(Error::Invalid(format!(
                "{}: {size} bytes, the manifest lists {expected}",
                path.display()
            )));
        }
        let bpv = self.manifest.voxel.bytes() as u64;
        let mut buf = Vec::new();
        for (i, p) in self.manifest.pieces.iter().enumerate() {
            let area = p.rect.area();
            if p.len != area * bpv + area.div_ceil(8) || p.z >= self.manifest.dims[2] {
                return Err(self.bad_piece(i, "length or slice does not fit its rectangle"));
            }
            buf.resize(p.len as usize, 0);
            f.seek(SeekFrom::Start(p.offset))
                .and_then(|_| f.read_exact(&mut buf))
                .map_err(|e| Error::io(&path, e))?;
            if crc32fast::hash(&buf) != p.crc32 {
                return Err(self.bad_piece(i, "checksum mismatch"));
            }
        }
        for (i, s) in self.manifest.slabs.iter().enumerate() {
            let bytes = self.read_sps_bytes(s.offset, s.len)?;
            if crc32fast::hash(&bytes) != s.crc32 {
                return Err(Error::Invalid(format!(
                    "{}: slab {i} (z {}..{}) projection checksum mismatch",
                    self.file("sps.bin").display(),
                    s.z0,
                    s.z1
                )));
            }
        }
        super::bricks::verify_records(self)
    }

    pub(super) fn bad_piece(&self, i: usize, what: &str) -> Error {
        let p = &self.manifest.pieces[i];
        let r = p.rect;
        Error::Invalid(format!(
            "{}: piece {i} (slice z={}, rectangle x {}..{}, y {}..{}): {what}",
            self.file("pieces.bin").display(),
            p.z,
            r.x0,
            r.x1,
            r.y0,
            r.y1
        ))
    }

    fn read_sps_bytes(&self, offset: u64, len: u64) -> Result<Vec<u8>> {
        let path = self.file("sps.bin");
        let mut f = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let mut b = vec![0u8; len as usize];
        f.seek(SeekFrom::Start(offset))
            .and_then(|_| f.read_exact(&mut b))
            .map_err(|e| Error::io(&path, e))?;
        Ok(b)
    }

    /// The slab projections, counts included.
    pub fn slabs(&self) -> Result<Vec<SlabProjection>> {
        self.manifest
            .slabs
            .iter()
            .map(|s| {
                let b = self.read_sps_bytes(s.offset, s.len)?;
                Ok(SlabProjection {
                    z0: s.z0,
                    z1: s.z1,
                    bbox: s.bbox,
                    counts: b
                        .chunks_exact(4)
                        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                })
            })
            .collect()
    }

    /// Slice `z` rebuilt from its pieces: values (0 outside the region) and
    /// the mask.
    pub fn read_slice(&self, z: u32) -> Result<(VoxelData, Vec<bool>)> {
        let (bytes, mask) = self.read_slice_parts(z, true, Vec::new(), None)?;
        Ok((decode(&bytes, self.manifest.voxel, Endian::Little), mask))
    }

    /// Slice `z`'s values as little-endian bytes (0 outside the region).
    pub fn read_slice_bytes(&self, z: u32) -> Result<Vec<u8>> {
        Ok(self.read_slice_parts(z, false, Vec::new(), None)?.0)
    }

    /// [`Store::read_slice_bytes`] into `buf`'s allocation (reused when it
    /// is large enough).
    pub fn read_slice_bytes_into(&self, z: u32, buf: Vec<u8>) -> Result<Vec<u8>> {
        Ok(self.read_slice_parts(z, false, buf, None)?.0)
    }

    /// [`Store::read_slice_bytes_into`], handing each piece's values and
    /// mask bits (one per voxel of its rectangle) to `on_piece` as well.
    pub(crate) fn read_slice_with(
        &self,
        z: u32,
        buf: Vec<u8>,
        on_piece: &mut dyn FnMut(&[u8], &[u8]),
    ) -> Result<Vec<u8>> {
        Ok(self.read_slice_parts(z, false, buf, Some(on_piece))?.0)
    }

    fn read_slice_parts(
        &self,
        z: u32,
        with_mask: bool,
        mut bytes: Vec<u8>,
        mut on_piece: Option<&mut PieceVisitor<'_>>,
    ) -> Result<(Vec<u8>, Vec<bool>)> {
        let [nx, ny, _] = self.manifest.dims;
        let bpv = self.manifest.voxel.bytes();
        bytes.clear();
        bytes.resize(nx as usize * ny as usize * bpv, 0);
        let mut mask = vec![
            false;
            if with_mask {
                nx as usize * ny as usize
            } else {
                0
            }
        ];
        let path = self.file("pieces.bin");
        let mut f = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let mut buf = Vec::new();
        for p in self.manifest.pieces.iter().filter(|p| p.z == z) {
            buf.resize(p.len as usize, 0);
            f.seek(SeekFrom::Start(p.offset))
                .and_then(|_| f.read_exact(&mut buf))
                .map_err(|e| Error::io(&path, e))?;
            let r = p.rect;
            let (w, area) = ((r.x1 - r.x0) as usize, r.area() as usize);
            let (vals, bits) = buf.split_at(area * bpv);
            if let Some(f) = on_piece.as_mut() {
                f(vals, bits);
            }
            for (k, y) in (r.y0..r.y1).enumerate() {
                let at = (y as usize * nx as usize + r.x0 as usize) * bpv;
                bytes[at..at + w * bpv].copy_from_slice(&vals[k * w * bpv..(k + 1) * w * bpv]);
            }
            if with_mask {
                let mut k = 0;
                for y in r.y0..r.y1 {
                    for x in r.x0..r.x1 {
                        mask[(y * nx + x) as usize] = bits[k / 8] >> (k % 8) & 1 == 1;
                        k += 1;
                    }
                }
            }
        }
        Ok((bytes, mask))
    }
}

/// Checks a manifest's structure before anything uses it: dimensions,
/// every piece's rectangle inside its slice and its length that of the
/// rectangle, every piece and slab inside its file, base bricks inside the
/// volume. Errors name the manifest and the entry.
fn validate(dir: &Path, m: &Manifest) -> Result<()> {
    let mpath = dir.join("manifest.json");
    let bad = |what: String| Error::Invalid(format!("{}: {what}", mpath.display()));
    let d = m.dims;
    if d.contains(&0) || m.brick_size == 0 {
        return Err(bad(format!(
            "dims {d:?} and brick size {} must be positive",
            m.brick_size
        )));
    }
    // The dimensions agree with the input size prep recorded (a lying
    // dimension would size every per-tile table of the volume).
    let claimed = d
        .iter()
        .try_fold(m.voxel.bytes() as u64, |a, &v| a.checked_mul(u64::from(v)));
    if claimed != Some(m.stats.input_bytes) {
        return Err(bad(format!(
            "dims {d:?} of {} make {claimed:?} bytes, the store recorded an input of {}",
            m.voxel, m.stats.input_bytes
        )));
    }
    let file_len = |name: &str| std::fs::metadata(dir.join(m.file(name))).map_or(0, |md| md.len());
    let pieces_len = file_len("pieces.bin");
    let bpv = m.voxel.bytes() as u64;
    for (i, p) in m.pieces.iter().enumerate() {
        let r = p.rect;
        if p.z >= d[2] || r.x0 >= r.x1 || r.y0 >= r.y1 || r.x1 > d[0] || r.y1 > d[1] {
            return Err(bad(format!(
                "piece {i}: slice z={} rectangle x {}..{}, y {}..{} is not inside {}x{}x{}",
                p.z, r.x0, r.x1, r.y0, r.y1, d[0], d[1], d[2]
            )));
        }
        let area = r.area();
        if p.len != area * bpv + area.div_ceil(8) {
            return Err(bad(format!(
                "piece {i}: {} bytes, its rectangle needs {}",
                p.len,
                area * bpv + area.div_ceil(8)
            )));
        }
        if p.offset.checked_add(p.len).is_none_or(|e| e > pieces_len) {
            return Err(bad(format!(
                "piece {i}: bytes {}..+{} are past the end of pieces.bin ({pieces_len} bytes)",
                p.offset, p.len
            )));
        }
    }
    let sps_len = file_len("sps.bin");
    for (i, s) in m.slabs.iter().enumerate() {
        let inside = s
            .bbox
            .is_none_or(|r| r.x0 < r.x1 && r.y0 < r.y1 && r.x1 <= d[0] && r.y1 <= d[1]);
        if s.z0 >= s.z1 || s.z1 > d[2] || !inside {
            return Err(bad(format!(
                "slab {i}: z {}..{} or its box is not inside the volume",
                s.z0, s.z1
            )));
        }
        if s.offset.checked_add(s.len).is_none_or(|e| e > sps_len) {
            return Err(bad(format!(
                "slab {i}: its projection is past the end of sps.bin ({sps_len} bytes)"
            )));
        }
    }
    if m.levels.len() > super::MAX_LEVELS as usize {
        return Err(bad(format!(
            "{} pyramid levels (at most {})",
            m.levels.len(),
            super::MAX_LEVELS
        )));
    }
    let tiles = d.map(|v| v.div_ceil(m.brick_size));
    for (i, b) in m.bricks.iter().enumerate() {
        let bs = m.brick_size;
        let inside = (0..3).all(|a| {
            b.tile[a] < tiles[a]
                && b.bbox.lo[a] < b.bbox.hi[a]
                && b.bbox.hi[a] <= d[a]
                && b.bbox.lo[a] >= b.tile[a] * bs
                && b.bbox.hi[a] <= (b.tile[a] + 1) * bs
        });
        if !inside {
            return Err(bad(format!(
                "base brick {i}: tile {:?} or box {:?} is not inside the volume",
                b.tile, b.bbox
            )));
        }
    }
    Ok(())
}
