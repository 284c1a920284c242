//! The FPGA co-processor: the RTL in `rtl/` (Verilog, see `docs/fpga.md`), compiled by
//! Verilator into a cycle-accurate model and driven behind the [`Coprocessor`] interface, so
//! `coray render --deferred --backend rtl-sim` renders whole scenes through the hardware design.
//!
//! The model exists only in builds with the `sim` feature (the `coray` binary's `rtl-sim`
//! feature: `cargo build --release --features rtl-sim`, which needs Verilator 5). Elsewhere
//! [`RtlCoprocessor::open`] says so and fails.
//!
//! The design's arithmetic is IEEE-754 single precision with round to nearest even and
//! subnormals, in the order of `coray_geom::intersect_triangle`, so its results equal the CPU
//! co-processor's bit for bit (tested). `CORAY_RTL_FTZ=1` at build time selects the cheaper
//! flush-to-zero variant (see [`Caps::ftz`]), `CORAY_RTL_NARROW=1` the reduced-precision one
//! (see [`Caps::frac`]). Every task also reports where its clock cycles went
//! ([`coray_coproc::TaskCycles`]).

use coray_coproc::protocol::Bundles;
#[cfg(feature = "sim")]
use coray_coproc::protocol::{WireHit, HEADER_WORDS, RESULT_WORDS};
use coray_coproc::worker::Worker;
#[cfg(feature = "sim")]
use coray_coproc::{BatchCycles, Completed, TaskCycles};
use coray_coproc::{CoprocError, Coprocessor};

/// The backend's name on the command line and in messages.
pub const NAME: &str = "rtl-sim";

/// What the simulated core was built with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Caps {
    /// Moller-Trumbore pipelines (each tests one ray-triangle pair per cycle).
    pub pipelines: u32,
    /// Rays the on-chip ray buffer holds: the most rays per batch.
    pub ray_capacity: u32,
    /// The bundle sizes the core takes (1 ray, 8 triangles).
    pub bundles: Bundles,
    /// The memory model's read latency in cycles.
    pub mem_latency: u32,
    /// Whether the core is the flush-to-zero variant (built with `CORAY_RTL_FTZ=1`): subnormal
    /// operands count as zero and subnormal results become zero, as in x86's DAZ and FTZ modes.
    pub ftz: bool,
    /// Fraction bits of the core's arithmetic: 23 (IEEE single precision), or fewer for the
    /// reduced-precision variant (built with `CORAY_RTL_NARROW=1`; always flush to zero), whose
    /// results equal `coray_coproc::kernel::Level::Narrow`'s, not the exact kernel's.
    pub frac: u32,
}

/// Whether this build has the simulation model.
pub fn built() -> bool {
    cfg!(feature = "sim")
}

/// The decoder rule a status code names (docs/fpga.md lists them).
pub fn status_text(code: u32) -> &'static str {
    match code {
        0 => "accepted",
        1 => "word 0: the magic is not \"CRTK\"",
        2 => "word 1: unknown protocol version",
        3 => "word 1: unknown program",
        4 => "word 5: the task length differs from the buffer's",
        5 => "word 6: bundle sizes other than this core's (1 ray, 8 triangles)",
        6 => "word 2: the batch control words do not fit the buffer",
        7 => "control word +2: ray bundles do not match the ray count",
        8 => "control word +5: triangle bundles do not match the triangle count",
        9 => "control word +0: the rays lie outside the data area",
        10 => "control word +3: the triangles lie outside the data area",
        11 => "control word +6: the result offset is not the sum of the earlier batches' rays",
        12 => "word 3: the total ray count differs from the batches' sum",
        13 => "word 4: the total triangle count differs from the batches' sum",
        14 => "control word +1: more rays than the on-chip ray buffer holds",
        15 => "control word +0/+3: an offset is not a multiple of 8 words",
        _ => "unknown status",
    }
}

#[cfg(feature = "sim")]
mod ffi {
    use std::os::raw::{c_int, c_void};

    #[repr(C)]
    #[derive(Default)]
    pub struct Task {
        pub status: u32,
        pub err_batch: u32,
        pub err_value: u32,
        pub memory_fault: u32,
        pub cycles: u64,
        pub decode: u64,
        pub rays: u64,
        pub tris: u64,
        pub drain: u64,
        pub write: u64,
        pub tests: u64,
    }

    #[repr(C)]
    #[derive(Default, Clone, Copy)]
    pub struct Batch {
        pub decode: u64,
        pub rays: u64,
        pub tris: u64,
        pub drain: u64,
        pub write: u64,
    }

