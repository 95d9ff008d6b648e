//! Slice sources: volumes read one z-slice at a time, never whole.
//!
//! Every reader of volume files lives behind [`SliceSource`]. The raw reader
//! is here; image stacks, NRRD, NIfTI and VTI extend the same trait.

use crate::{Endian, Error, Result, VoxelData, VoxelType};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// A volume readable slice by slice (z is the slice axis, x fastest).
pub trait SliceSource: std::fmt::Debug + Send {
    /// Voxel counts `[X, Y, Z]`.
    fn dims(&self) -> [u32; 3];
    /// Type of the voxels [`SliceSource::read_slice`] yields.
    fn voxel_type(&self) -> VoxelType;
    /// World-space distance between voxel centres along x, y, z.
    fn spacing(&self) -> [f32; 3];
    /// Slice `z` as `X × Y` voxels in host byte order.
    fn read_slice(&mut self, z: u32) -> Result<VoxelData>;
    /// [`SliceSource::read_slice`] into `out`, reusing its allocation where
    /// the source can (streaming readers call this with the same buffer
    /// slice after slice).
    fn read_slice_into(&mut self, z: u32, out: &mut VoxelData) -> Result<()> {
        *out = self.read_slice(z)?;
        Ok(())
    }
    /// Where the data comes from, for messages.
    fn describe(&self) -> String;
}

/// Fails unless slice `z` exists in a volume of `count` slices (for
/// [`SliceSource::read_slice`] implementations).
pub fn check_slice(z: u32, count: u32) -> Result<()> {
    if z >= count {
        return Err(Error::SliceOutOfRange { index: z, count });
    }
    Ok(())
}

/// How a raw file is laid out: what the user says with `--dims`, `--voxel`,
/// `--endian`, `--offset` and `--spacing`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawLayout {
    pub dims: [u32; 3],
    pub voxel: VoxelType,
    pub endian: Endian,
    /// Header bytes before the first voxel.
    pub offset: u64,
    pub spacing: [f32; 3],
}

impl RawLayout {
    /// Bytes of voxel data the layout describes (after the header); fails on
    /// zero or overflowing dimensions.
    pub fn data_bytes(&self) -> Result<u64> {
        let dims = self.dims.map(u64::from);
        if dims.contains(&0) {
            return Err(Error::Dims {
                dims,
                reason: "every dimension must be at least 1".into(),
            });
        }
        dims.iter()
            .try_fold(self.voxel.bytes() as u64, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| Error::Dims {
                dims,
                reason: "the volume's size in bytes overflows 64 bits".into(),
            })
    }

    /// Bytes of one slice.
    pub fn slice_bytes(&self) -> u64 {
        u64::from(self.dims[0]) * u64::from(self.dims[1]) * self.voxel.bytes() as u64
    }
}

/// A raw volume in one file: an optional header, then slices back to back.
#[derive(Debug)]
pub struct RawSource {
    path: PathBuf,
    file: File,
    layout: RawLayout,
    buf: Vec<u8>,
}

impl RawSource {
    /// Opens `path` and checks that its size is exactly header plus data.
    pub fn open(path: impl AsRef<Path>, layout: RawLayout) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        // Layout errors name the file they were meant for.
        let named = |e: Error| Error::Invalid(format!("{}: {e}", path.display()));
        let data = layout.data_bytes().map_err(named)?;
        if layout.spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(named(Error::Parse {
                field: "spacing",
                value: format!("{:?}", layout.spacing),
                reason: "every spacing must be finite and > 0".into(),
            }));
        }
        let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let actual = file.metadata().map_err(|e| Error::io(&path, e))?.len();
        let expected = layout.offset.saturating_add(data);
        if actual != expected {
            let [x, y, z] = layout.dims;
            let what = if layout.offset > 0 {
                format!(
                    "{x}x{y}x{z} {} after a {}-byte header",
                    layout.voxel, layout.offset
                )
            } else {
                format!("{x}x{y}x{z} {}", layout.voxel)
            };
            return Err(Error::FileSize {
                path,
                what,
                expected,
                actual,
            });
        }
        Ok(Self {
            path,
            file,
            layout,
            buf: Vec::new(),
        })
    }

    /// The layout the file was opened with.
    pub fn layout(&self) -> &RawLayout {
        &self.layout
    }
}

