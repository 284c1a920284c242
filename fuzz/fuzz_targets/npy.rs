#![no_main]
//! Fuzz target: the npy reader must return (an error or a value), never panic or hang.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = coray_formats::npy::parse_npy_f32(Path::new("fuzz.npy"), data, 8);
});
