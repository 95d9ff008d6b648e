//! An image stack: a directory of PNG slices (an archive of them).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::directory(data));
