//! A cost profile (JSON).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::profile(data));
