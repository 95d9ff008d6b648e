//! Volume file formats behind [`SliceSource`]: NIfTI-1, NRRD and VTI here,
//! raw in `source.rs`; [`open_source`] picks one by file name.

mod nifti;
mod nrrd;
mod stream;
mod vti;

pub use nifti::NiftiSource;
pub use nrrd::NrrdSource;
pub use vti::VtiSource;

use crate::{Error, RawLayout, RawSource, Result, SliceSource};
use std::path::Path;

/// Opens `path` by its extension: `.nii`/`.nii.gz` (NIfTI-1), `.nrrd`/`.nhdr`
/// (NRRD), `.vti` (VTK ImageData); anything else is raw and needs `raw`
/// (from `--dims`, `--voxel`, …).
pub fn open_source(path: &Path, raw: Option<RawLayout>) -> Result<Box<dyn SliceSource>> {
    let name = path.to_string_lossy().to_ascii_lowercase();
    if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        return Ok(Box::new(NiftiSource::open(path)?));
    }
    if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        return Ok(Box::new(NrrdSource::open(path)?));
    }
    if name.ends_with(".vti") {
        return Ok(Box::new(VtiSource::open(path)?));
    }
    match raw {
        Some(layout) => Ok(Box::new(RawSource::open(path, layout)?)),
        None => Err(Error::Invalid(format!(
            "{}: not a known format (.nii, .nii.gz, .nrrd, .nhdr, .vti): a raw volume needs --dims and --voxel",
            path.display()
        ))),
    }
}

#[cfg(test)]
mod tests;
