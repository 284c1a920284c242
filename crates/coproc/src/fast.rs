//! The fast batch kernel: opt-in, not bit-identical to the Moller-Trumbore reference.
//!
//! The thesis leaves lower precision to future work (3.2.2); this is the CPU's version of it.
//! The exact kernels ([`crate::kernel`]) must repeat the scalar Moller-Trumbore operation for
//! operation (no fused multiply-add, a true division per test), which caps them at about a third
//! of the processor's multiply-add peak. This kernel computes the same test differently:
//!
//! - per triangle, once per call: `a`, `e1 = b - a`, `-e2 = a - c` and the normal
//!   `n = e1 x e2` (fused);
//! - per ray and triangle: `s = a - o`, `c = d x s`, `den = d . n`, and the numerators
//!   `U = -e2 . c`, `V = e1 . c`, `T = s . n` (so that `u = U / den`, `v = V / den`,
//!   `t = T / den`: the same quantities as Moller-Trumbore's, rounded differently), every
//!   product summed with a fused multiply-add;
//! - the tests on the numerators with the sign of `den` folded in, against `|den|`: no division
//!   in the loop; a closer hit is `T * best_den - best_T * den < 0` (fused), where the best
//!   starts at the float just above `tmax` over 1 (so a hit at `tmax` counts, as in the
//!   reference, up to the rounding of that product). A zero `den` fails these tests by itself
//!   (`T >= 0` and `T < 0` at once), so only an infinite or NaN `den` needs its own;
//! - the division once per ray at the end, for the winning triangle only: the SIMD loops keep
//!   only the best `T`, `|den|` and index per lane (three blends per test, the fewest that
//!   decide), and recompute the winner's numerators from its index after the loop (the same
//!   operations, so the same bits); then `t`, `u`, `v` as correctly rounded quotients, `t`
//!   clamped to the ray's `[tmin, tmax]` so the host's interval logic holds.
//!
//! The edge tolerance is the reference's ([`coray_geom::EDGE_EPS`], scaled by `|den|`). Every
//! level of this kernel ([`fast_ray`] in scalar with `f32::mul_add`, the AVX2 and AVX-512
//! loops) performs the same IEEE operations (`coray_geom::mt::fused_numerators` and
//! `fused_accepts`, written once for every width), so they agree with each other to the bit;
//! against the exact kernel hits agree except within rounding of an edge or of a tie in `t`,
//! and `t`, `u`, `v` differ by a few units in the last place (tested in `tests/kernels.rs` with
//! stated tolerances).

use crate::bundle::{ray_at, Kernel, Two, Widths};
use crate::level::Level;
use crate::protocol::{BatchHeader, Program, TaskView, WireHit, TRI_WORDS};
use coray_geom::mt::{fused_accepts, fused_numerators, FUSED_WORDS};

/// Floats per prepared triangle: `a`, `e1`, `-e2`, `n`.
pub const PRE_WORDS: usize = FUSED_WORDS;

/// Floating-point operations in one test of this kernel, counted as [`crate::peak::FLOPS_PER_TEST`]
/// counts the exact one (a fused multiply-add as 2, compares as none): `s` (3), the cross
/// product `c` (3 products and 3 fused, 9), `den`, `U`, `V`, `T` (5 each), the scaled bounds
/// `-eps |den|`, `(1 + eps) |den|`, `tmin |den|` (1 each), `U + V` (1) and the closer-hit
/// difference (a product and a fused one, 3).
pub const FAST_FLOPS_PER_TEST: f64 = 3.0 + 9.0 + 4.0 * 5.0 + 3.0 + 1.0 + 3.0;

/// The prepared triangles of a batch. Always inlined, so that [`run_bundles`]'s copy compiled
/// with FMA fuses (not a call to the library's `fmaf` per product).
#[inline(always)]
pub fn prepare(tris: &[f32]) -> Vec<f32> {
    let n = tris.len() / TRI_WORDS;
    let mut pre = vec![0.0f32; n * PRE_WORDS];
    // Each field written in place (an array built per triangle and appended went through the
    // stack).
    for (t, p) in tris.chunks_exact(TRI_WORDS).zip(pre.chunks_exact_mut(PRE_WORDS)) {
        let e1 = [t[3] - t[0], t[4] - t[1], t[5] - t[2]];
        let e2 = [t[6] - t[0], t[7] - t[1], t[8] - t[2]];
        p[0] = t[0];
        p[1] = t[1];
        p[2] = t[2];
        p[3] = e1[0];
        p[4] = e1[1];
        p[5] = e1[2];
        p[6] = -e2[0];
        p[7] = -e2[1];
        p[8] = -e2[2];
        p[9] = e1[1].mul_add(e2[2], -(e1[2] * e2[1]));
        p[10] = e1[2].mul_add(e2[0], -(e1[0] * e2[2]));
        p[11] = e1[0].mul_add(e2[1], -(e1[1] * e2[0]));
    }
    pre
}

