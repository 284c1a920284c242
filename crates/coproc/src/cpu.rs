//! The CPU co-processor: a worker thread that decodes each task buffer and runs the batch
//! kernel over all cores (rayon), at the widest SIMD level the processor has (or a chosen one).
//! Two slots: while the worker runs one task the host fills the next.

use crate::kernel::{run_bundles, Level};
use crate::protocol::{Bundles, Held, TaskView, WireHit, RESULT_WORDS};
use crate::worker::Worker;
use crate::{Completed, CoprocError, Coprocessor};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Ray bundles per parallel work item.
const BUNDLES_PER_ITEM: usize = 16;

pub struct CpuCoprocessor {
    level: Level,
    max_bytes: usize,
    worker: Worker,
    /// The triangles of version 2 tasks: the host's own memory, shared with the worker.
    held: Option<Held>,
    shared: Arc<Mutex<Option<Held>>>,
}

/// Runs one task buffer: decode, kernel, results. Public for benchmarks and other backends' tests.
pub fn run_task_parallel(
    words: &[u32],
    level: Level,
) -> Result<(Vec<WireHit>, u64), crate::protocol::ProtocolError> {
    run_task_held(words, level, None)
}

/// [`run_task_parallel`] for either protocol version, version 2 against `held`.
pub fn run_task_held(
    words: &[u32],
    level: Level,
    held: Option<&Held>,
) -> Result<(Vec<WireHit>, u64), crate::protocol::ProtocolError> {
    let view = TaskView::parse_held(words, held)?;
    let mut out = vec![WireHit::MISS; view.total_rays as usize];
    let rb = view.bundles.rays as usize;
    let mut items = Vec::new();
    let mut rest: &mut [WireHit] = &mut out;
    for b in 0..view.batch_count {
        let h = view.batch(b);
        let (mine, tail) = rest.split_at_mut(h.ray_count as usize);
        rest = tail;
        let mut mine = mine;
        let mut first = 0usize;
        while first < h.ray_bundles as usize {
            let n = BUNDLES_PER_ITEM.min(h.ray_bundles as usize - first);
            let rays = (n * rb).min(mine.len());
            let (chunk, tail) = mine.split_at_mut(rays);
            mine = tail;
            items.push((h, first, n, chunk));
            first += n;
        }
    }
    let tests = items
        .into_par_iter()
        .map(|(h, first, n, chunk)| run_bundles(&view, &h, first, n, level, chunk))
        .sum();
    Ok((out, tests))
}

impl CpuCoprocessor {
    /// Starts the worker. `level` forces a kernel level (it must be available); `None` picks the
    /// widest one.
    pub fn new(level: Option<Level>) -> CpuCoprocessor {
        let level = level.filter(|l| l.available()).unwrap_or_else(Level::best);
        let name = format!("cpu-{}", level.name());
        let backend = name.clone();
        let shared: Arc<Mutex<Option<Held>>> = Arc::default();
        let held = shared.clone();
        let worker = Worker::spawn(&name, "coray-cpu-coproc", 2, "the worker thread stopped", move || {
            Box::new(move |id, buffer: Vec<u32>| {
                let t0 = Instant::now();
                let held = held.lock().unwrap_or_else(|e| e.into_inner()).clone();
                match run_task_held(&buffer, level, held.as_ref()) {
                    Ok((results, tests)) => Ok(Completed {
                        id,
                        bytes_in: 4 * buffer.len() as u64,
                        bytes_out: (4 * RESULT_WORDS * results.len()) as u64,
                        results,
                        buffer,
                        tests,
                        busy_seconds: t0.elapsed().as_secs_f64(),
                        cycles: None,
                    }),
                    Err(source) => Err(CoprocError::Protocol { backend: backend.clone(), task: id, source }),
                }
            })
        })
        .expect("spawning the CPU co-processor thread");
        CpuCoprocessor { level, max_bytes: 1 << 30, worker, held: None, shared }
    }

    pub fn level(&self) -> Level {
        self.level
    }
}

impl Coprocessor for CpuCoprocessor {
    crate::worker_methods!(worker);

    fn name(&self) -> String {
        format!("cpu-{}", self.level.name())
    }

    fn bundles(&self) -> Bundles {
        Bundles { rays: 8, tris: 1 }
    }

    fn max_task_bytes(&self) -> usize {
        self.max_bytes
    }

    fn fraction_bits(&self) -> u32 {
        if self.level == Level::Narrow {
            coray_geom::narrow::NARROW_FRAC
        } else {
            23
        }
    }

    /// Holds `held` (no copy: the co-processor works in the host's memory).
    fn hold(&mut self, held: Held) -> bool {
        if self.in_flight() > 0 {
            return false;
        }
        *self.shared.lock().unwrap_or_else(|e| e.into_inner()) = Some(held.clone());
        self.held = Some(held);
        true
    }

    fn held(&self) -> Option<&Held> {
        self.held.as_ref()
    }

    fn runs_on_host(&self) -> bool {
        true
    }
}
