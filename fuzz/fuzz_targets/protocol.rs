#![no_main]
//! Fuzz target: the co-processor protocol decoder must accept or refuse any buffer, and a
//! buffer it accepts must run through the CPU kernels (exact and fast) without panicking.
use coray_coproc::kernel::{run_task, Level};
use coray_coproc::protocol::TaskView;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let words: Vec<u32> = data.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    if let Ok(view) = TaskView::parse(&words) {
        if view.total_rays < 100_000 && view.total_tris < 100_000 {
            let _ = run_task(&view, Level::best());
            let _ = run_task(&view, Level::best_fast().unwrap_or(Level::FastScalar));
        }
    }
});
