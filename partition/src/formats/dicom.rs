//! DICOM series: a directory of single-frame DICOM files (CT, MR), read
//! with dicom-rs. Slices are ordered by their position along the slice
//! normal (Image Position · (row × column direction)), not by file name;
//! the z spacing is the distance between neighbouring positions. Pixel
//! data must be uncompressed little endian (implicit or explicit VR);
//! other transfer syntaxes are an error naming the file and the syntax.
//! Rescale slope and intercept are applied: identity rescales keep the
//! stored type (u8, u16, i16), others give f32 values in real units (HU).

use crate::{Error, Result, SliceSource, VoxelData, VoxelType};
use dicom_dictionary_std::tags;
use dicom_object::{open_file, OpenFileOptions};
use std::path::{Path, PathBuf};

/// Transfer syntaxes whose pixel data is read as is.
const UNCOMPRESSED: [&str; 2] = ["1.2.840.10008.1.2", "1.2.840.10008.1.2.1"];

/// One slice's header.
#[derive(Clone, Debug)]
struct Header {
    rows: u32,
    cols: u32,
    bits: u16,
    signed: bool,
    position: f64,
    spacing: [f64; 2],
    rescale: (f64, f64),
}

/// A DICOM series as slices.
#[derive(Debug)]
pub struct DicomSeries {
    files: Vec<PathBuf>,
    dims: [u32; 3],
    voxel: VoxelType,
    stored: (u16, bool),
    spacing: [f32; 3],
    rescale: (f64, f64),
    name: String,
}

fn bad(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {what}", path.display()))
}

/// True when `path` looks like a DICOM Part 10 file ("DICM" at byte 128).
pub fn is_dicom(path: &Path) -> bool {
    use std::io::Read;
    let mut b = [0u8; 132];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut b))
        .is_ok()
        && &b[128..] == b"DICM"
}

/// How the data set after the meta group is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    ExplicitLittle,
    ImplicitLittle,
    ExplicitBig,
}

/// Walks every element of a Part 10 file (the meta group in explicit VR
/// little endian; the data set as its transfer syntax says), into
/// sequences and items of undefined length, and checks that every defined
/// length fits in the file, before dicom-rs allocates what a length
/// claims. Returns the Pixel Data's defined length, if it has one.
fn check_lengths(path: &Path) -> Result<Option<u64>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let len = bytes.len();
    let mut at = 132usize;
    let mut encoding = Encoding::ExplicitLittle;
    let mut after_meta = Encoding::ExplicitLittle;
    let mut pixel_data = None;
    while at + 8 <= len {
        let le16 = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
        if le16(at) != 0x0002 && le16(at) != 0xFFFE {
            encoding = after_meta;
        }
        let big = encoding == Encoding::ExplicitBig;
        let u16_at = |i: usize| {
            bytes.get(i..i + 2).map(|b| match big {
                true => u16::from_be_bytes([b[0], b[1]]),
                false => u16::from_le_bytes([b[0], b[1]]),
            })
        };
        let u32_at = |i: usize| {
            bytes.get(i..i + 4).map(|b| match big {
                true => u32::from_be_bytes([b[0], b[1], b[2], b[3]]),
                false => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            })
        };
        let (group, element) = (u16_at(at).unwrap_or(0), u16_at(at + 2).unwrap_or(0));
        let (value_len, header) = if group == 0xFFFE {
            // Item and delimiters: a tag and a 4-byte length, no VR.
            (u32_at(at + 4), 8)
        } else if encoding == Encoding::ImplicitLittle {
            (u32_at(at + 4), 8)
        } else {
            value_header(&bytes, at, u16_at, u32_at).ok_or_else(|| {
                bad(
                    path,
                    format!("element ({group:04X},{element:04X}) at offset {at} has no valid value representation: a damaged file"),
                )
            })?
        };
        let Some(v) = value_len else { break };
        if v == u32::MAX {
            // Undefined length: its items (or fragments) follow; walk into them.
            at += header;
            continue;
        }
        if group == 0x0002 && element == 0x0010 {
            let uid = bytes
                .get(at + header..at + header + v as usize)
                .unwrap_or(&[]);
            after_meta = match uid.strip_suffix(b"\0").unwrap_or(uid) {
                b"1.2.840.10008.1.2" => Encoding::ImplicitLittle,
                b"1.2.840.10008.1.2.2" => Encoding::ExplicitBig,
                _ => Encoding::ExplicitLittle,
            };
        }
        let end = at.saturating_add(header).saturating_add(v as usize);
        if end > len {
            return Err(bad(
                path,
                format!(
                    "element ({group:04X},{element:04X}) claims {v} bytes at offset {at}, past the end of the file ({len} bytes)"
                ),
            ));
        }
        if (group, element) == (0x7FE0, 0x0010) {
            pixel_data = Some(u64::from(v));
        }
        // An item of defined length: its elements lie inside what was
        // just checked; step over it whole.
        at = end;
    }
    Ok(pixel_data)
}

