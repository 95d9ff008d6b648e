//! A DICOM series: a directory of slices (an archive of them).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::directory(data));
