#![no_main]
//! Fuzz target: the co-processor protocol decoder must accept or refuse any buffer (of either
//! version; version 2 against small held meshes), and a buffer it accepts must run through the
//! CPU kernels (exact and fast) without panicking.
use coray_coproc::kernel::{run_task, Level};
use coray_coproc::protocol::{Held, HeldMesh, TaskView};
use std::sync::Arc;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let words: Vec<u32> = data.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    // Version 2 tasks against two small held meshes.
    let held = Held::new(vec![Arc::new(vec![0.5f32; 9 * 3]) as HeldMesh, Arc::new(vec![1.0f32; 9 * 40])]);
    for h in [None, Some(&held)] {
        if let Ok(view) = TaskView::parse_held(&words, h) {
            if view.total_rays < 100_000 && view.total_tris < 100_000 {
                let _ = run_task(&view, Level::best());
                let _ = run_task(&view, Level::best_fast().unwrap_or(Level::FastScalar));
            }
        }
    }
});
