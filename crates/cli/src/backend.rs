//! `--backend` and the other co-processor settings of the deferred tracer: which co-processor
//! takes the batches, parsed by clap into [`Backend`] (a misspelt one is a usage error, exit
//! status 2), and opening it.
//!
//! Code asks a backend what it can do ([`Backend::is_cpu`], [`Backend::is_device_mode`],
//! [`Backend::falls_back_to_cpu`]) rather than comparing names.

use anyhow::{bail, Result};
use clap::ValueEnum;
use coray_coproc::cpu::CpuCoprocessor;
use coray_coproc::kernel::Level;
use coray_coproc::Coprocessor;
use std::fmt;

/// The co-processor the deferred tracer sends its batches to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// The CPU co-processor, exact kernel, at the widest SIMD level this processor runs.
    #[default]
    #[value(name = "cpu")]
    Cpu,
    /// The exact kernel's AVX-512 level.
    #[value(name = "cpu-avx512")]
    CpuAvx512,
    /// The exact kernel's AVX2 level.
    #[value(name = "cpu-avx2")]
    CpuAvx2,
    /// The exact kernel, lane by lane.
    #[value(name = "cpu-scalar")]
    CpuScalar,
    /// The opt-in fast kernel (fused multiply-adds: images within rounding of the exact ones,
    /// not equal) at its widest level; refused where the processor lacks AVX-512 and AVX2 with FMA.
    #[value(name = "cpu-fast")]
    CpuFast,
    /// The fast kernel's AVX-512 level.
    #[value(name = "cpu-fast-avx512")]
    CpuFastAvx512,
    /// The fast kernel's AVX2 level.
    #[value(name = "cpu-fast-avx2")]
    CpuFastAvx2,
    /// The fast kernel lane by lane (its slow reference).
    #[value(name = "cpu-fast-scalar")]
    CpuFastScalar,
    /// The FPGA design's reduced-precision arithmetic (17 fraction bits), emulated: its images,
    /// not the exact ones.
    #[value(name = "cpu-narrow")]
    CpuNarrow,
    /// The GPU through wgpu, batch by batch (needs a driver at run time).
    #[value(name = "gpu")]
    Gpu,
    /// Device mode: the whole walk on the GPU (`coray render` only; it takes no batches).
    #[value(name = "gpu-wavefront")]
    GpuWavefront,
    /// The FPGA design in cycle-accurate simulation (builds with `--features rtl-sim`).
    #[value(name = "rtl-sim")]
    RtlSim,
    /// The GPU if one is found, else the CPU co-processor (also if the GPU fails mid-render).
    #[value(name = "auto")]
    Auto,
}

impl fmt::Display for Backend {
    /// The name as `--backend` spells it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.to_possible_value().expect("no backend is skipped");
        f.write_str(v.get_name())
    }
}

/// A co-processor opened for a [`Backend`], and the backend it turned out to be
/// ([`Backend::Auto`] opens the GPU or the CPU).
pub struct Opened {
    pub co: Box<dyn Coprocessor>,
    pub backend: Backend,
}

impl Backend {
    /// The CPU co-processor at one of its kernel levels.
    pub fn is_cpu(self) -> bool {
        use Backend::*;
        matches!(
            self,
            Cpu | CpuAvx512
                | CpuAvx2
                | CpuScalar
                | CpuFast
                | CpuFastAvx512
                | CpuFastAvx2
                | CpuFastScalar
                | CpuNarrow
        )
    }

    /// Device mode: renders whole images on the device rather than taking batches.
    pub fn is_device_mode(self) -> bool {
        self == Backend::GpuWavefront
    }

    /// Hands over to the CPU co-processor where its first choice is missing or fails.
    pub fn falls_back_to_cpu(self) -> bool {
        self == Backend::Auto
    }

