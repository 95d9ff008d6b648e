//! The crate's one error type: every variant names the file or field at fault.

use std::path::PathBuf;

/// Errors from reading, validating and organising volume data.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: file is {actual} bytes, but {what} needs {expected} bytes")]
    FileSize {
        path: PathBuf,
        what: String,
        expected: u64,
        actual: u64,
    },
    #[error("invalid dimensions {dims:?}: {reason}")]
    Dims { dims: [u64; 3], reason: String },
    #[error("unknown voxel type `{0}` (expected one of: u8, u16, i16, f32, rgb8, rgba8)")]
    UnknownVoxelType(String),
    #[error("invalid {field}: `{value}`: {reason}")]
    Parse {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("slice {index} out of range: the volume has {count} slices")]
    SliceOutOfRange { index: u32, count: u32 },
    #[error("{0}")]
    Invalid(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