impl SliceSource for RawSource {
    fn dims(&self) -> [u32; 3] {
        self.layout.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.layout.voxel
    }
    fn spacing(&self) -> [f32; 3] {
        self.layout.spacing
    }
    fn describe(&self) -> String {
        self.path.display().to_string()
    }

    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        crate::source::check_slice(z, self.layout.dims[2])?;
        let n = self.layout.slice_bytes();
        let at = self.layout.offset + u64::from(z) * n;
        self.buf.resize(n as usize, 0);
        self.file
            .seek(SeekFrom::Start(at))
            .and_then(|_| self.file.read_exact(&mut self.buf))
            .map_err(|e| Error::io(&self.path, e))?;
        Ok(decode(&self.buf, self.layout.voxel, self.layout.endian))
    }

    /// Reads the file's bytes straight into `out` (no staging copy), then
    /// swaps them in place if the file's byte order is not the host's.
    fn read_slice_into(&mut self, z: u32, out: &mut VoxelData) -> Result<()> {
        crate::source::check_slice(z, self.layout.dims[2])?;
        let n = self.layout.slice_bytes();
        let at = self.layout.offset + u64::from(z) * n;
        let voxels = n as usize / self.layout.voxel.bytes();
        let bytes = out.reuse_as(self.layout.voxel, voxels);
        self.file
            .seek(SeekFrom::Start(at))
            .and_then(|_| self.file.read_exact(bytes))
            .map_err(|e| Error::io(&self.path, e))?;
        let host = if cfg!(target_endian = "big") {
            Endian::Big
        } else {
            Endian::Little
        };
        if self.layout.endian != host {
            out.swap_bytes();
        }
        Ok(())
    }
}

/// Decodes raw bytes of voxel type `t` stored in byte order `e`.
pub(crate) fn decode(bytes: &[u8], t: VoxelType, e: Endian) -> VoxelData {
    fn words<const N: usize, T>(b: &[u8], f: impl Fn([u8; N]) -> T) -> Vec<T> {
        b.chunks_exact(N)
            .map(|c| f(std::array::from_fn(|i| c[i])))
            .collect()
    }
    let big = e == Endian::Big;
    match t {
        VoxelType::U8 => VoxelData::U8(bytes.to_vec()),
        VoxelType::Rgb8 => VoxelData::Rgb8(bytes.to_vec()),
        VoxelType::Rgba8 => VoxelData::Rgba8(bytes.to_vec()),
        VoxelType::U16 => VoxelData::U16(words(bytes, |w| {
            if big {
                u16::from_be_bytes(w)
            } else {
                u16::from_le_bytes(w)
            }
        })),
        VoxelType::I16 => VoxelData::I16(words(bytes, |w| {
            if big {
                i16::from_be_bytes(w)
            } else {
                i16::from_le_bytes(w)
            }
        })),
        VoxelType::F32 => VoxelData::F32(words(bytes, |w| {
            if big {
                f32::from_be_bytes(w)
            } else {
                f32::from_le_bytes(w)
            }
        })),
    }
}

/// Parses `XxYxZ` (e.g. `128x128x84`) into dimensions of at least 1 each.
pub fn parse_dims(s: &str) -> Result<[u32; 3]> {
    let bad = |reason: &str| Error::Parse {
        field: "dims",
        value: s.to_string(),
        reason: reason.to_string(),
    };
    let parts: Vec<&str> = s.split(['x', 'X']).collect();
    if parts.len() != 3 {
        return Err(bad("expected three sizes as XxYxZ, e.g. 128x128x84"));
    }
    let mut dims = [0u32; 3];
    for (d, p) in dims.iter_mut().zip(&parts) {
        *d = p
            .trim()
            .parse()
            .map_err(|_| bad("each size must be a whole number below 2^32"))?;
        if *d == 0 {
            return Err(bad("every size must be at least 1"));
        }
    }
    Ok(dims)
}

