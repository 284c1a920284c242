//! The co-processor seam: the wire protocol every backend speaks ([`protocol`]), the
//! [`Coprocessor`] interface, and the CPU backend ([`cpu`]) with its SIMD batch [`kernel`].
//!
//! The interface mirrors the thesis's host steps (appendix B.1): allocate and program the
//! co-processor (a backend's constructor), fill a buffer ([`protocol::TaskBuilder`]), start it
//! ([`Coprocessor::start`]), wait or poll ([`Coprocessor::wait`], [`Coprocessor::poll`]), read
//! the results, repeat. Unlike the thesis's Mithal API it can poll, and a backend has several
//! buffer slots ([`Coprocessor::slots`], at least two: ping-pong), so the host fills and
//! decodes buffers while the co-processor works on another.
//!
//! ```
//! use coray_coproc::{cpu::CpuCoprocessor, protocol::*, Coprocessor};
//! let mut co = CpuCoprocessor::new(None);
//! let mut task = TaskBuilder::new(Program::ClosestHit, co.bundles());
//! let ray = WireRay { origin: [0.2, 0.2, 1.0], dir: [0.0, 0.0, -1.0], tmin: 0.0, tmax: f32::INFINITY };
//! task.push(vec![ray], vec![[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]]);
//! co.start(1, task.encode()).unwrap();
//! let done = co.wait().unwrap();
//! assert_eq!((done.id, done.results[0].index, done.results[0].t), (1, 0, 1.0));
//! ```

mod bundle;
pub mod cpu;
pub mod fast;
pub mod kernel;
pub mod lanes;
pub mod level;
pub mod peak;
pub mod protocol;
pub mod worker;

use protocol::{Bundles, Held, ProtocolError, WireHit};

/// A task that came back.
#[derive(Clone, Debug)]
pub struct Completed {
    /// The id given to [`Coprocessor::start`].
    pub id: u64,
    /// One result per ray, in task order.
    pub results: Vec<WireHit>,
    /// The task buffer, handed back for reuse.
    pub buffer: Vec<u32>,
    /// Ray-triangle tests performed.
    pub tests: u64,
    /// Seconds the co-processor spent on the task (decode, kernel, results).
    pub busy_seconds: f64,
    /// Bytes sent to the co-processor (the task) and back (the results).
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// Clock cycles by phase, from a cycle-accurate backend (the RTL simulation); `None` for
    /// the others.
    pub cycles: Option<TaskCycles>,
}

/// Where a cycle-accurate co-processor's clock cycles went on one task.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TaskCycles {
    /// From start to done.
    pub total: u64,
    /// By phase, summed over the batches (see [`BatchCycles`]).
    pub phases: BatchCycles,
    /// Per batch, in task order.
    pub batches: Vec<BatchCycles>,
}

/// Clock cycles of one batch on a cycle-accurate co-processor, by phase.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchCycles {
    /// Reading and checking the header and the batch's control word.
    pub decode: u64,
    /// Loading the rays into the on-chip ray buffer.
    pub rays: u64,
    /// Streaming the triangles while the pipelines test them against the rays.
    pub tris: u64,
    /// Waiting for the pipelines to empty.
    pub drain: u64,
    /// Writing the results.
    pub write: u64,
}

impl BatchCycles {
    pub fn total(&self) -> u64 {
        self.decode + self.rays + self.tris + self.drain + self.write
    }
}

impl std::ops::AddAssign for BatchCycles {
    fn add_assign(&mut self, o: BatchCycles) {
        self.decode += o.decode;
        self.rays += o.rays;
        self.tris += o.tris;
        self.drain += o.drain;
        self.write += o.write;
    }
}

/// What went wrong in a backend.
#[derive(Debug, thiserror::Error)]
pub enum CoprocError {
    #[error("{backend}: task {task} refused: {source}")]
    Protocol {
        backend: String,
        task: u64,
        #[source]
        source: ProtocolError,
    },
    #[error("{backend}: all {slots} buffer slots are in use; wait for a task first")]
    Busy { backend: String, slots: usize },
    #[error("{backend}: no task is running")]
    Idle { backend: String },
    #[error("{backend}: task {task} failed: {message}")]
    Failed { backend: String, task: u64, message: String },
}

/// A co-processor that finds the closest (or any) hit of every ray in each batch of a task.
pub trait Coprocessor: Send {
    /// The backend's name, for messages and statistics.
    fn name(&self) -> String;
    /// The bundle sizes the host must pad rays and triangles to.
    fn bundles(&self) -> Bundles;
    /// How many tasks may be started before one is waited for (2 or more: ping-pong).
    fn slots(&self) -> usize;
    /// The largest task buffer the backend takes, in bytes.
    fn max_task_bytes(&self) -> usize;
    /// Hands a filled task buffer to the co-processor and starts it. Fails if every slot is busy.
    fn start(&mut self, id: u64, task: Vec<u32>) -> Result<(), CoprocError>;
    /// A finished task if one is ready, without blocking.
    fn poll(&mut self) -> Result<Option<Completed>, CoprocError>;
    /// Blocks until a started task finishes (in the order they were started).
    fn wait(&mut self) -> Result<Completed, CoprocError>;
    /// Tasks started and not yet returned.
    fn in_flight(&self) -> usize;
    /// The most rays one batch may hold (an on-chip ray buffer's size); the host splits larger
    /// batches by rays.
    fn max_batch_rays(&self) -> usize {
        usize::MAX
    }
    /// Takes `held` as the triangles of later version 2 tasks (protocol version 2: the task
    /// names a held mesh and a triangle range instead of carrying the triangles), replacing
    /// what it held before; only while no task is in flight. Returns whether it now holds
    /// them; a backend that cannot hold triangles (the default) returns `false` and takes
    /// version 1 tasks only.
    fn hold(&mut self, held: Held) -> bool {
        let _ = held;
        false
    }
    /// The triangles held for version 2 tasks, if any.
    fn held(&self) -> Option<&Held> {
        None
    }
    /// Whether it computes on the host's own cores (the CPU co-processor), so that batches are
    /// cheap to make small and the host's work and its own share the processors.
    fn runs_on_host(&self) -> bool {
        false
    }
    /// Fraction bits of its arithmetic: 23 (`f32`), or fewer for a reduced-precision
    /// co-processor (the FPGA design's narrow variant: 17), whose hits the host must not trust
    /// as closely (see `coray_render::shade::offset_scale`).
    fn fraction_bits(&self) -> u32 {
        23
    }
}
