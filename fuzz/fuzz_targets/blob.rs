#![no_main]
//! Fuzz target: the blob reader must return (an error or a value), never panic or hang.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("coray-fuzz-{}.blob", std::process::id()));
    if std::fs::write(&path, data).is_ok() {
        if let Ok(b) = coray_formats::blob::MeshBlob::open(&path, None) {
            let _ = (b.positions().len(), b.normals().len(), b.prim_ids().iter().sum::<u32>());
        }
    }
});
