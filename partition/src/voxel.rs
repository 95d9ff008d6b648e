//! Voxel types and byte order of stored volume data.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The type of one stored voxel. Multichannel types keep all channels; one
/// channel (or luminance) drives segmentation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VoxelType {
    U8,
    U16,
    I16,
    F32,
    Rgb8,
    Rgba8,
}

/// Byte order of multi-byte voxels in a file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    #[default]
    Little,
    Big,
}

impl VoxelType {
    /// Every voxel type, in the order `--help` lists them.
    pub const ALL: [VoxelType; 6] = [
        VoxelType::U8,
        VoxelType::U16,
        VoxelType::I16,
        VoxelType::F32,
        VoxelType::Rgb8,
        VoxelType::Rgba8,
    ];

    /// Bytes one voxel occupies on disk and in memory.
    pub const fn bytes(self) -> usize {
        match self {
            VoxelType::U8 => 1,
            VoxelType::U16 | VoxelType::I16 => 2,
            VoxelType::F32 | VoxelType::Rgba8 => 4,
            VoxelType::Rgb8 => 3,
        }
    }

    /// Number of channels (1 for scalar types).
    pub const fn channels(self) -> usize {
        match self {
            VoxelType::Rgb8 => 3,
            VoxelType::Rgba8 => 4,
            _ => 1,
        }
    }

    /// The lowercase name used on the command line and in files.
    pub const fn name(self) -> &'static str {
        match self {
            VoxelType::U8 => "u8",
            VoxelType::U16 => "u16",
            VoxelType::I16 => "i16",
            VoxelType::F32 => "f32",
            VoxelType::Rgb8 => "rgb8",
            VoxelType::Rgba8 => "rgba8",
        }
    }
}

impl fmt::Display for VoxelType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for VoxelType {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        VoxelType::ALL
            .into_iter()
            .find(|t| t.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| Error::UnknownVoxelType(s.to_string()))
    }
}

impl FromStr for Endian {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "little" | "le" => Ok(Endian::Little),
            "big" | "be" => Ok(Endian::Big),
            _ => Err(Error::Parse {
                field: "endian",
                value: s.to_string(),
                reason: "expected `little` or `big`".into(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_names_round_trip() {
        for t in VoxelType::ALL {
            assert_eq!(t.name().parse::<VoxelType>().ok(), Some(t));
        }
        assert!(matches!(
            "u32".parse::<VoxelType>(),
            Err(Error::UnknownVoxelType(s)) if s == "u32"
        ));
        assert_eq!("BE".parse::<Endian>().ok(), Some(Endian::Big));
        assert!("middle".parse::<Endian>().is_err());
    }
}
