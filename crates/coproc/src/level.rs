//! The kernel levels: which implementation of the batch kernel runs ([`Level`]), and which of
//! them this processor can run. The exact kernel ([`crate::kernel`]) and the fast one
//! ([`crate::fast`]) both take a level; neither needs the other to name one.

/// A kernel implementation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    Scalar,
    Avx2,
    Avx512,
    /// The fast kernel in scalar code: the reference of the SIMD fast levels.
    FastScalar,
    /// The fast kernel, eight rays per instruction.
    FastAvx2,
    /// The fast kernel, sixteen rays per instruction.
    FastAvx512,
    /// The FPGA design's reduced-precision arithmetic (`coray_geom::narrow`, 17 fraction bits),
    /// emulated in scalar code: the reference of `--backend rtl-sim` built with
    /// `CORAY_RTL_NARROW=1`, and the way to see that format's images at CPU speed.
    Narrow,
}

impl Level {
    pub fn name(self) -> &'static str {
        match self {
            Level::Scalar => "scalar",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
            Level::FastScalar => "fast-scalar",
            Level::FastAvx2 => "fast-avx2",
            Level::FastAvx512 => "fast-avx512",
            Level::Narrow => "narrow",
        }
    }

    /// Whether the level matches the scalar Moller-Trumbore (and so the direct tracer) bit for
    /// bit; the fast levels do not.
    pub fn is_exact(self) -> bool {
        !matches!(self, Level::FastScalar | Level::FastAvx2 | Level::FastAvx512 | Level::Narrow)
    }

    /// Whether this processor can run the level.
    pub fn available(self) -> bool {
        match self {
            Level::Scalar | Level::FastScalar | Level::Narrow => true,
            Level::FastAvx2 => fast_avx2_available(),
            Level::FastAvx512 => fast_avx512_available(),
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest exact level this processor runs.
    pub fn best() -> Level {
        [Level::Avx512, Level::Avx2].into_iter().find(|l| l.available()).unwrap_or(Level::Scalar)
    }

    /// The widest fast level to use here, or `None` where the processor has neither AVX-512 nor
    /// AVX2 with FMA (the scalar fast level is a reference, slower than the exact SIMD kernels).
    pub fn best_fast() -> Option<Level> {
        [Level::FastAvx512, Level::FastAvx2].into_iter().find(|l| l.available())
    }

    /// Every level this processor runs, exact ones first ([`Level::Narrow`], an emulation of
    /// another machine's arithmetic rather than a kernel to measure, is left out).
    pub fn all_available() -> Vec<Level> {
        [Level::Scalar, Level::Avx2, Level::Avx512, Level::FastScalar, Level::FastAvx2, Level::FastAvx512]
            .into_iter()
            .filter(|l| l.available())
            .collect()
    }
}

/// Whether the AVX-512 level of the fast kernel runs here (it needs AVX-512F and FMA).
pub fn fast_avx512_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether the AVX2 level of the fast kernel runs here (it needs AVX2 and FMA).
pub fn fast_avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}
