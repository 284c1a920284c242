//! The CPU co-processor: a worker thread that decodes each task buffer and runs the batch
//! kernel over all cores (rayon), at the widest SIMD level the processor has (or a chosen one).
//! Two slots: while the worker runs one task the host fills the next.

use crate::kernel::{run_bundles, Level};
use crate::protocol::{Bundles, TaskView, WireHit, RESULT_WORDS};
use crate::{Completed, CoprocError, Coprocessor};
use rayon::prelude::*;
use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};
use std::time::Instant;

/// Ray bundles per parallel work item.
const BUNDLES_PER_ITEM: usize = 16;

pub struct CpuCoprocessor {
    level: Level,
    slots: usize,
    max_bytes: usize,
    to_worker: Option<Sender<(u64, Vec<u32>)>>,
    from_worker: Receiver<Result<Completed, CoprocError>>,
    worker: Option<std::thread::JoinHandle<()>>,
    in_flight: usize,
}

/// Runs one task buffer: decode, kernel, results. Public for benchmarks and other backends' tests.
pub fn run_task_parallel(
    words: &[u32],
    level: Level,
) -> Result<(Vec<WireHit>, u64), crate::protocol::ProtocolError> {
    let view = TaskView::parse(words)?;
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
        let (to_worker, rx) = channel::<(u64, Vec<u32>)>();
        let (tx, from_worker) = channel();
        let name = format!("cpu-{}", level.name());
        let worker = std::thread::Builder::new()
            .name("coray-cpu-coproc".into())
            .spawn(move || {
                for (id, buffer) in rx {
                    let t0 = Instant::now();
                    let r = match run_task_parallel(&buffer, level) {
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
                        Err(source) => Err(CoprocError::Protocol { backend: name.clone(), task: id, source }),
                    };
                    if tx.send(r).is_err() {
                        break;
                    }
                }
            })
            .expect("spawning the CPU co-processor thread");
        CpuCoprocessor {
            level,
            slots: 2,
            max_bytes: 1 << 30,
            to_worker: Some(to_worker),
            from_worker,
            worker: Some(worker),
            in_flight: 0,
        }
    }

    pub fn level(&self) -> Level {
        self.level
    }
}

impl Drop for CpuCoprocessor {
    fn drop(&mut self) {
        self.to_worker = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

impl Coprocessor for CpuCoprocessor {
    fn name(&self) -> String {
        format!("cpu-{}", self.level.name())
    }

    fn bundles(&self) -> Bundles {
        Bundles { rays: 8, tris: 1 }
    }

    fn slots(&self) -> usize {
        self.slots
    }

    fn max_task_bytes(&self) -> usize {
        self.max_bytes
    }

    fn start(&mut self, id: u64, task: Vec<u32>) -> Result<(), CoprocError> {
        if self.in_flight >= self.slots {
            return Err(CoprocError::Busy { backend: self.name(), slots: self.slots });
        }
        let tx = self.to_worker.as_ref().expect("worker runs while the backend lives");
        tx.send((id, task)).map_err(|_| CoprocError::Failed {
            backend: self.name(),
            task: id,
            message: "the worker thread stopped".into(),
        })?;
        self.in_flight += 1;
        Ok(())
    }

    fn poll(&mut self) -> Result<Option<Completed>, CoprocError> {
        match self.from_worker.try_recv() {
            Ok(r) => {
                self.in_flight -= 1;
                r.map(Some)
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(CoprocError::Failed {
                backend: self.name(),
                task: 0,
                message: "the worker thread stopped".into(),
            }),
        }
    }

    fn wait(&mut self) -> Result<Completed, CoprocError> {
        if self.in_flight == 0 {
            return Err(CoprocError::Idle { backend: self.name() });
        }
        let r = self.from_worker.recv().map_err(|_| CoprocError::Failed {
            backend: self.name(),
            task: 0,
            message: "the worker thread stopped".into(),
        })?;
        self.in_flight -= 1;
        r
    }

    fn in_flight(&self) -> usize {
        self.in_flight
    }
}