/// The numerators of one ray against one prepared triangle, the sign of `den` folded in:
/// `(U, V, T, |den|)` ([`coray_geom::mt::fused_numerators`] in one lane).
#[inline(always)]
fn pair(o: [f32; 3], d: [f32; 3], t: &[f32]) -> (f32, f32, f32, f32) {
    // SAFETY: `f32` lanes need no processor features.
    unsafe { fused_numerators::<f32>(&o, &d, t) }
}

/// The answer from the winning numerators `(U, V, T, |den|)`: `t` clamped into `[tmin, tmax]`
/// (`tmin` where both bounds apply). Every level ends with it, the SIMD loops per lane.
#[inline(always)]
fn finish(p: (f32, f32, f32, f32), tmin: f32, tmax: f32, j: usize) -> WireHit {
    let (u, v, t, a) = p;
    let t = t / a;
    let t = if t < tmin {
        tmin
    } else if t > tmax {
        tmax
    } else {
        t
    };
    WireHit { t, u: u / a, v: v / a, index: j as u32 }
}

/// One ray against prepared triangles: the scalar level, and the reference of the SIMD one.
/// Returns the answer and the tests performed. `f32::mul_add` is a library call where the
/// build's target lacks FMA; [`run_bundles`] calls this through a copy compiled with it where
/// the processor has it (the same results, correctly rounded either way).
#[inline(always)]
pub fn fast_ray(o: [f32; 3], d: [f32; 3], tmin: f32, tmax: f32, pre: &[f32], any: bool) -> (WireHit, u64) {
    let (mut best_t, mut best_a, mut best) = (tmax.next_up(), 1.0f32, None);
    let mut tests = 0;
    for (j, t) in pre.chunks_exact(PRE_WORDS).enumerate() {
        tests += 1;
        let p = pair(o, d, t);
        // SAFETY: `f32` lanes need no processor features.
        if unsafe { fused_accepts::<f32>(p, tmin, best_t, best_a) } {
            (best_t, best_a, best) = (p.2, p.3, Some((p, j)));
            if any {
                break;
            }
        }
    }
    (best.map_or(WireHit::MISS, |(p, j)| finish(p, tmin, tmax, j)), tests)
}

/// [`crate::kernel::run_bundles`] for this kernel: rays `[first_bundle, first_bundle +
/// n_bundles)` of batch `h`, one result per real ray into `out`, at `level` (a fast one the
/// caller found available). Returns the tests performed.
pub fn run_bundles(
    view: &TaskView,
    h: &BatchHeader,
    first_bundle: usize,
    n_bundles: usize,
    level: Level,
    out: &mut [WireHit],
) -> u64 {
    let any = view.program == Program::AnyHit;
    #[cfg(target_arch = "x86_64")]
    let fma = std::arch::is_x86_feature_detected!("fma");
    // SAFETY (every FMA copy below): called only where the processor has FMA; the SIMD loops
    // only at a level the caller found available.
    #[cfg(target_arch = "x86_64")]
    let pre = if fma { unsafe { x86::prepare_fma(view.tris(h)) } } else { prepare(view.tris(h)) };
    #[cfg(not(target_arch = "x86_64"))]
    let pre = prepare(view.tris(h));
    let widths =
        Widths { sixteen: level == Level::FastAvx512, lone_sixteen: true, eight: level == Level::FastAvx2 };
    #[cfg(target_arch = "x86_64")]
    let mut kernel = Fast { pre: &pre, any, fma };
    #[cfg(not(target_arch = "x86_64"))]
    let mut kernel = Fast { pre: &pre, any };
    crate::bundle::walk(view, h, first_bundle, n_bundles, widths, &mut kernel, out)
}

/// This kernel over one batch's prepared triangles, as the bundle walk takes it.
struct Fast<'a> {
    pre: &'a [f32],
    any: bool,
    /// Whether the processor has FMA (for the copy of [`fast_ray`] compiled with it).
    #[cfg(target_arch = "x86_64")]
    fma: bool,
}