    #[repr(C)]
    #[derive(Default)]
    pub struct Caps {
        pub pipelines: u32,
        pub ray_capacity: u32,
        pub ray_bundle: u32,
        pub tri_bundle: u32,
        pub mem_latency: u32,
        pub ftz: u32,
        pub frac: u32,
    }

    extern "C" {
        pub fn coray_rtl_open() -> *mut c_void;
        pub fn coray_rtl_close(h: *mut c_void);
        pub fn coray_rtl_caps(h: *mut c_void, caps: *mut Caps);
        #[allow(clippy::too_many_arguments)]
        pub fn coray_rtl_run(
            h: *mut c_void,
            task: *const u32,
            words: u64,
            results: *mut u32,
            n_results: u64,
            out: *mut Task,
            batches: *mut Batch,
            max_batches: u64,
            max_cycles: u64,
        ) -> c_int;
    }
}

/// One simulated core, owned by the thread that drives it.
#[cfg(feature = "sim")]
pub struct Model {
    handle: *mut std::os::raw::c_void,
    caps: Caps,
}

#[cfg(feature = "sim")]
impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: the handle came from coray_rtl_open and is closed once.
        unsafe { ffi::coray_rtl_close(self.handle) }
    }
}

/// What a task run on the model gave.
#[cfg(feature = "sim")]
#[derive(Clone, Debug)]
pub struct Run {
    pub results: Vec<WireHit>,
    pub cycles: TaskCycles,
    pub tests: u64,
}

/// Why the model did not answer a task.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RunError {
    /// The core's decoder refused the task: its status code, the batch (None: the header) and
    /// the offending word.
    Refused { status: u32, batch: Option<u32>, value: u32 },
    /// The core read or wrote outside the task or the results (a design fault).
    MemoryFault,
    /// The core did not finish within the cycle bound (a design fault).
    Timeout { cycles: u64 },
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Refused { status, batch, value } => {
                write!(f, "the RTL decoder refused the task (status {status}: {}", status_text(*status))?;
                match batch {
                    Some(b) => write!(f, ", batch {b}, value {value})"),
                    None => write!(f, ", value {value})"),
                }
            }
            RunError::MemoryFault => write!(f, "the core accessed memory outside the task or its results"),
            RunError::Timeout { cycles } => write!(f, "the core did not finish within {cycles} cycles"),
        }
    }
}

#[cfg(feature = "sim")]
impl Model {
    pub fn new() -> Model {
        // SAFETY: plain constructor; the caps call reads constant outputs.
        unsafe {
            let handle = ffi::coray_rtl_open();
            let mut c = ffi::Caps::default();
            ffi::coray_rtl_caps(handle, &mut c);
            let caps = Caps {
                pipelines: c.pipelines,
                ray_capacity: c.ray_capacity,
                bundles: Bundles { rays: c.ray_bundle, tris: c.tri_bundle },
                mem_latency: c.mem_latency,
                ftz: c.ftz != 0,
                frac: c.frac,
            };
            Model { handle, caps }
        }
    }

    pub fn caps(&self) -> Caps {
        self.caps
    }

    /// Runs one task buffer on the core.
    pub fn run(&mut self, words: &[u32]) -> Result<Run, RunError> {
        let (rays, batches, bound) = self.plan(words);
        let mut results = vec![0u32; RESULT_WORDS * rays];
        let mut per_batch = vec![ffi::Batch::default(); batches];
        let mut t = ffi::Task::default();
        // SAFETY: every pointer is valid for the length passed with it.
        let rc = unsafe {
            ffi::coray_rtl_run(
                self.handle,
                words.as_ptr(),
                words.len() as u64,
                results.as_mut_ptr(),
                rays as u64,
                &mut t,
                per_batch.as_mut_ptr(),
                batches as u64,
                bound,
            )
        };
        match rc {
            0 => {}
            1 => return Err(RunError::MemoryFault),
            _ => return Err(RunError::Timeout { cycles: bound }),
        }
        if t.status != 0 {
            let batch = (t.err_batch != u32::MAX).then_some(t.err_batch);
            return Err(RunError::Refused { status: t.status, batch, value: t.err_value });
        }
        let results = results
            .chunks_exact(RESULT_WORDS)
            .map(|r| WireHit {
                t: f32::from_bits(r[0]),
                u: f32::from_bits(r[1]),
                v: f32::from_bits(r[2]),
                index: r[3],
            })
            .collect();
        let bc = |b: &ffi::Batch| BatchCycles {
            decode: b.decode,
            rays: b.rays,
            tris: b.tris,
            drain: b.drain,
            write: b.write,
        };
        let cycles = TaskCycles {
            total: t.cycles,
            phases: BatchCycles {
                decode: t.decode,
                rays: t.rays,
                tris: t.tris,
                drain: t.drain,
                write: t.write,
            },
            batches: per_batch.iter().map(bc).collect(),
        };
        Ok(Run { results, cycles, tests: t.tests })
    }

