#![no_main]
//! Fuzz target: the view reader must return (an error or a value), never panic or hang.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(s) = std::str::from_utf8(data) { let _ = coray_formats::view::parse_view(Path::new("fuzz.view"), s); }
});