impl Kernel for Fast<'_> {
    #[cfg(target_arch = "x86_64")]
    #[inline]
    fn sixteen(&mut self, two: Two<'_>, res: &mut [WireHit; 16]) -> u64 {
        // SAFETY: the walk takes sixteen lanes only at the AVX-512 level, which the caller
        // found available.
        unsafe {
            if self.any {
                x86::bundle16::<true>(two.r0, two.r1, two.lanes0, two.lanes1, self.pre, res)
            } else {
                x86::bundle16::<false>(two.r0, two.r1, two.lanes0, two.lanes1, self.pre, res)
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[inline]
    fn eight(&mut self, r: &[f32], lanes: usize, res: &mut [WireHit; 8]) -> u64 {
        // SAFETY: the walk takes eight lanes only at the AVX2 level, which the caller found
        // available.
        unsafe {
            if self.any {
                x86::bundle8::<true>(r, lanes, self.pre, res)
            } else {
                x86::bundle8::<false>(r, lanes, self.pre, res)
            }
        }
    }

    #[inline]
    fn one(&mut self, bundle: &[f32], rb: usize, k: usize) -> (WireHit, u64) {
        let (org, dir, tmin, tmax) = ray_at(bundle, rb, k);
        // SAFETY: the copy compiled with FMA runs only where the processor has it.
        #[cfg(target_arch = "x86_64")]
        if self.fma {
            return unsafe { x86::fast_ray_fma(org, dir, tmin, tmax, self.pre, self.any) };
        }
        fast_ray(org, dir, tmin, tmax, self.pre, self.any)
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use crate::bundle::x86::{load16, load8, padding8};
    use std::arch::x86_64::*;

    /// [`prepare`] compiled with FMA.
    #[target_feature(enable = "fma")]
    pub unsafe fn prepare_fma(tris: &[f32]) -> Vec<f32> {
        prepare(tris)
    }

    /// [`fast_ray`] compiled with FMA.
    #[target_feature(enable = "fma")]
    pub unsafe fn fast_ray_fma(
        o: [f32; 3],
        d: [f32; 3],
        tmin: f32,
        tmax: f32,
        pre: &[f32],
        any: bool,
    ) -> (WireHit, u64) {
        fast_ray(o, d, tmin, tmax, pre, any)
    }

    /// Eight rays (one SoA bundle, the first `lanes` real) against the prepared triangles: the
    /// AVX2 form of [`bundle16`], the same operations with vector masks. Returns the triangles
    /// processed.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn bundle8<const ANY: bool>(
        r: &[f32],
        lanes: usize,
        pre: &[f32],
        out: &mut [WireHit; 8],
    ) -> u64 {
        let ld = |f: usize| load8(r, f);
        let (o, d, tmin) = ([ld(0), ld(1), ld(2)], [ld(3), ld(4), ld(5)], ld(6));
        let up: [f32; 8] = std::array::from_fn(|k| r[56 + k].next_up());
        let mut best_t = _mm256_loadu_ps(up.as_ptr());
        let mut best_a = _mm256_set1_ps(1.0);
        let mut best_i = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
        let mut jv = _mm256_set1_epi32(-1);
        // Padding lanes count as having a hit: any-hit stops when every real ray has one.
        let mut has = padding8(lanes);
        let mut tests = (pre.len() / PRE_WORDS) as u64;
        for (j, t) in pre.chunks_exact(PRE_WORDS).enumerate() {
            let p = fused_numerators::<__m256>(&o, &d, t);
            let closer = fused_accepts(p, tmin, best_t, best_a);
            best_t = _mm256_blendv_ps(best_t, p.2, closer);
            best_a = _mm256_blendv_ps(best_a, p.3, closer);
            // The triangle's index counted in a vector (no move from an integer register).
            jv = _mm256_sub_epi32(jv, _mm256_set1_epi32(-1));
            best_i = _mm256_blendv_ps(best_i, _mm256_castsi256_ps(jv), closer);
            if ANY {
                has = _mm256_or_ps(has, closer);
                if _mm256_movemask_ps(has) == 0xff {
                    tests = j as u64 + 1;
                    break;
                }
            }
        }
        let mut bi = [0i32; 8];
        _mm256_storeu_si256(bi.as_mut_ptr() as *mut __m256i, _mm256_castps_si256(best_i));
        winners(r, &bi, pre, out);
        tests
    }

    /// The answers of one bundle of eight rays (`r`, SoA) from their winning triangles (`bi`, -1
    /// where none): each winner's numerators recomputed by [`pair`] (the operations of the
    /// loops, so the same bits as theirs) and divided as [`finish`] does. Inlined into the
    /// loops, so compiled with their FMA.
    #[inline(always)]
    fn winners(r: &[f32], bi: &[i32], pre: &[f32], out: &mut [WireHit]) {
        // Over the lanes with a winner as the set bits of a mask: one loop exit to predict
        // per bundle, not a branch per lane on whether its ray hit.
        let mut m = bi.iter().enumerate().fold(0u32, |m, (k, &j)| m | (u32::from(j >= 0) << k));
        while m != 0 {
            let k = m.trailing_zeros() as usize;
            m &= m - 1;
            let j = bi[k] as usize;
            let (org, dir, tmin, tmax) = ray_at(r, 8, k);
            out[k] = finish(pair(org, dir, &pre[j * PRE_WORDS..(j + 1) * PRE_WORDS]), tmin, tmax, j);
        }
    }

    /// `f32::next_up` of each lane.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn next_up(x: __m512) -> __m512 {
        let bits = _mm512_castps_si512(x);
        let one = _mm512_set1_epi32(1);
        // Away from -inf by one unit: up for positive values, down in magnitude for negative.
        let neg = _mm512_cmplt_epi32_mask(bits, _mm512_setzero_si512());
        let r = _mm512_mask_sub_epi32(_mm512_add_epi32(bits, one), neg, bits, one);
        // Either zero: the smallest positive subnormal; +inf and positive NaNs stay.
        let zero = _mm512_cmpeq_epi32_mask(
            _mm512_and_si512(bits, _mm512_set1_epi32(i32::MAX)),
            _mm512_setzero_si512(),
        );
        let r = _mm512_mask_mov_epi32(r, zero, one);
        let keep = _mm512_cmpge_epi32_mask(bits, _mm512_set1_epi32(0x7f80_0000));
        _mm512_castsi512_ps(_mm512_mask_mov_epi32(r, keep, bits))
    }

    /// Sixteen rays (two SoA bundles of eight, `lanes0` and `lanes1` of them real) against the
    /// prepared triangles: each lane's answer into `out`. Returns the triangles processed (fewer
    /// than all when any-hit found a hit for every ray).
    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn bundle16<const ANY: bool>(
        r0: &[f32],
        r1: &[f32],
        lanes0: usize,
        lanes1: usize,
        pre: &[f32],
        out: &mut [WireHit; 16],
    ) -> u64 {
        let ld = |f: usize| load16(r0, r1, f);
        let (o, d, tmin) = ([ld(0), ld(1), ld(2)], [ld(3), ld(4), ld(5)], ld(6));
        let mut best_t = next_up(ld(7));
        let mut best_a = _mm512_set1_ps(1.0);
        let mut best_i = _mm512_set1_epi32(-1);
        let mut jv = _mm512_set1_epi32(-1);
        // Padding lanes count as having a hit: any-hit stops when every real ray has one.
        let mut has: __mmask16 = !crate::bundle::real16(lanes0, lanes1);
        let mut tests = (pre.len() / PRE_WORDS) as u64;
        for (j, t) in pre.chunks_exact(PRE_WORDS).enumerate() {
            let p = fused_numerators::<__m512>(&o, &d, t);
            let closer = fused_accepts(p, tmin, best_t, best_a);
            best_t = _mm512_mask_blend_ps(closer, best_t, p.2);
            best_a = _mm512_mask_blend_ps(closer, best_a, p.3);
            jv = _mm512_sub_epi32(jv, _mm512_set1_epi32(-1));
            best_i = _mm512_mask_blend_epi32(closer, best_i, jv);
            if ANY {
                has |= closer;
                if has == 0xffff {
                    tests = j as u64 + 1;
                    break;
                }
            }
        }
        let mut bi = [0i32; 16];
        _mm512_storeu_epi32(bi.as_mut_ptr(), best_i);
        let (lo, hi) = out.split_at_mut(8);
        winners(r0, &bi[..8], pre, lo);
        winners(r1, &bi[8..], pre, hi);
        tests
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    #[test]
    fn simd_next_up_is_f32_next_up() {
        if !crate::level::fast_avx512_available() {
            eprintln!("no AVX-512 here: skipped");
            return;
        }
        let vals = [
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            f32::INFINITY,
            -f32::INFINITY,
            f32::NAN,
            -f32::NAN,
            f32::MAX,
            -f32::MIN_POSITIVE,
            f32::from_bits(1),
            -f32::from_bits(1),
            3.5,
            1e-40,
            -7e30,
            0.1,
        ];
        let mut got = [0f32; 16];
        // SAFETY: AVX-512F is present (checked above).
        unsafe {
            use std::arch::x86_64::*;
            _mm512_storeu_ps(got.as_mut_ptr(), super::x86::next_up(_mm512_loadu_ps(vals.as_ptr())));
        }
        for (x, g) in vals.iter().zip(got) {
            let want = x.next_up();
            assert!(
                want.to_bits() == g.to_bits() || (want.is_nan() && g.is_nan()),
                "{x}: {g} against {want}"
            );
        }
    }
}
