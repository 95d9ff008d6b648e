//! DICOM series: a directory of DICOM files (CT, MR) — single-frame
//! slices, or enhanced or legacy multi-frame files, one file then being a
//! whole volume — read with dicom-rs. Slices (frames) are ordered by their
//! position along the slice normal (Image Position · (row × column
//! direction), per frame from the functional groups), not by file name;
//! the z spacing is the distance between neighbouring positions. Native
//! pixel data (implicit, explicit little or big endian, deflated) is read
//! as stored; RLE, JPEG (baseline, extended, lossless) and JPEG 2000 are
//! decoded by dicom-pixeldata's pure-Rust codecs, one frame at a time;
//! any other transfer syntax is an error naming the file and the syntax
//! (`dicom_header.rs`). Samples are masked to Bits Stored (sign-extended
//! when signed). Rescale slope and intercept are applied: identity
//! rescales keep the stored type (u8, u16, i16), others give f32 values in
//! real units (HU).

use super::dicom_codec::{check_codestreams, check_rle};
use super::dicom_header::{header, Header};
use crate::{Error, Result, SliceSource, VoxelData, VoxelType};
use dicom_dictionary_std::tags;
use dicom_object::{open_file, DefaultDicomObject};
use dicom_pixeldata::PixelDecoder;
use std::path::{Path, PathBuf};

