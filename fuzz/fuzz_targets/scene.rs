//! A scene TOML, parsed and checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::scene(data));
