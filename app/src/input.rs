//! The input arguments every subcommand shares, and loading a volume from
//! them (through `partition`, which owns every reader).

use anyhow::{bail, Result};
use clap::Args;
use flexblock_partition::formats::open_source_with;
use flexblock_partition::{parse_dims, parse_spacing, Endian, RawLayout, SliceSource, VoxelType};
use std::path::PathBuf;

/// Where volume data comes from. Without a path, the built-in procedural
/// volume (mostly empty space with a few separated features) is used.
#[derive(Args, Debug, Clone)]
pub struct InputArgs {
    /// Volume: NIfTI-1 (.nii, .nii.gz), NRRD (.nrrd, .nhdr), VTK ImageData
    /// (.vti), multipage TIFF (.tif), a DICOM series (a directory of
    /// single-frame CT/MR files, uncompressed little-endian), an image stack
    /// (a directory or quoted glob of PNG/TIFF slices, 8/16-bit grey or
    /// RGB), or raw: one file (slices back to back, x fastest) or a
    /// directory/glob of one file per slice, described by --dims and
    /// --voxel or by a JSON sidecar (VOLUME.json).
    /// Omit it to use the built-in demo volume.
    #[arg(value_name = "VOLUME")]
    pub input: Option<PathBuf>,

    /// Voxel counts of the raw volume, as XxYxZ (e.g. 128x128x84).
    #[arg(long, value_name = "XxYxZ", value_parser = dims_parser)]
    pub dims: Option<[u32; 3]>,

    /// Voxel type of the raw volume: u8, u16, i16, f32, rgb8 or rgba8
    /// (colour volumes render with colour from the data, see
    /// `render --colour-opacity`).
    #[arg(long, value_name = "TYPE", value_parser = voxel_parser)]
    pub voxel: Option<VoxelType>,

    /// Byte order of multi-byte voxels.
    #[arg(long, value_name = "little|big", default_value = "little", value_parser = endian_parser)]
    pub endian: Endian,

    /// Bytes of header to skip before the first voxel.
    #[arg(long, value_name = "BYTES", default_value_t = 0)]
    pub offset: u64,

    /// World-space distance between voxel centres, as SX,SY,SZ (or one
    /// number for all three).
    #[arg(long, value_name = "SX,SY,SZ", default_value = "1,1,1", value_parser = spacing_parser)]
    pub spacing: [f32; 3],

    /// Side length of the built-in demo volume (used when no VOLUME is
    /// given), 2 to 4096; it is generated slice by slice, so `prep` makes a
    /// store of any size in bounded memory.
    #[arg(long, value_name = "N", default_value_t = 128)]
    pub demo_size: u32,
}

fn dims_parser(s: &str) -> Result<[u32; 3], String> {
    parse_dims(s).map_err(|e| e.to_string())
}
fn voxel_parser(s: &str) -> Result<VoxelType, String> {
    s.parse()
        .map_err(|e: flexblock_partition::Error| e.to_string())
}
fn endian_parser(s: &str) -> Result<Endian, String> {
    s.parse()
        .map_err(|e: flexblock_partition::Error| e.to_string())
}
fn spacing_parser(s: &str) -> Result<[f32; 3], String> {
    parse_spacing(s).map_err(|e| e.to_string())
}

impl InputArgs {
    /// A short name of the input, for metadata and messages.
    pub fn describe(&self) -> String {
        match &self.input {
            Some(p) => p.display().to_string(),
            None => format!("built-in demo volume {0}x{0}x{0} u8", self.demo_size),
        }
    }

    /// The raw layout the flags describe, when `--dims` and `--voxel` are given.
    pub fn raw_layout(&self) -> Option<RawLayout> {
        let (Some(dims), Some(voxel)) = (self.dims, self.voxel) else {
            return None;
        };
        Some(RawLayout {
            dims,
            voxel,
            endian: self.endian,
            offset: self.offset,
            spacing: self.spacing,
        })
    }

    /// The input as a slice source (the demo volume is generated slice by
    /// slice as it is read).
    pub fn open(&self) -> Result<Box<dyn SliceSource>> {
        let Some(path) = &self.input else {
            if !(2..=4096).contains(&self.demo_size) {
                bail!(
                    "--demo-size must be between 2 and 4096, got {}",
                    self.demo_size
                );
            }
            return Ok(Box::new(flexblock_partition::procedural::DemoSlices::new(
                self.demo_size,
                self.spacing,
            )));
        };
        Ok(open_source_with(path, self.raw_layout(), self.spacing)?)
    }
}
