//! Volume file formats behind [`SliceSource`]: NIfTI-1, NRRD, VTI, DICOM
//! series, image stacks and multipage TIFF here, raw in `source.rs`; [`open_source`]
//! picks one by file name.

mod dicom;
mod dicom_codec;
mod dicom_header;
mod dicom_lengths;
mod nifti;
mod nrrd;
mod stack;
mod stream;
mod vti;

pub use dicom::DicomSeries;
pub use nifti::NiftiSource;
pub use nrrd::NrrdSource;
pub use stack::{stack_files, ImageStack, TiffPages};
pub use vti::VtiSource;

use crate::source::{sidecar_layout, RawSlices};
use crate::{Error, RawLayout, RawSource, Result, SliceSource};
use std::path::Path;

/// Like [`open_source`], with the spacing for formats that carry none
/// (image stacks, multipage TIFF):
/// - a directory holding DICOM files: a DICOM series;
/// - a directory or a glob (`*`, `?`) of `.png`/`.tif`/`.tiff`: an image
///   stack; of other files, with `raw`: raw slices, one file each;
/// - a single `.tif`/`.tiff`: multipage TIFF;
/// - a raw file without `raw`: its JSON sidecar, if any.
pub fn open_source_with(
    path: &Path,
    raw: Option<RawLayout>,
    spacing: [f32; 3],
) -> Result<Box<dyn SliceSource>> {
    let name = path.to_string_lossy().to_ascii_lowercase();
    let is_image = |n: &str| n.ends_with(".png") || n.ends_with(".tif") || n.ends_with(".tiff");
    let globbed = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().contains(['*', '?']));
    if path.is_dir() {
        let dicom = std::fs::read_dir(path)
            .map_err(|e| Error::io(path, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .any(|p| p.is_file() && dicom::is_dicom(&p));
        if dicom {
            return Ok(Box::new(DicomSeries::open(path)?));
        }
    }
    if path.is_dir() || globbed {
        let images = stack_files(path).ok().filter(|f| {
            f.iter()
                .all(|p| is_image(&p.to_string_lossy().to_ascii_lowercase()))
        });
        if images.is_some() {
            return Ok(Box::new(ImageStack::open(path, spacing)?));
        }
        let Some(layout) = raw else {
            return Err(Error::Invalid(format!(
                "{}: not an image stack (PNG/TIFF): raw slice files need --dims and --voxel",
                path.display()
            )));
        };
        let files = raw_slice_files(path)?;
        return Ok(Box::new(RawSlices::open(files, layout)?));
    }
    if name.ends_with(".tif") || name.ends_with(".tiff") {
        return Ok(Box::new(TiffPages::open(path, spacing)?));
    }
    if raw.is_none() && !is_known(&name) {
        if let Some(layout) = sidecar_layout(path)? {
            return Ok(Box::new(RawSource::open(path, layout)?));
        }
    }
    open_source(path, raw)
}

fn is_known(name: &str) -> bool {
    [".nii", ".nii.gz", ".nrrd", ".nhdr", ".vti"]
        .iter()
        .any(|e| name.ends_with(e))
}

/// Every regular file of a directory, or those matching a glob, in natural order.
fn raw_slice_files(spec: &Path) -> Result<Vec<std::path::PathBuf>> {
    let (dir, pattern) = if spec.is_dir() {
        (spec.to_path_buf(), "*".to_string())
    } else {
        let dir = spec
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        (
            dir,
            spec.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        )
    };
    stack::matching_files(&dir.join(pattern))
}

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
mod dicom_tests;
#[cfg(test)]
mod hostile_tests;
#[cfg(test)]
mod tests;