    /// The cargo feature this backend needs that this build of coray was made without.
    pub fn missing_feature(self) -> Option<&'static str> {
        match self {
            Backend::Gpu | Backend::GpuWavefront if !cfg!(feature = "gpu") => Some("gpu"),
            _ => None,
        }
    }

    /// Refuses a backend this build lacks, with the feature to build it with.
    pub fn check_built(self) -> Result<()> {
        match self.missing_feature() {
            Some(f) => bail!("backend {self}: this build of coray lacks the `{f}` feature (build it with `--features {f}`)"),
            None => Ok(()),
        }
    }

    /// The CPU kernel level (`None`: the exact kernel's widest), refused where this processor
    /// lacks it. Only for [`Backend::is_cpu`] backends.
    fn cpu_level(self) -> Result<Option<Level>> {
        use Backend::*;
        let level = match self {
            Cpu => return Ok(None),
            CpuScalar => Level::Scalar,
            CpuAvx2 => Level::Avx2,
            CpuAvx512 => Level::Avx512,
            CpuFast => match Level::best_fast() {
                Some(l) => l,
                None => bail!(
                    "backend cpu-fast: this processor lacks AVX-512 and AVX2 with FMA, which the fast kernel \
                     needs; use cpu (the exact kernel) or cpu-fast-scalar (the fast kernel's slow reference)"
                ),
            },
            CpuFastScalar => Level::FastScalar,
            CpuFastAvx2 => Level::FastAvx2,
            CpuFastAvx512 => Level::FastAvx512,
            CpuNarrow => Level::Narrow,
            Gpu | GpuWavefront | RtlSim | Auto => unreachable!("backend {self} is not the CPU co-processor"),
        };
        if !level.available() {
            bail!("backend {self}: this processor lacks {}", level.name());
        }
        Ok(Some(level))
    }

    /// Opens the co-processor: the GPU's adapter, the simulation, or the CPU kernel level.
    pub fn open(self) -> Result<Opened> {
        self.check_built()?;
        let cpu = |level| Opened { co: Box::new(CpuCoprocessor::new(level)), backend: Backend::Cpu };
        match self {
            Backend::GpuWavefront => {
                bail!("backend gpu-wavefront renders whole images (coray render); it takes no batches")
            }
            Backend::Gpu | Backend::Auto => match open_gpu() {
                Ok(co) => Ok(Opened { co, backend: Backend::Gpu }),
                Err(e) if !self.falls_back_to_cpu() => Err(e),
                Err(e) => {
                    if cfg!(feature = "gpu") {
                        eprintln!("coray: backend {self}: {e}; using the CPU co-processor");
                    }
                    Ok(cpu(None))
                }
            },
            Backend::RtlSim => Ok(Opened { co: Box::new(coray_rtl::RtlCoprocessor::open()?), backend: self }),
            _ => Ok(Opened { backend: self, ..cpu(self.cpu_level()?) }),
        }
    }
}

/// The wgpu co-processor on the first adapter found.
fn open_gpu() -> Result<Box<dyn Coprocessor>> {
    #[cfg(feature = "gpu")]
    {
        Ok(Box::new(coray_gpu::GpuCoprocessor::new()?))
    }
    #[cfg(not(feature = "gpu"))]
    {
        bail!("this build of coray has no gpu support")
    }
}

/// How the deferred tracer batches rays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum BatchUnit {
    /// Rays waiting on one mesh-grid voxel (the thesis's).
    #[default]
    Voxel,
    /// Rays waiting on one subtree of the mesh's BVH (see --treelet-tris).
    Treelet,
}

/// Where a batch's triangles travel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Triangles {
    /// The co-processor holds the scene's triangles, tasks carry only rays (protocol version
    /// 2), where the backend can: the CPU co-processor works in the host's memory, the GPU
    /// uploads them once.
    #[default]
    Held,
    /// Every task carries its batches' triangles (protocol version 1, as in the thesis).
    Inline,
}

