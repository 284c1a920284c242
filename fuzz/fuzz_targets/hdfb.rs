#![no_main]
//! Fuzz target: the hdfb reader must return (an error or a value), never panic or hang.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = coray_formats::hdfb::parse_hdfb(Path::new("fuzz.hdfb"), data);
});