/// An explicit-VR element's value length and header size, `None` for a
/// VR that is not one.
fn value_header(
    bytes: &[u8],
    at: usize,
    u16_at: impl Fn(usize) -> Option<u16>,
    u32_at: impl Fn(usize) -> Option<u32>,
) -> Option<(Option<u32>, usize)> {
    const SHORT: [&[u8; 2]; 21] = [
        b"AE", b"AS", b"AT", b"CS", b"DA", b"DS", b"DT", b"FL", b"FD", b"IS", b"LO", b"LT", b"PN",
        b"SH", b"SL", b"SS", b"ST", b"TM", b"UI", b"UL", b"US",
    ];
    const LONG: [&[u8; 2]; 13] = [
        b"OB", b"OD", b"OF", b"OL", b"OV", b"OW", b"SQ", b"UC", b"UN", b"UR", b"UT", b"SV", b"UV",
    ];
    let vr = bytes.get(at + 4..at + 6)?;
    if LONG.iter().any(|l| l.as_slice() == vr) {
        Some((u32_at(at + 8), 12))
    } else if SHORT.iter().any(|l| l.as_slice() == vr) {
        Some((u16_at(at + 6).map(u32::from), 8))
    } else {
        None
    }
}

fn header(path: &Path) -> Result<Header> {
    let pixel_bytes = check_lengths(path)?;
    let o = OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .open_file(path)
        .map_err(|e| bad(path, e))?;
    let ts = o
        .meta()
        .transfer_syntax()
        .trim_end_matches('\0')
        .to_string();
    if !UNCOMPRESSED.contains(&ts.as_str()) {
        return Err(bad(
            path,
            format!("transfer syntax {ts} (compressed or big endian) is not supported: convert the series to uncompressed little endian"),
        ));
    }
    let int = |tag, name: &str| -> Result<u32> {
        o.element(tag)
            .map_err(|_| bad(path, format!("no {name}")))?
            .to_int::<u32>()
            .map_err(|e| bad(path, format!("{name}: {e}")))
    };
    let opt_f64s = |tag| -> Option<Vec<f64>> { o.element(tag).ok()?.to_multi_float64().ok() };
    let (rows, cols) = (int(tags::ROWS, "Rows")?, int(tags::COLUMNS, "Columns")?);
    let bits = int(tags::BITS_ALLOCATED, "Bits Allocated")? as u16;
    let samples = o
        .element(tags::SAMPLES_PER_PIXEL)
        .ok()
        .and_then(|e| e.to_int::<u32>().ok())
        .unwrap_or(1);
    let frames = o
        .element(tags::NUMBER_OF_FRAMES)
        .ok()
        .and_then(|e| e.to_int::<u32>().ok())
        .unwrap_or(1);
    if rows == 0 || cols == 0 || !(bits == 8 || bits == 16) || samples != 1 || frames != 1 {
        return Err(bad(
            path,
            format!("{cols}x{rows}, {bits} bits, {samples} samples, {frames} frames: only single-frame grey 8- or 16-bit slices are read"),
        ));
    }
    let need = u64::from(rows) * u64::from(cols) * u64::from(bits / 8);
    match pixel_bytes {
        Some(have) if have < need => {
            return Err(bad(
                path,
                format!("{cols}x{rows} pixels of {bits} bits need {need} bytes of Pixel Data, it holds {have}"),
            ))
        }
        None => return Err(bad(path, "no Pixel Data of a defined length")),
        Some(_) => {}
    }
    let signed = o
        .element(tags::PIXEL_REPRESENTATION)
        .ok()
        .and_then(|e| e.to_int::<u32>().ok())
        == Some(1);
    let pos = opt_f64s(tags::IMAGE_POSITION_PATIENT)
        .filter(|v| v.len() == 3)
        .unwrap_or(vec![0.0; 3]);
    let dir = opt_f64s(tags::IMAGE_ORIENTATION_PATIENT)
        .filter(|v| v.len() == 6)
        .unwrap_or(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    let normal = [
        dir[1] * dir[5] - dir[2] * dir[4],
        dir[2] * dir[3] - dir[0] * dir[5],
        dir[0] * dir[4] - dir[1] * dir[3],
    ];
    let position = (0..3).map(|a| pos[a] * normal[a]).sum();
    let ps = opt_f64s(tags::PIXEL_SPACING)
        .filter(|v| v.len() == 2 && v.iter().all(|s| s.is_finite() && *s > 0.0))
        .unwrap_or(vec![1.0, 1.0]);
    let float = |tag, default: f64| {
        o.element(tag)
            .ok()
            .and_then(|e| e.to_float64().ok())
            .filter(|v| v.is_finite())
            .unwrap_or(default)
    };
    Ok(Header {
        rows,
        cols,
        bits,
        signed,
        position,
        // Pixel Spacing is (between rows, between columns): y then x.
        spacing: [ps[1], ps[0]],
        rescale: (
            float(tags::RESCALE_SLOPE, 1.0),
            float(tags::RESCALE_INTERCEPT, 0.0),
        ),
    })
}

impl DicomSeries {
    /// Opens the series in directory `dir` (every file that is DICOM).
    pub fn open(dir: &Path) -> Result<Self> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_dicom(p))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(bad(dir, "no DICOM file in the directory"));
        }
        let mut heads = Vec::with_capacity(files.len());
        for f in &files {
            heads.push((header(f)?, f.clone()));
        }
        let h0 = heads[0].0.clone();
        for (h, f) in &heads {
            if (h.rows, h.cols, h.bits, h.signed) != (h0.rows, h0.cols, h0.bits, h0.signed)
                || h.rescale != h0.rescale
            {
                return Err(bad(
                    f,
                    format!(
                        "{}x{} {}-bit (rescale {:?}) differs from the series' first slice {}x{} {}-bit (rescale {:?})",
                        h.cols, h.rows, h.bits, h.rescale, h0.cols, h0.rows, h0.bits, h0.rescale
                    ),
                ));
            }
        }
        heads.sort_by(|a, b| a.0.position.total_cmp(&b.0.position));
        let gaps: Vec<f64> = heads
            .windows(2)
            .map(|w| w[1].0.position - w[0].0.position)
            .collect();
        if let Some(i) = gaps.iter().position(|&g| g.abs() < 1e-6) {
            return Err(bad(
                &heads[i + 1].1,
                format!("has the same slice position as {}", heads[i].1.display()),
            ));
        }
        let dz = if gaps.is_empty() {
            1.0
        } else {
            let mut g = gaps.clone();
            g.sort_by(f64::total_cmp);
            g[g.len() / 2]
        };
        let identity = h0.rescale == (1.0, 0.0);
        let voxel = match (identity, h0.bits, h0.signed) {
            (true, 8, false) => VoxelType::U8,
            (true, 16, false) => VoxelType::U16,
            (true, 16, true) => VoxelType::I16,
            _ => VoxelType::F32,
        };
        Ok(Self {
            dims: [h0.cols, h0.rows, heads.len() as u32],
            files: heads.into_iter().map(|(_, f)| f).collect(),
            voxel,
            stored: (h0.bits, h0.signed),
            spacing: [h0.spacing[0] as f32, h0.spacing[1] as f32, dz as f32],
            rescale: h0.rescale,
            name: format!("{} (DICOM series)", dir.display()),
        })
    }
}

