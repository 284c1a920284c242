#![no_main]
//! Fuzz target: the pbrt-v4 reader must return (an error or a scene), never panic, hang or
//! allocate beyond the input's size. Included and referenced files resolve beside a path that
//! has none.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("/nonexistent/coray-fuzz/scene.pbrt");
    let _ = coray_formats::import::pbrt::parse_pbrt(path, data);
});
