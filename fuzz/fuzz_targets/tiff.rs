//! TIFF: a multi-page stack in one file.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::volume_file("v.tif", data, true));