impl SliceSource for DicomSeries {
    fn dims(&self) -> [u32; 3] {
        self.dims
    }
    fn voxel_type(&self) -> VoxelType {
        self.voxel
    }
    fn spacing(&self) -> [f32; 3] {
        self.spacing
    }
    fn describe(&self) -> String {
        self.name.clone()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        crate::source::check_slice(z, self.dims[2])?;
        let f = &self.files[z as usize];
        let o = open_file(f).map_err(|e| bad(f, e))?;
        let bytes = o
            .element(tags::PIXEL_DATA)
            .map_err(|_| bad(f, "no Pixel Data"))?
            .to_bytes()
            .map_err(|e| bad(f, format!("Pixel Data: {e}")))?;
        let n = self.dims[0] as usize * self.dims[1] as usize;
        let (bits, signed) = self.stored;
        let need = n * usize::from(bits / 8);
        if bytes.len() < need {
            return Err(bad(
                f,
                format!("Pixel Data holds {} bytes, {need} are needed", bytes.len()),
            ));
        }
        let raw: Vec<f64> = match (bits, signed) {
            (8, false) => return self.rescaled(VoxelData::U8(bytes[..n].to_vec())),
            (16, false) => {
                let v: Vec<u16> = bytes[..need]
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                return self.rescaled(VoxelData::U16(v));
            }
            (16, true) => bytes[..need]
                .chunks_exact(2)
                .map(|c| f64::from(i16::from_le_bytes([c[0], c[1]])))
                .collect(),
            _ => return Err(bad(f, "unsupported pixel format")),
        };
        if self.voxel == VoxelType::I16 {
            return Ok(VoxelData::I16(raw.iter().map(|&v| v as i16).collect()));
        }
        let (m, b) = self.rescale;
        Ok(VoxelData::F32(
            raw.iter().map(|&v| (v * m + b) as f32).collect(),
        ))
    }
}

impl DicomSeries {
    /// Unsigned stored values: as they are (identity rescale) or rescaled.
    fn rescaled(&self, d: VoxelData) -> Result<VoxelData> {
        if self.voxel != VoxelType::F32 {
            return Ok(d);
        }
        let (m, b) = self.rescale;
        let n = self.dims[0] as usize * self.dims[1] as usize;
        Ok(VoxelData::F32(
            (0..n)
                .map(|i| (f64::from(d.scalar(i).unwrap_or(0.0)) * m + b) as f32)
                .collect(),
        ))
    }
}
