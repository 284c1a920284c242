#![no_main]
//! Fuzz target: the tds reader must return (an error or a value), never panic or hang.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = coray_formats::import::tds::parse_3ds(Path::new("fuzz.3ds"), data);
});
