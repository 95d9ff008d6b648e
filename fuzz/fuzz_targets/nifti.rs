//! NIfTI: .nii, and .nii.gz when the bytes start as gzip does.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::nifti(data));
