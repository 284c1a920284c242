#![no_main]
//! Fuzz target: the glTF importer must return (an error or a scene), never panic, hang or
//! allocate beyond the input's size. External buffers resolve beside a path that has none.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("/nonexistent/coray-fuzz/scene.gltf");
    let _ = coray_formats::import::gltf::parse_gltf(path, data);
});
