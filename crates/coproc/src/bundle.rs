//! The wire's ray bundles as the kernels read them, exact ([`crate::kernel`]) and fast
//! ([`crate::fast`]): a bundle is `rb` rays as structures of arrays, field by field (`ox` of
//! every ray, then `oy`, ..., then `tmax`; [`crate::protocol::RAY_WORDS`] fields), with padding
//! lanes after the real rays of the last bundle of a batch. [`walk`] takes a batch's bundles
//! through a [`Kernel`] at the widths its level runs.

use crate::protocol::{BatchHeader, TaskView, WireHit, RAY_WORDS};

/// Which widths a kernel level takes bundles of eight rays at (`walk` falls back to one ray at
/// a time for the others, and for bundles of another size).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Widths {
    /// Two bundles at once, sixteen lanes.
    pub sixteen: bool,
    /// The last bundle alone through the sixteen lanes too (its upper half padding), rather
    /// than through eight.
    pub lone_sixteen: bool,
    /// One bundle, eight lanes.
    pub eight: bool,
}

/// Two bundles of eight rays taken as sixteen lanes: `lanes0` real rays of `r0`, then `lanes1`
/// of `r1` (which is `r0` again when `lanes1` is zero).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Two<'a> {
    pub r0: &'a [f32],
    pub r1: &'a [f32],
    pub lanes0: usize,
    pub lanes1: usize,
}

/// A kernel's implementations at each width, for [`walk`]. The SIMD ones return the triangles
/// processed (all of them, or fewer where any-hit found a hit for every ray); `walk` calls
/// only those its [`Widths`] allow, so a kernel without them (another architecture) keeps the
/// defaults.
pub(crate) trait Kernel {
    /// Two bundles of eight into `res`, the first one's rays first.
    fn sixteen(&mut self, two: Two<'_>, res: &mut [WireHit; 16]) -> u64 {
        let _ = (two, res);
        unreachable!("no sixteen-lane kernel here")
    }
    /// One bundle of eight (`lanes` real rays) into `res`.
    fn eight(&mut self, r: &[f32], lanes: usize, res: &mut [WireHit; 8]) -> u64 {
        let _ = (r, lanes, res);
        unreachable!("no eight-lane kernel here")
    }
    /// Ray `k` of a bundle of `rb` rays: its answer and the tests performed.
    fn one(&mut self, bundle: &[f32], rb: usize, k: usize) -> (WireHit, u64);
}

/// Runs bundles `[first_bundle, first_bundle + n_bundles)` of batch `h` through `kernel`, one
/// result per real ray into `out` (which starts at the first ray of `first_bundle`): two
/// bundles at once, one, or ray by ray, as `widths` allows. Returns the ray-triangle tests
/// performed.
#[inline(always)]
pub(crate) fn walk(
    view: &TaskView,
    h: &BatchHeader,
    first_bundle: usize,
    n_bundles: usize,
    widths: Widths,
    kernel: &mut impl Kernel,
    out: &mut [WireHit],
) -> u64 {
    let rb = view.bundles.rays as usize;
    let rays = view.rays(h);
    let real = |b: usize| (h.ray_count as usize - b * rb).min(rb);
    let bundle = |b: usize| &rays[b * rb * RAY_WORDS..(b + 1) * rb * RAY_WORDS];
    let (mut tests, mut b, end) = (0u64, first_bundle, first_bundle + n_bundles);
    while b < end {
        let (lanes, o, r) = (real(b), (b - first_bundle) * rb, bundle(b));
        let two = b + 1 < end;
        if rb == 8 && widths.sixteen && (two || widths.lone_sixteen) {
            let (lanes2, next) = if two { (real(b + 1), bundle(b + 1)) } else { (0, r) };
            let mut res = [WireHit::MISS; 16];
            let pair = Two { r0: r, r1: next, lanes0: lanes, lanes1: lanes2 };
            tests += kernel.sixteen(pair, &mut res) * (lanes + lanes2) as u64;
            out[o..o + lanes].copy_from_slice(&res[..lanes]);
            if two {
                out[o + rb..o + rb + lanes2].copy_from_slice(&res[8..8 + lanes2]);
            }
            b += 1 + two as usize;
        } else if rb == 8 && widths.eight {
            let mut res = [WireHit::MISS; 8];
            tests += kernel.eight(r, lanes, &mut res) * lanes as u64;
            out[o..o + lanes].copy_from_slice(&res[..lanes]);
            b += 1;
        } else {
            for k in 0..lanes {
                let (hit, n) = kernel.one(r, rb, k);
                out[o + k] = hit;
                tests += n;
            }
            b += 1;
        }
    }
    tests
}

/// Ray `k` of a bundle of `rb` rays: origin, direction, `tmin`, `tmax`.
#[inline(always)]
pub(crate) fn ray_at(bundle: &[f32], rb: usize, k: usize) -> ([f32; 3], [f32; 3], f32, f32) {
    let f = |field: usize| bundle[field * rb + k];
    ([f(0), f(1), f(2)], [f(3), f(4), f(5)], f(6), f(7))
}

/// The real lanes of two bundles of eight taken as sixteen (`lanes0` of the first, in the low
/// half, and `lanes1` of the second), as a bit mask.
#[inline(always)]
pub(crate) fn real16(lanes0: usize, lanes1: usize) -> u16 {
    ((1u32 << lanes0) - 1) as u16 | ((((1u32 << lanes1) - 1) as u16) << 8)
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use std::arch::x86_64::*;

    /// Field `f` of a bundle of eight rays as one vector.
    #[inline(always)]
    pub(crate) unsafe fn load8(r: &[f32], f: usize) -> __m256 {
        _mm256_loadu_ps(r[f * 8..f * 8 + 8].as_ptr())
    }

    /// The padding lanes of a bundle of eight whose first `lanes` are real, all ones (so that
    /// any-hit can stop when every real ray has a hit).
    #[inline(always)]
    pub(crate) unsafe fn padding8(lanes: usize) -> __m256 {
        let pad: [i32; 8] = std::array::from_fn(|k| if k < lanes { 0 } else { -1 });
        _mm256_castsi256_ps(_mm256_loadu_si256(pad.as_ptr() as *const __m256i))
    }

    /// Field `f` of two bundles of eight rays as one sixteen-lane vector (`r0` in the low half):
    /// how the AVX-512 loops, exact and fast, take two bundles at once.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(crate) unsafe fn load16(r0: &[f32], r1: &[f32], f: usize) -> __m512 {
        let lo = _mm256_loadu_ps(r0[f * 8..f * 8 + 8].as_ptr());
        let hi = _mm256_loadu_ps(r1[f * 8..f * 8 + 8].as_ptr());
        _mm512_castpd_ps(_mm512_insertf64x4(
            _mm512_castps_pd(_mm512_castps256_ps512(lo)),
            _mm256_castps_pd(hi),
            1,
        ))
    }
}
