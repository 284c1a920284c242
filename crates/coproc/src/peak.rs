//! The machine's own f32 arithmetic peak, measured: fused multiply-add (2 flops per lane) and
//! separate multiply then add, at each SIMD width, with enough independent accumulators to hide
//! the latency. The batch kernel's rate is reported as a fraction of these.

use std::time::Instant;

/// A measured peak: flops per second on one thread.
#[derive(Clone, Copy, Debug)]
pub struct Peak {
    pub name: &'static str,
    pub flops_per_second: f64,
}

const ITERS: u64 = 4_000_000;

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// One peak loop: 12 independent accumulators, each stepped `iters` times by
    /// `$step(x, m, a)`, then summed to one lane by `$reduce`.
    macro_rules! peak_loop {
        ($name:ident, $feature:literal, $set1:ident, $zero:ident, $add:ident,
         |$x:ident, $m:ident, $a:ident| $step:expr, |$s:ident| $reduce:expr) => {
            #[target_feature(enable = $feature)]
            pub unsafe fn $name(iters: u64, seed: f32) -> f32 {
                let $m = $set1(0.999_999);
                let $a = $set1(seed * 1e-7);
                let mut acc = [$set1(seed); 12];
                for _ in 0..iters {
                    for $x in acc.iter_mut() {
                        *$x = $step;
                    }
                }
                let mut $s = $zero();
                for x in acc {
                    $s = $add($s, x);
                }
                $reduce
            }
        };
    }

    peak_loop!(
        fma512,
        "avx512f",
        _mm512_set1_ps,
        _mm512_setzero_ps,
        _mm512_add_ps,
        |x, m, a| _mm512_fmadd_ps(*x, m, a),
        |s| _mm512_reduce_add_ps(s)
    );
    peak_loop!(
        muladd512,
        "avx512f",
        _mm512_set1_ps,
        _mm512_setzero_ps,
        _mm512_add_ps,
        |x, m, a| _mm512_add_ps(_mm512_mul_ps(*x, m), a),
        |s| _mm512_reduce_add_ps(s)
    );
    peak_loop!(
        fma256,
        "avx2,fma",
        _mm256_set1_ps,
        _mm256_setzero_ps,
        _mm256_add_ps,
        |x, m, a| _mm256_fmadd_ps(*x, m, a),
        |s| {
            let mut o = [0f32; 8];
            _mm256_storeu_ps(o.as_mut_ptr(), s);
            o.iter().sum()
        }
    );
}

fn time(flops_per_iter: f64, f: impl Fn(u64) -> f32) -> f64 {
    let _ = std::hint::black_box(f(ITERS / 20));
    let t0 = Instant::now();
    let r = f(ITERS);
    let dt = t0.elapsed().as_secs_f64();
    std::hint::black_box(r);
    flops_per_iter * ITERS as f64 / dt
}

/// Measures the available peaks on the calling thread (about a second in all).
pub fn measure() -> Vec<Peak> {
    let mut out = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: guarded by the feature checks.
            out.push(Peak {
                name: "avx512-fma",
                flops_per_second: time(12.0 * 16.0 * 2.0, |n| unsafe { x86::fma512(n, 1.0) }),
            });
            out.push(Peak {
                name: "avx512-mul+add",
                flops_per_second: time(12.0 * 16.0 * 2.0, |n| unsafe { x86::muladd512(n, 1.0) }),
            });
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            out.push(Peak {
                name: "avx2-fma",
                flops_per_second: time(12.0 * 8.0 * 2.0, |n| unsafe { x86::fma256(n, 1.0) }),
            });
        }
    }
    out
}

/// Floating-point operations in one ray-triangle test of the kernel (Moller-Trumbore as the
/// kernel computes it, per ray, with the triangle's edges computed once per triangle): the
/// cross products `p` and `q` (9 each), the determinant, `u`, `v` and `t` dot products (5 each,
/// plus a multiply by the reciprocal for `u`, `v`, `t`), `s = o - a` (3), the reciprocal (1),
/// and `u + v` (1).
pub const FLOPS_PER_TEST: f64 = 9.0 + 9.0 + 5.0 + 3.0 * 6.0 + 3.0 + 1.0 + 1.0;
