//! A raw volume and its JSON sidecar (an archive: v.raw and v.raw.json).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::raw(data));
