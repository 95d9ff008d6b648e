//! A grouping partition (JSON).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::grouping(data));