/// Parses `SX,SY,SZ` (or one number for all axes) into positive spacings.
pub fn parse_spacing(s: &str) -> Result<[f32; 3]> {
    let bad = |reason: &str| Error::Parse {
        field: "spacing",
        value: s.to_string(),
        reason: reason.to_string(),
    };
    let vals: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad("expected numbers as SX,SY,SZ"))?;
    let sp = match vals.as_slice() {
        [v] => [*v; 3],
        [x, y, z] => [*x, *y, *z],
        _ => return Err(bad("expected one number or three as SX,SY,SZ")),
    };
    if sp.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(bad("every spacing must be finite and > 0"));
    }
    Ok(sp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn layout(dims: [u32; 3], voxel: VoxelType, endian: Endian, offset: u64) -> RawLayout {
        RawLayout {
            dims,
            voxel,
            endian,
            offset,
            spacing: [1.0; 3],
        }
    }

    fn file_with(bytes: &[u8]) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().expect("tempfile");
        f.write_all(bytes).expect("write");
        f
    }

    #[test]
    fn reads_big_endian_u16_after_header() {
        let mut bytes = vec![0xAA; 5];
        for v in 0u16..8 {
            bytes.extend_from_slice(&(v * 300).to_be_bytes());
        }
        let f = file_with(&bytes);
        let mut src = RawSource::open(f.path(), layout([2, 2, 2], VoxelType::U16, Endian::Big, 5))
            .expect("open");
        assert_eq!(
            src.read_slice(1).expect("slice"),
            VoxelData::U16(vec![1200, 1500, 1800, 2100])
        );
        assert!(matches!(
            src.read_slice(2),
            Err(Error::SliceOutOfRange { index: 2, count: 2 })
        ));
    }

    #[test]
    fn size_mismatch_names_file_and_sizes() {
        let f = file_with(&[0u8; 7]);
        let err = RawSource::open(
            f.path(),
            layout([2, 2, 2], VoxelType::U8, Endian::Little, 0),
        )
        .expect_err("short file");
        let msg = err.to_string();
        assert!(msg.contains(&f.path().display().to_string()), "{msg}");
        assert!(
            msg.contains("7 bytes") && msg.contains("needs 8 bytes"),
            "{msg}"
        );
        let f = file_with(&[0u8; 9]);
        assert!(matches!(
            RawSource::open(
                f.path(),
                layout([2, 2, 2], VoxelType::U8, Endian::Little, 0)
            ),
            Err(Error::FileSize {
                actual: 9,
                expected: 8,
                ..
            })
        ));
    }

    #[test]
    fn overflowing_dims_are_rejected_before_io() {
        let l = layout([u32::MAX; 3], VoxelType::F32, Endian::Little, 0);
        assert!(matches!(l.data_bytes(), Err(Error::Dims { .. })));
        let err = RawSource::open("/nonexistent/never", l).expect_err("overflow");
        assert!(err.to_string().contains("overflows"), "{err}");
    }

    #[test]
    fn parse_dims_and_spacing() {
        assert_eq!(parse_dims("128x128x84").ok(), Some([128, 128, 84]));
        assert!(parse_dims("128x128").is_err());
        assert!(parse_dims("0x1x1").is_err());
        assert!(parse_dims("99999999999x1x1").is_err());
        assert_eq!(parse_spacing("1,2,3.5").ok(), Some([1.0, 2.0, 3.5]));
        assert_eq!(parse_spacing("0.5").ok(), Some([0.5; 3]));
        assert!(parse_spacing("1,-1,1").is_err());
        assert!(parse_spacing("1,nan,1").is_err());
    }

    #[test]
    fn decodes_every_type() {
        assert_eq!(
            decode(&[1, 2], VoxelType::U8, Endian::Little),
            VoxelData::U8(vec![1, 2])
        );
        assert_eq!(
            decode(&(-5i16).to_le_bytes(), VoxelType::I16, Endian::Little),
            VoxelData::I16(vec![-5])
        );
        assert_eq!(
            decode(&1.5f32.to_be_bytes(), VoxelType::F32, Endian::Big),
            VoxelData::F32(vec![1.5])
        );
        assert_eq!(
            decode(&[1, 2, 3], VoxelType::Rgb8, Endian::Little).voxel_count(),
            1
        );
    }
}