    /// From the task's own (unchecked) header and control words: the rays to make room for,
    /// the batches, and a cycle bound no correct run of this task reaches.
    fn plan(&self, words: &[u32]) -> (usize, usize, u64) {
        let w = |i: usize| words.get(i).copied().unwrap_or(0) as u64;
        let fits = words.len() >= HEADER_WORDS && w(5) == words.len() as u64;
        let batches = if fits { (w(2) as usize).min((words.len() - HEADER_WORDS) / 8) } else { 0 };
        let rays = if fits { (w(3) as usize).min(words.len()) } else { 0 };
        let n = self.caps.pipelines.max(1) as u64;
        let mut bound = 10_000 + 8 * words.len() as u64;
        for b in 0..batches {
            let c = HEADER_WORDS + 8 * b;
            let (r, t) = (w(c + 1).min(self.caps.ray_capacity as u64), w(c + 4).min(words.len() as u64 / 9));
            bound = bound.saturating_add(200 + 4 * r + 2 * t + 2 * r.max(1) * t.div_ceil(n));
        }
        (rays, batches, bound)
    }
}

#[cfg(feature = "sim")]
impl Default for Model {
    fn default() -> Self {
        Model::new()
    }
}

/// `--backend rtl-sim`: a worker thread owns the simulated core and runs the tasks in the
/// order they were started. Two slots, so the host prepares the next task while the core runs.
pub struct RtlCoprocessor {
    caps: Caps,
    worker: Worker,
}

impl RtlCoprocessor {
    /// Starts the simulated core, or says why this build has none.
    pub fn open() -> Result<RtlCoprocessor, CoprocError> {
        #[cfg(not(feature = "sim"))]
        {
            Err(CoprocError::Failed {
                backend: NAME.into(),
                task: 0,
                message: "this build of coray has no RTL simulation: build it with \
                          `cargo build --release --features rtl-sim` where Verilator 5 is installed"
                    .into(),
            })
        }
        #[cfg(feature = "sim")]
        {
            let (caps_tx, caps_rx) = std::sync::mpsc::channel();
            let stopped = "the simulation thread stopped";
            let worker = Worker::spawn(NAME, "coray-rtl-sim", 2, stopped, move || {
                let mut model = Model::new();
                let _ = caps_tx.send(model.caps());
                Box::new(move |id, buffer: Vec<u32>| {
                    let t0 = std::time::Instant::now();
                    match model.run(&buffer) {
                        Ok(run) => Ok(Completed {
                            id,
                            bytes_in: 4 * buffer.len() as u64,
                            bytes_out: (4 * RESULT_WORDS * run.results.len()) as u64,
                            results: run.results,
                            buffer,
                            tests: run.tests,
                            busy_seconds: t0.elapsed().as_secs_f64(),
                            cycles: Some(run.cycles),
                        }),
                        Err(e) => Err(CoprocError::Failed {
                            backend: NAME.into(),
                            task: id,
                            message: e.to_string(),
                        }),
                    }
                })
            })?;
            let caps = caps_rx.recv().map_err(|_| CoprocError::Failed {
                backend: NAME.into(),
                task: 0,
                message: stopped.into(),
            })?;
            Ok(RtlCoprocessor { caps, worker })
        }
    }

    pub fn caps(&self) -> Caps {
        self.caps
    }
}

impl Coprocessor for RtlCoprocessor {
    coray_coproc::worker_methods!(worker);

    fn name(&self) -> String {
        let variant = if self.caps.frac < 23 {
            format!(", narrow format: {} fraction bits", self.caps.frac)
        } else if self.caps.ftz {
            ", flush to zero".to_string()
        } else {
            String::new()
        };
        format!("{NAME} ({} pipelines{variant})", self.caps.pipelines)
    }

    fn fraction_bits(&self) -> u32 {
        self.caps.frac
    }

    fn bundles(&self) -> Bundles {
        self.caps.bundles
    }

    fn max_task_bytes(&self) -> usize {
        1 << 30
    }

    fn max_batch_rays(&self) -> usize {
        self.caps.ray_capacity as usize
    }
}
