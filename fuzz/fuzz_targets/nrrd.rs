//! NRRD: raw, gzip and detached headers (an archive: header first, then the files it may name).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::nrrd(data));
