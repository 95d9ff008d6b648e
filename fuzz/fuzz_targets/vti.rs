//! VTK ImageData XML: raw and zlib-compressed, UInt32 and UInt64 block headers.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| flexblock_fuzz::volume_file("v.vti", data, false));