/// A raw volume stored as one file per slice (each with the same header
/// size), files in natural name order.
#[derive(Debug)]
pub struct RawSlices {
    files: Vec<PathBuf>,
    layout: RawLayout,
    buf: Vec<u8>,
}

impl RawSlices {
    /// Opens `files` as the slices of `layout` (its z must equal the file
    /// count) and checks every file's size.
    pub fn open(files: Vec<PathBuf>, layout: RawLayout) -> Result<Self> {
        layout.data_bytes()?;
        if files.len() as u64 != u64::from(layout.dims[2]) {
            return Err(Error::Dims {
                dims: layout.dims.map(u64::from),
                reason: format!(
                    "{} slice files were found, --dims says {} slices",
                    files.len(),
                    layout.dims[2]
                ),
            });
        }
        let expected = layout.offset + layout.slice_bytes();
        for f in &files {
            let actual = std::fs::metadata(f).map_err(|e| Error::io(f, e))?.len();
            if actual != expected {
                return Err(Error::FileSize {
                    path: f.clone(),
                    what: format!(
                        "one {}x{} {} slice",
                        layout.dims[0], layout.dims[1], layout.voxel
                    ),
                    expected,
                    actual,
                });
            }
        }
        Ok(Self {
            files,
            layout,
            buf: Vec::new(),
        })
    }
}

impl SliceSource for RawSlices {
    fn dims(&self) -> [u32; 3] {
        self.layout.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.layout.voxel
    }
    fn spacing(&self) -> [f32; 3] {
        self.layout.spacing
    }
    fn describe(&self) -> String {
        format!(
            "{} raw slice files from {}",
            self.files.len(),
            self.files[0].display()
        )
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        let f = self.files.get(z as usize).ok_or(Error::SliceOutOfRange {
            index: z,
            count: self.layout.dims[2],
        })?;
        let mut file = File::open(f).map_err(|e| Error::io(f, e))?;
        self.buf.resize(self.layout.slice_bytes() as usize, 0);
        file.seek(SeekFrom::Start(self.layout.offset))
            .and_then(|_| file.read_exact(&mut self.buf))
            .map_err(|e| Error::io(f, e))?;
        Ok(decode(&self.buf, self.layout.voxel, self.layout.endian))
    }
}

/// The JSON sidecar of a raw file, `VOLUME.json` or `VOLUME.raw.json`:
/// `{"dims": [X, Y, Z], "voxel": "u16", "endian": "big", "offset": 0,
/// "spacing": [1, 1, 2]}` (`endian`, `offset`, `spacing` optional).
#[derive(Debug, serde::Deserialize)]
struct Sidecar {
    dims: [u32; 3],
    voxel: VoxelType,
    #[serde(default)]
    endian: Endian,
    #[serde(default)]
    offset: u64,
    spacing: Option<[f32; 3]>,
}

/// The layout in `path`'s sidecar, if it has one.
pub fn sidecar_layout(path: &Path) -> Result<Option<RawLayout>> {
    let candidates = [
        PathBuf::from(format!("{}.json", path.display())),
        path.with_extension("json"),
    ];
    let Some(c) = candidates
        .iter()
        .find(|c| c.as_path() != path && c.is_file())
    else {
        return Ok(None);
    };
    let text = std::fs::read_to_string(c).map_err(|e| Error::io(c, e))?;
    let s: Sidecar = serde_json::from_str(&text).map_err(|e| Error::Parse {
        field: "sidecar",
        value: c.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(Some(RawLayout {
        dims: s.dims,
        voxel: s.voxel,
        endian: s.endian,
        offset: s.offset,
        spacing: s.spacing.unwrap_or([1.0; 3]),
    }))
}
