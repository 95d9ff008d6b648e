//! A flex-block partition tree (JSON) and its visibility orders.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::tree(data));