/// Co-processor settings for the deferred tracer.
#[derive(clap::Args, Clone, Debug)]
pub struct CoprocArgs {
    /// The co-processor that takes the batches.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Task buffer size in bytes (default 8 MB, as in the thesis).
    #[arg(long, default_value_t = 8 << 20)]
    pub task_bytes: usize,
    /// Samples in flight: a render traces its bands of at most `pass-rays / lanes` samples at once
    /// (on the CPU co-processor with two or more lanes, smaller where a lane would get fewer than
    /// two bands).
    #[arg(long, default_value_t = 1 << 20)]
    pub pass_rays: usize,
    /// Host threads tracing bands at once through the one co-processor, so that the host walks
    /// one band's rays while the co-processor intersects another's (1: one band at a time).
    #[arg(long, default_value_t = 2)]
    pub lanes: usize,
    /// The batch unit.
    #[arg(long, value_enum, default_value_t = BatchUnit::Voxel)]
    pub batch: BatchUnit,
    /// The most triangles in a treelet (with --batch treelet).
    #[arg(long, default_value_t = 512)]
    pub treelet_tris: u32,
    /// Where a batch's triangles travel; backends that cannot hold triangles always get `inline`.
    #[arg(long, value_enum, default_value_t = Triangles::Held)]
    pub triangles: Triangles,
}

impl CoprocArgs {
    /// Whether these settings ask for the deferred tracer by themselves (a backend or batch
    /// unit other than the default).
    pub fn imply_deferred(&self) -> bool {
        self.backend != Backend::default() || self.batch != BatchUnit::default()
    }

    pub fn options(&self) -> Result<coray_render::deferred::DeferredOptions> {
        if self.task_bytes < 1024 {
            bail!("--task-bytes must be at least 1024");
        }
        if self.pass_rays == 0 {
            bail!("--pass-rays must be at least 1");
        }
        if self.lanes == 0 || self.lanes > 64 {
            bail!("--lanes must be 1 to 64");
        }
        Ok(coray_render::deferred::DeferredOptions {
            task_bytes: self.task_bytes,
            pass_rays: self.pass_rays,
            lanes: self.lanes,
            hold: self.triangles == Triangles::Held,
        })
    }

    /// Prepares the scene's batch units: treelets with `--batch treelet`.
    pub fn prepare(&self, scene: &mut coray_accel::Scene) -> Result<()> {
        if self.batch == BatchUnit::Treelet {
            if self.treelet_tris == 0 {
                bail!("--treelet-tris must be at least 1");
            }
            scene.prepare_treelets(Some(self.treelet_tris));
            for w in std::mem::take(&mut scene.warnings) {
                eprintln!("coray: warning: {w}");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every value clap accepts prints as itself, and the CPU ones are exactly the `cpu*` names.
    #[test]
    fn names_round_trip_and_capabilities_follow_them() {
        let all = Backend::value_variants();
        assert_eq!(all.len(), 13);
        for &b in all {
            let name = b.to_string();
            assert_eq!(Backend::from_str(&name, false), Ok(b), "{name}");
            assert_eq!(b.is_cpu(), name.starts_with("cpu"), "{name}");
            assert_eq!(b.is_device_mode(), name == "gpu-wavefront");
        }
        assert!(Backend::from_str("fpga", false).is_err());
        assert_eq!(Backend::default(), Backend::Cpu);
        assert!(Backend::Auto.falls_back_to_cpu() && !Backend::Gpu.falls_back_to_cpu());
    }

    /// The CPU levels open (or are refused by name where the processor lacks them); the
    /// device mode takes no batches.
    #[test]
    fn cpu_levels_open_and_device_mode_refuses_batches() {
        for &b in Backend::value_variants().iter().filter(|b| b.is_cpu()) {
            match b.open() {
                Ok(o) => assert_eq!(o.backend, b),
                Err(e) => assert!(e.to_string().contains("lacks"), "{b}: {e}"),
            }
        }
        assert!(Backend::Cpu.open().is_ok() && Backend::CpuScalar.open().is_ok());
        let e = Backend::GpuWavefront.open().err().unwrap().to_string();
        assert!(e.contains("no batches") || e.contains("`gpu` feature"), "{e}");
    }
}
