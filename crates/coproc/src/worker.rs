//! A co-processor on a worker thread: the host's side of [`Coprocessor`](crate::Coprocessor)'s start, poll, wait
//! and in-flight bookkeeping, shared by the backends whose work runs on a thread of their own
//! (the CPU co-processor, the RTL simulation). Tasks run in the order they were started; up to
//! `slots` may be started before one is waited for.

use crate::{Completed, CoprocError};
use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};

/// Writes, inside an `impl Coprocessor for ...` block, the methods a backend hands straight to
/// its [`Worker`] field: `slots`, `start`, `poll`, `wait` and `in_flight`. Name the field:
/// `coray_coproc::worker_methods!(worker);` (the CPU co-processor and the RTL simulation do).
#[macro_export]
macro_rules! worker_methods {
    ($field:ident) => {
        fn slots(&self) -> usize {
            self.$field.slots()
        }

        fn start(&mut self, id: u64, task: Vec<u32>) -> Result<(), $crate::CoprocError> {
            self.$field.start(id, task)
        }

        fn poll(&mut self) -> Result<Option<$crate::Completed>, $crate::CoprocError> {
            self.$field.poll()
        }

        fn wait(&mut self) -> Result<$crate::Completed, $crate::CoprocError> {
            self.$field.wait()
        }

        fn in_flight(&self) -> usize {
            self.$field.in_flight()
        }
    };
}

/// Runs one task on the worker thread.
pub type RunTask = Box<dyn FnMut(u64, Vec<u32>) -> Result<Completed, CoprocError>>;

pub struct Worker {
    backend: String,
    slots: usize,
    stopped: String,
    to_worker: Option<Sender<(u64, Vec<u32>)>>,
    from_worker: Receiver<Result<Completed, CoprocError>>,
    handle: Option<std::thread::JoinHandle<()>>,
    in_flight: usize,
}

impl Worker {
    /// Starts thread `thread`; `setup` runs on it first (so that what it builds, such as a
    /// simulation model, never leaves the thread) and returns the function that runs each task.
    /// `backend` names the backend in errors; `stopped` is the message when the thread is gone.
    pub fn spawn(
        backend: &str,
        thread: &str,
        slots: usize,
        stopped: &str,
        setup: impl FnOnce() -> RunTask + Send + 'static,
    ) -> Result<Worker, CoprocError> {
        let (to_worker, rx) = channel::<(u64, Vec<u32>)>();
        let (tx, from_worker) = channel();
        let handle = std::thread::Builder::new()
            .name(thread.into())
            .spawn(move || {
                let mut run = setup();
                for (id, buffer) in rx {
                    if tx.send(run(id, buffer)).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| CoprocError::Failed {
                backend: backend.into(),
                task: 0,
                message: format!("starting the {thread} thread: {e}"),
            })?;
        Ok(Worker {
            backend: backend.into(),
            slots,
            stopped: stopped.into(),
            to_worker: Some(to_worker),
            from_worker,
            handle: Some(handle),
            in_flight: 0,
        })
    }

    fn stopped(&self, task: u64) -> CoprocError {
        CoprocError::Failed { backend: self.backend.clone(), task, message: self.stopped.clone() }
    }

    pub fn slots(&self) -> usize {
        self.slots
    }

    /// [`crate::Coprocessor::start`].
    pub fn start(&mut self, id: u64, task: Vec<u32>) -> Result<(), CoprocError> {
        if self.in_flight >= self.slots {
            return Err(CoprocError::Busy { backend: self.backend.clone(), slots: self.slots });
        }
        let tx = self.to_worker.as_ref().expect("the worker runs while the backend lives");
        tx.send((id, task)).map_err(|_| self.stopped(id))?;
        self.in_flight += 1;
        Ok(())
    }

    /// [`crate::Coprocessor::poll`].
    pub fn poll(&mut self) -> Result<Option<Completed>, CoprocError> {
        match self.from_worker.try_recv() {
            Ok(r) => {
                self.in_flight -= 1;
                r.map(Some)
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(self.stopped(0)),
        }
    }

    /// [`crate::Coprocessor::wait`].
    pub fn wait(&mut self) -> Result<Completed, CoprocError> {
        if self.in_flight == 0 {
            return Err(CoprocError::Idle { backend: self.backend.clone() });
        }
        let r = self.from_worker.recv().map_err(|_| self.stopped(0))?;
        self.in_flight -= 1;
        r
    }

    pub fn in_flight(&self) -> usize {
        self.in_flight
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.to_worker = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
