//! A store (an archive of its manifest and data files): verified, every brick read, one CPU frame.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::store(data));
