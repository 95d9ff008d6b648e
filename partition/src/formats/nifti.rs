//! NIfTI-1 (`.nii`, `.nii.gz`): the 348-byte header, then voxels from
//! `vox_offset`, streamed (gzip decompressed on the fly).
//!
//! Values are kept in stored units; a non-trivial `scl_slope`/`scl_inter`
//! is reported by [`NiftiSource::scaling`] and not applied, so thresholds
//! and transfer functions refer to the numbers in the file.

use super::stream::{Compression, Stream};
use crate::source::decode;
use crate::{Endian, Error, Result, SliceSource, VoxelData, VoxelType};
use std::path::{Path, PathBuf};

/// A NIfTI-1 volume.
#[derive(Debug)]
pub struct NiftiSource {
    path: PathBuf,
    stream: Stream,
    dims: [u32; 3],
    spacing: [f32; 3],
    voxel: VoxelType,
    endian: Endian,
    offset: u64,
    scaling: (f32, f32),
    buf: Vec<u8>,
}

impl NiftiSource {
    /// Opens and validates the header.
    pub fn open(path: &Path) -> Result<Self> {
        let gz = path.to_string_lossy().to_ascii_lowercase().ends_with(".gz");
        let compression = if gz {
            Compression::Gzip
        } else {
            Compression::None
        };
        let mut stream = Stream::open(path, compression)?;
        let mut h = [0u8; 348];
        stream.read_at(0, &mut h)?;
        let bad = |what: String| {
            Error::Invalid(format!(
                "{}: not a valid NIfTI-1 file: {what}",
                path.display()
            ))
        };
        let endian = match (
            i32::from_le_bytes([h[0], h[1], h[2], h[3]]),
            i32::from_be_bytes([h[0], h[1], h[2], h[3]]),
        ) {
            (348, _) => Endian::Little,
            (_, 348) => Endian::Big,
            (n, _) => return Err(bad(format!("sizeof_hdr is {n}, expected 348"))),
        };
        let i16_at = |o: usize| match endian {
            Endian::Little => i16::from_le_bytes([h[o], h[o + 1]]),
            Endian::Big => i16::from_be_bytes([h[o], h[o + 1]]),
        };
        let f32_at = |o: usize| {
            let b = [h[o], h[o + 1], h[o + 2], h[o + 3]];
            match endian {
                Endian::Little => f32::from_le_bytes(b),
                Endian::Big => f32::from_be_bytes(b),
            }
        };
        if &h[344..347] != b"n+1" && &h[344..347] != b"ni1" {
            return Err(bad("magic is not n+1 or ni1".into()));
        }
        if &h[344..347] == b"ni1" {
            return Err(bad(
                "a two-file (.hdr/.img) NIfTI pair; convert it to .nii".into()
            ));
        }
        let ndim = i16_at(40);
        if !(1..=7).contains(&ndim) {
            return Err(bad(format!("dim[0] is {ndim}")));
        }
        let mut dims = [1u32; 3];
        for (a, d) in dims.iter_mut().enumerate() {
            if (a as i16) < ndim {
                let v = i16_at(42 + 2 * a);
                if v < 1 {
                    return Err(bad(format!("dim[{}] is {v}", a + 1)));
                }
                *d = v as u32;
            }
        }
        for a in 3..ndim as usize {
            if i16_at(42 + 2 * a) > 1 {
                return Err(bad(format!(
                    "{ndim}-D data with dim[{}] > 1: only 3-D volumes are read",
                    a + 1
                )));
            }
        }
        let datatype = i16_at(70);
        let voxel = match datatype {
            2 => VoxelType::U8,
            4 => VoxelType::I16,
            512 => VoxelType::U16,
            16 => VoxelType::F32,
            128 => VoxelType::Rgb8,
            2304 => VoxelType::Rgba8,
            other => {
                return Err(bad(format!(
                    "datatype {other} is not supported (u8, i16, u16, f32, rgb24, rgba32)"
                )))
            }
        };
        let mut spacing = [1.0f32; 3];
        for (a, s) in spacing.iter_mut().enumerate() {
            let v = f32_at(80 + 4 * a).abs();
            if v.is_finite() && v > 0.0 {
                *s = v;
            }
        }
        let vox_offset = f32_at(108);
        if !(vox_offset >= 348.0 && vox_offset.is_finite()) {
            return Err(bad(format!("vox_offset is {vox_offset}")));
        }
        let scaling = (f32_at(112), f32_at(116));
        let claimed = dims
            .iter()
            .try_fold(voxel.bytes() as u64, |a, &d| a.checked_mul(u64::from(d)))
            .and_then(|b| b.checked_add(vox_offset as u64))
            .ok_or_else(|| bad(format!("dim {dims:?} overflows a byte count")))?;
        stream.check_claim(
            claimed,
            &format!("the header (dim {dims:?}, {voxel}, vox_offset {vox_offset})"),
        )?;
        Ok(Self {
            path: path.to_path_buf(),
            stream,
            dims,
            spacing,
            voxel,
            endian,
            offset: vox_offset as u64,
            scaling,
            buf: Vec::new(),
        })
    }

    /// `(scl_slope, scl_inter)` from the header (not applied).
    pub fn scaling(&self) -> (f32, f32) {
        self.scaling
    }
}

impl SliceSource for NiftiSource {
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
        self.path.display().to_string()
    }
    fn read_slice(&mut self, z: u32) -> Result<VoxelData> {
        crate::source::check_slice(z, self.dims[2])?;
        let n = self.dims[0] as u64 * self.dims[1] as u64 * self.voxel.bytes() as u64;
        self.buf.resize(n as usize, 0);
        self.stream
            .read_at(self.offset + u64::from(z) * n, &mut self.buf)?;
        Ok(decode(&self.buf, self.voxel, self.endian))
    }
}