/// A DICOM series as slices.
#[derive(Debug)]
pub struct DicomSeries {
    /// The files, and each slice's file (an index) and frame, in
    /// position order.
    files: Vec<PathBuf>,
    slices: Vec<(usize, u32)>,
    dims: [u32; 3],
    voxel: VoxelType,
    /// Bits allocated and stored, signedness.
    stored: (u16, u16, bool),
    spacing: [f32; 3],
    rescale: (f64, f64),
    name: String,
    /// Pixel Data is encapsulated (decoded by its codec) in every file,
    /// and RLE Lossless.
    encapsulated: bool,
    rle: bool,
    /// The file last read from (a multi-frame file is opened once for all
    /// its frames).
    open: Option<(PathBuf, Box<DefaultDicomObject>)>,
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

impl DicomSeries {
    /// Opens the series in directory `dir` (every file that is DICOM).
    pub fn open(dir: &Path) -> Result<Self> {
        let mut files: Vec<PathBuf> = Vec::new();
        for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
            let p = e.map_err(|e| Error::io(dir, e))?.path();
            if !p.is_file() {
                continue;
            }
            // A file that cannot be read is an error, not a missing slice.
            std::fs::File::open(&p).map_err(|e| Error::io(&p, e))?;
            if is_dicom(&p) {
                files.push(p);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(bad(dir, "no DICOM file in the directory"));
        }
        let mut heads: Vec<(Header, PathBuf)> = Vec::with_capacity(files.len());
        for f in &files {
            heads.push((header(f)?, f.clone()));
        }
        let h0 = heads[0].0.clone();
        let same = |h: &Header| {
            (
                h.rows,
                h.cols,
                h.bits,
                h.stored_bits,
                h.signed,
                h.rescale,
                h.encapsulated,
            ) == (
                h0.rows,
                h0.cols,
                h0.bits,
                h0.stored_bits,
                h0.signed,
                h0.rescale,
                h0.encapsulated,
            )
        };
        let kind = |h: &Header| (h.encapsulated, h.rle);
        if let Some((_, f)) = heads.iter().find(|(h, _)| kind(h) != kind(&h0)) {
            return Err(bad(
                f,
                "its transfer syntax is of another kind than the series' first file's (native, RLE or JPEG family): one kind per series is read",
            ));
        }
        if let Some((h, f)) = heads.iter().find(|(h, _)| !same(h)) {
            return Err(bad(
                f,
                format!(
                    "{}x{} {}-bit ({} stored, rescale {:?}) differs from the series' first file {}x{} {}-bit ({} stored, rescale {:?})",
                    h.cols, h.rows, h.bits, h.stored_bits, h.rescale,
                    h0.cols, h0.rows, h0.bits, h0.stored_bits, h0.rescale
                ),
            ));
        }
        // Every frame of every file, by position.
        let mut slices: Vec<(f64, usize, u32)> = heads
            .iter()
            .enumerate()
            .flat_map(|(i, (h, _))| {
                h.positions
                    .iter()
                    .enumerate()
                    .map(move |(k, &p)| (p, i, k as u32))
            })
            .collect();
        if u32::try_from(slices.len()).is_err() {
            return Err(bad(dir, format!("{} slices", slices.len())));
        }
        slices.sort_by(|a, b| a.0.total_cmp(&b.0));
        let gaps: Vec<f64> = slices.windows(2).map(|w| w[1].0 - w[0].0).collect();
        if let Some(i) = gaps.iter().position(|&g| g.abs() < 1e-6) {
            let (a, b) = (&slices[i], &slices[i + 1]);
            return Err(bad(
                &heads[b.1].1,
                format!(
                    "frame {} has the same slice position as frame {} of {}",
                    b.2,
                    a.2,
                    heads[a.1].1.display()
                ),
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
            dims: [h0.cols, h0.rows, slices.len() as u32],
            slices: slices.into_iter().map(|(_, f, k)| (f, k)).collect(),
            files: heads.into_iter().map(|(_, f)| f).collect(),
            voxel,
            stored: (h0.bits, h0.stored_bits, h0.signed),
            spacing: [h0.spacing[0] as f32, h0.spacing[1] as f32, dz as f32],
            rescale: h0.rescale,
            name: format!("{} (DICOM series)", dir.display()),
            encapsulated: h0.encapsulated,
            rle: h0.rle,
            open: None,
        })
    }

    /// The samples of frame `frame` of `f`, as bytes (native endian): the
    /// stored ones of native Pixel Data, or those its codec decodes.
    fn frame_bytes(&mut self, f: &Path, frame: u32) -> Result<Vec<u8>> {
        if self.open.as_ref().is_none_or(|(p, _)| p != f) {
            self.open = None;
            let o = open_file(f).map_err(|e| bad(f, e))?;
            if self.encapsulated && !self.rle {
                check_codestreams(&o, self.dims, self.stored.0).map_err(|e| bad(f, e))?;
            }
            self.open = Some((f.to_path_buf(), Box::new(o)));
        }
        let Some((_, o)) = &self.open else {
            return Err(bad(f, "not open"));
        };
        if self.encapsulated {
            if self.rle {
                check_rle(o, frame, self.dims, self.stored.0).map_err(|e| bad(f, e))?;
            }
            // A codec that panics on a damaged stream (third-party code)
            // fails this frame with an error, not the program.
            let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                o.decode_pixel_data_frame(frame)
                    .map(|px| px.frame_data(0).map(<[u8]>::to_vec))
            }));
            let px = match decoded {
                Ok(Ok(Ok(bytes))) => bytes,
                Ok(Ok(Err(e))) | Ok(Err(e)) => {
                    return Err(bad(f, format!("frame {frame}: Pixel Data: {e}")))
                }
                Err(_) => {
                    return Err(bad(
                        f,
                        format!(
                            "frame {frame}: the Pixel Data's codec failed on it (a damaged file)"
                        ),
                    ))
                }
            };
            return Ok(px);
        }
        let bytes = o
            .element(tags::PIXEL_DATA)
            .map_err(|_| bad(f, "no Pixel Data"))?
            .to_bytes()
            .map_err(|e| bad(f, format!("Pixel Data: {e}")))?;
        let len = self.dims[0] as usize * self.dims[1] as usize * usize::from(self.stored.0 / 8);
        let at = len * frame as usize;
        bytes.get(at..at + len).map(<[u8]>::to_vec).ok_or_else(|| {
            bad(
                f,
                format!("frame {frame}: Pixel Data holds {} bytes", bytes.len()),
            )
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
        let (i, frame) = self.slices[z as usize];
        let f = self.files[i].clone();
        let bytes = self.frame_bytes(&f, frame)?;
        let n = self.dims[0] as usize * self.dims[1] as usize;
        let (bits, stored, signed) = self.stored;
        let need = n * usize::from(bits / 8);
        if bytes.len() < need {
            return Err(bad(
                &f,
                format!(
                    "frame {frame}: Pixel Data holds {} bytes, {need} are needed",
                    bytes.len()
                ),
            ));
        }
        // Samples are masked to Bits Stored, sign-extended when signed
        // (as stored, and as lossless codecs give them back; lossy ones
        // stay within the stored range).
        let mask = if stored >= 16 {
            u16::MAX
        } else {
            (1u16 << stored) - 1
        };
        let shift = 16 - stored.min(16);
        let unsigned = |v: u16| -> u16 { v & mask };
        let sample = |v: u16| -> f64 { f64::from((((v & mask) << shift) as i16) >> shift) };
        let raw: Vec<f64> = match (bits, signed) {
            (8, false) => {
                let v = bytes[..n].iter().map(|&b| unsigned(u16::from(b)) as u8);
                return self.rescaled(VoxelData::U8(v.collect()));
            }
            (16, false) => {
                let v: Vec<u16> = bytes[..need]
                    .chunks_exact(2)
                    .map(|c| unsigned(u16::from_ne_bytes([c[0], c[1]])))
                    .collect();
                return self.rescaled(VoxelData::U16(v));
            }
            (16, true) => bytes[..need]
                .chunks_exact(2)
                .map(|c| sample(u16::from_ne_bytes([c[0], c[1]])))
                .collect(),
            _ => return Err(bad(&f, "unsupported pixel format")),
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
