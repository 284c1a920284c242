//! The batch kernel: every ray of a batch against every triangle of it, closest hit or any hit.
//!
//! Three implementations compute bit-identical results: [`Level::Scalar`] (the reference:
//! `coray_geom::intersect_triangle` per pair), [`Level::Avx2`] (8 rays per instruction) and
//! [`Level::Avx512`] (16 rays). The SIMD versions perform exactly the scalar sequence of IEEE
//! operations (no fused multiply-add, a true division), so they agree to the bit; the level is
//! chosen at run time, so one binary runs on any x86-64. Two further levels run the opt-in fast
//! kernel ([`crate::fast`]: fused multiply-adds, no division per test), which is not
//! bit-identical to these, and [`Level::Narrow`] emulates the FPGA design's reduced-precision
//! arithmetic (`coray_geom::narrow`) in scalar code.

use crate::protocol::{BatchHeader, Program, TaskView, WireHit, RAY_WORDS, TRI_WORDS};
use coray_geom::{intersect_triangle, Ray, Vec3};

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
            Level::FastAvx2 => crate::fast::avx2_available(),
            Level::FastAvx512 => crate::fast::avx512_available(),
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

/// Runs rays `[first_bundle, first_bundle + n_bundles)` of batch `h` against all its triangles,
/// writing one result per real ray into `out` (which starts at the first ray of
/// `first_bundle`). Returns the ray-triangle tests performed.
pub fn run_bundles(
    view: &TaskView,
    h: &BatchHeader,
    first_bundle: usize,
    n_bundles: usize,
    level: Level,
    out: &mut [WireHit],
) -> u64 {
    if !level.is_exact() && level != Level::Narrow {
        return crate::fast::run_bundles(view, h, first_bundle, n_bundles, level, out);
    }
    let rb = view.bundles.rays as usize;
    let rays = view.rays(h);
    let tris = view.tris(h);
    // The SIMD paths read each triangle as (a, b - a, c - a): computed once per call here (the
    // same f32 subtractions Moller-Trumbore does), not once per ray bundle; for a single bundle
    // (the small batches of scenes of many small voxels) the kernel subtracts as it goes
    // instead, the same subtractions without a pass over the triangles first.
    let raw = n_bundles == 1;
    let pre: Vec<f32> = if matches!(level, Level::Scalar | Level::Narrow) || raw {
        Vec::new()
    } else {
        tris.chunks_exact(TRI_WORDS)
            .flat_map(|t| {
                [
                    t[0],
                    t[1],
                    t[2],
                    t[3] - t[0],
                    t[4] - t[1],
                    t[5] - t[2],
                    t[6] - t[0],
                    t[7] - t[1],
                    t[8] - t[2],
                ]
            })
            .collect()
    };
    let any = view.program == Program::AnyHit;
    let narrow = level == Level::Narrow;
    let mut tests = 0u64;
    let mut b = first_bundle;
    let end = first_bundle + n_bundles;
    while b < end {
        let lanes = (h.ray_count as usize - b * rb).min(rb);
        let o = (b - first_bundle) * rb;
        let bundle = &rays[b * rb * RAY_WORDS..(b + 1) * rb * RAY_WORDS];
        #[cfg(target_arch = "x86_64")]
        {
            if level == Level::Avx512 && rb == 8 && b + 1 < end {
                let lanes2 = (h.ray_count as usize - (b + 1) * rb).min(rb);
                let next = &rays[(b + 1) * rb * RAY_WORDS..(b + 2) * rb * RAY_WORDS];
                let mut res = [WireHit::MISS; 16];
                // SAFETY: the level is only chosen when the processor has AVX-512F.
                let done = unsafe {
                    if any {
                        x86::bundle16::<true>(bundle, next, lanes, lanes2, &pre, &mut res)
                    } else {
                        x86::bundle16::<false>(bundle, next, lanes, lanes2, &pre, &mut res)
                    }
                };
                tests += done * (lanes + lanes2) as u64;
                out[o..o + lanes].copy_from_slice(&res[..lanes]);
                out[o + rb..o + rb + lanes2].copy_from_slice(&res[8..8 + lanes2]);
                b += 2;
                continue;
            }
            if (level == Level::Avx2 || level == Level::Avx512) && rb == 8 {
                let mut res = [WireHit::MISS; 8];
                // SAFETY: the level is only chosen when the processor has AVX2.
                let done = unsafe {
                    if raw {
                        x86::bundle8::<true>(bundle, lanes, tris, any, &mut res)
                    } else {
                        x86::bundle8::<false>(bundle, lanes, &pre, any, &mut res)
                    }
                };
                tests += done * lanes as u64;
                out[o..o + lanes].copy_from_slice(&res[..lanes]);
                b += 1;
                continue;
            }
        }
        for k in 0..lanes {
            let f = |field: usize| bundle[field * rb + k];
            let ray =
                Ray::with_interval(Vec3::new(f(0), f(1), f(2)), Vec3::new(f(3), f(4), f(5)), f(6), f(7));
            // Where no SIMD path took the bundle: the reference, or the narrow model.
            let (hit, n) = if narrow {
                ray_against(&ray, tris, any, coray_geom::narrow::intersect_triangle_narrow)
            } else {
                scalar_ray(&ray, tris, any)
            };
            out[o + k] = hit;
            tests += n;
        }
        b += 1;
    }
    tests
}

/// One ray against a triangle list: the reference.
pub fn scalar_ray(ray: &Ray, tris: &[f32], any: bool) -> (WireHit, u64) {
    ray_against(ray, tris, any, intersect_triangle)
}

/// One ray against a triangle list with the triangle test `test`.
#[inline]
fn ray_against(
    ray: &Ray,
    tris: &[f32],
    any: bool,
    test: impl Fn(&Ray, Vec3, Vec3, Vec3) -> Option<coray_geom::TriHit>,
) -> (WireHit, u64) {
    let mut r = *ray;
    let mut best = WireHit::MISS;
    let mut tests = 0;
    for (j, t) in tris.chunks_exact(TRI_WORDS).enumerate() {
        tests += 1;
        let a = Vec3::new(t[0], t[1], t[2]);
        let b = Vec3::new(t[3], t[4], t[5]);
        let c = Vec3::new(t[6], t[7], t[8]);
        if let Some(h) = test(&r, a, b, c) {
            // Triangles come in ascending index: on equal t the earlier one stays.
            if !best.is_hit() || h.t < best.t {
                best = WireHit { t: h.t, u: h.u, v: h.v, index: j as u32 };
                r.tmax = h.t;
            }
            if any {
                break;
            }
        }
    }
    (best, tests)
}

/// The conservative pre-test of the AVX2 kernel (the AVX-512 one runs every test to the end).
/// With `det` the determinant and `n = s . p`,
/// the exact `u = n * (1 / det)` lies within about 2.4e-7 of `n / det` for `u` near the
/// accepted range `[-EDGE_EPS, 1 + EDGE_EPS]`; so a lane with `n * sign(det)` outside
/// `[MAY_LO |det|, MAY_HI |det|]` (margins of 1e-6) cannot pass the exact test, and a bundle in
/// which no lane can pass skips the division. Below `MAY_TINY` the products could underflow,
/// so such lanes always go to the exact test. The results are unchanged (tested bit for bit).
const MAY_LO: f32 = -(coray_geom::EDGE_EPS + 1e-6);
const MAY_HI: f32 = 1.0 + coray_geom::EDGE_EPS + 1e-6;
const MAY_TINY: f32 = 1e-30;

#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use super::*;
    use coray_geom::EDGE_EPS;
    use std::arch::x86_64::*;

    /// Eight rays (one SoA bundle, the first `lanes` real) against all triangles, given as
    /// (a, b - a, c - a). Returns the
    /// triangles processed (fewer than all when every ray found any hit).
    #[target_feature(enable = "avx2")]
    pub unsafe fn bundle8<const RAW: bool>(
        r: &[f32],
        lanes: usize,
        tris: &[f32],
        any: bool,
        out: &mut [WireHit; 8],
    ) -> u64 {
        let ld = |f: usize| _mm256_loadu_ps(r[f * 8..f * 8 + 8].as_ptr());
        let (ox, oy, oz, dx, dy, dz, tmin, tmax) = (ld(0), ld(1), ld(2), ld(3), ld(4), ld(5), ld(6), ld(7));
        let mut best_t = tmax;
        let mut best_u = _mm256_setzero_ps();
        let mut best_v = _mm256_setzero_ps();
        let mut best_i = _mm256_set1_epi32(-1);
        // Padding lanes count as done, so that any-hit can stop when every real ray hit.
        let pad: [i32; 8] = std::array::from_fn(|k| if k < lanes { 0 } else { -1 });
        let mut has = _mm256_castsi256_ps(_mm256_loadu_si256(pad.as_ptr() as *const __m256i));
        let zero = _mm256_setzero_ps();
        let inf = _mm256_set1_ps(f32::INFINITY);
        let sign = _mm256_set1_ps(-0.0);
        let neps = _mm256_set1_ps(-EDGE_EPS);
        let one_eps = _mm256_set1_ps(1.0 + EDGE_EPS);
        let ones = _mm256_set1_ps(1.0);
        let lo_k = _mm256_set1_ps(MAY_LO);
        let hi_k = _mm256_set1_ps(MAY_HI);
        let tiny = _mm256_set1_ps(MAY_TINY);
        let mut tests = 0u64;
        for (j, t) in tris.chunks_exact(TRI_WORDS).enumerate() {
            tests += 1;
            let s = _mm256_set1_ps;
            let (ax, ay, az) = (s(t[0]), s(t[1]), s(t[2]));
            // Prepared: (a, b - a, c - a); raw: (a, b, c), subtracted here.
            let e = |k: usize| if RAW { t[k] - t[k % 3] } else { t[k] };
            let (e1x, e1y, e1z) = (s(e(3)), s(e(4)), s(e(5)));
            let (e2x, e2y, e2z) = (s(e(6)), s(e(7)), s(e(8)));
            let px = _mm256_sub_ps(_mm256_mul_ps(dy, e2z), _mm256_mul_ps(dz, e2y));
            let py = _mm256_sub_ps(_mm256_mul_ps(dz, e2x), _mm256_mul_ps(dx, e2z));
            let pz = _mm256_sub_ps(_mm256_mul_ps(dx, e2y), _mm256_mul_ps(dy, e2x));
            let det = _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(e1x, px), _mm256_mul_ps(e1y, py)),
                _mm256_mul_ps(e1z, pz),
            );
            let adet = _mm256_andnot_ps(sign, det);
            let mut ok =
                _mm256_and_ps(_mm256_cmp_ps(adet, zero, _CMP_GT_OQ), _mm256_cmp_ps(adet, inf, _CMP_LT_OQ));
            let sx = _mm256_sub_ps(ox, ax);
            let sy = _mm256_sub_ps(oy, ay);
            let sz = _mm256_sub_ps(oz, az);
            let unum = _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(sx, px), _mm256_mul_ps(sy, py)),
                _mm256_mul_ps(sz, pz),
            );
            // A conservative test on the unscaled u skips the division when no lane can pass
            // (see `MAY_LO`); lanes that pass it are decided exactly below.
            let us = _mm256_xor_ps(unum, _mm256_and_ps(det, sign));
            let may = _mm256_or_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps(us, _mm256_mul_ps(adet, lo_k), _CMP_GE_OQ),
                    _mm256_cmp_ps(us, _mm256_mul_ps(adet, hi_k), _CMP_LE_OQ),
                ),
                _mm256_cmp_ps(adet, tiny, _CMP_LT_OQ),
            );
            if _mm256_movemask_ps(_mm256_and_ps(ok, may)) == 0 {
                continue;
            }
            let inv = _mm256_div_ps(ones, det);
            let u = _mm256_mul_ps(unum, inv);
            ok = _mm256_and_ps(
                ok,
                _mm256_and_ps(_mm256_cmp_ps(u, neps, _CMP_GE_OQ), _mm256_cmp_ps(u, one_eps, _CMP_LE_OQ)),
            );
            if _mm256_movemask_ps(ok) == 0 {
                continue;
            }
            let qx = _mm256_sub_ps(_mm256_mul_ps(sy, e1z), _mm256_mul_ps(sz, e1y));
            let qy = _mm256_sub_ps(_mm256_mul_ps(sz, e1x), _mm256_mul_ps(sx, e1z));
            let qz = _mm256_sub_ps(_mm256_mul_ps(sx, e1y), _mm256_mul_ps(sy, e1x));
            let v = _mm256_mul_ps(
                _mm256_add_ps(
                    _mm256_add_ps(_mm256_mul_ps(dx, qx), _mm256_mul_ps(dy, qy)),
                    _mm256_mul_ps(dz, qz),
                ),
                inv,
            );
            ok = _mm256_and_ps(
                ok,
                _mm256_and_ps(
                    _mm256_cmp_ps(v, neps, _CMP_GE_OQ),
                    _mm256_cmp_ps(_mm256_add_ps(u, v), one_eps, _CMP_LE_OQ),
                ),
            );
            let tt = _mm256_mul_ps(
                _mm256_add_ps(
                    _mm256_add_ps(_mm256_mul_ps(e2x, qx), _mm256_mul_ps(e2y, qy)),
                    _mm256_mul_ps(e2z, qz),
                ),
                inv,
            );
            // First hit: t <= tmax; later: strictly closer than the best.
            let closer = _mm256_or_ps(
                _mm256_cmp_ps(tt, best_t, _CMP_LT_OQ),
                _mm256_andnot_ps(has, _mm256_cmp_ps(tt, best_t, _CMP_LE_OQ)),
            );
            ok = _mm256_and_ps(ok, _mm256_and_ps(_mm256_cmp_ps(tt, tmin, _CMP_GE_OQ), closer));
            if _mm256_movemask_ps(ok) == 0 {
                continue;
            }
            best_t = _mm256_blendv_ps(best_t, tt, ok);
            best_u = _mm256_blendv_ps(best_u, u, ok);
            best_v = _mm256_blendv_ps(best_v, v, ok);
            best_i = _mm256_castps_si256(_mm256_blendv_ps(
                _mm256_castsi256_ps(best_i),
                _mm256_castsi256_ps(_mm256_set1_epi32(j as i32)),
                ok,
            ));
            has = _mm256_or_ps(has, ok);
            if any && _mm256_movemask_ps(has) == 0xff {
                break;
            }
        }
        let mut bt = [0f32; 8];
        let mut bu = [0f32; 8];
        let mut bv = [0f32; 8];
        let mut bi = [0i32; 8];
        _mm256_storeu_ps(bt.as_mut_ptr(), best_t);
        _mm256_storeu_ps(bu.as_mut_ptr(), best_u);
        _mm256_storeu_ps(bv.as_mut_ptr(), best_v);
        _mm256_storeu_si256(bi.as_mut_ptr() as *mut __m256i, best_i);
        for k in 0..8 {
            out[k] = if bi[k] < 0 {
                WireHit::MISS
            } else {
                WireHit { t: bt[k], u: bu[k], v: bv[k], index: bi[k] as u32 }
            };
        }
        tests
    }

    /// Field `f` of two SoA bundles of eight rays as one sixteen-lane vector (`r0` in the low
    /// half): how the AVX-512 loops, exact and fast, take two bundles at once.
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

    /// Sixteen rays (two SoA bundles of eight, `lanes0` and `lanes1` of them real) against all
    /// triangles, given as (a, b - a, c - a). Returns the triangles processed.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn bundle16<const ANY: bool>(
        r0: &[f32],
        r1: &[f32],
        lanes0: usize,
        lanes1: usize,
        tris: &[f32],
        out: &mut [WireHit; 16],
    ) -> u64 {
        let ld = |f: usize| load16(r0, r1, f);
        let (ox, oy, oz, dx, dy, dz, tmin, tmax) = (ld(0), ld(1), ld(2), ld(3), ld(4), ld(5), ld(6), ld(7));
        let mut best_t = tmax;
        let mut best_u = _mm512_setzero_ps();
        let mut best_v = _mm512_setzero_ps();
        let mut best_i = _mm512_set1_epi32(-1);
        let real: __mmask16 = ((1u32 << lanes0) - 1) as u16 | ((((1u32 << lanes1) - 1) as u16) << 8);
        let mut has: __mmask16 = !real;
        let zero = _mm512_setzero_ps();
        let inf = _mm512_set1_ps(f32::INFINITY);
        let neps = _mm512_set1_ps(-EDGE_EPS);
        let one_eps = _mm512_set1_ps(1.0 + EDGE_EPS);
        let ones = _mm512_set1_ps(1.0);
        // The triangles processed: all of them, unless any-hit stops early.
        let mut tests = (tris.len() / TRI_WORDS) as u64;
        for (j, t) in tris.chunks_exact(TRI_WORDS).enumerate() {
            let s = _mm512_set1_ps;
            let (ax, ay, az) = (s(t[0]), s(t[1]), s(t[2]));
            let (e1x, e1y, e1z) = (s(t[3]), s(t[4]), s(t[5]));
            let (e2x, e2y, e2z) = (s(t[6]), s(t[7]), s(t[8]));
            let px = _mm512_sub_ps(_mm512_mul_ps(dy, e2z), _mm512_mul_ps(dz, e2y));
            let py = _mm512_sub_ps(_mm512_mul_ps(dz, e2x), _mm512_mul_ps(dx, e2z));
            let pz = _mm512_sub_ps(_mm512_mul_ps(dx, e2y), _mm512_mul_ps(dy, e2x));
            let det = _mm512_add_ps(
                _mm512_add_ps(_mm512_mul_ps(e1x, px), _mm512_mul_ps(e1y, py)),
                _mm512_mul_ps(e1z, pz),
            );
            let adet = _mm512_abs_ps(det);
            // Each further condition is a masked compare: the mask ANDs in for free.
            let mut ok =
                _mm512_mask_cmp_ps_mask(_mm512_cmp_ps_mask(adet, zero, _CMP_GT_OQ), adet, inf, _CMP_LT_OQ);
            let sx = _mm512_sub_ps(ox, ax);
            let sy = _mm512_sub_ps(oy, ay);
            let sz = _mm512_sub_ps(oz, az);
            let unum = _mm512_add_ps(
                _mm512_add_ps(_mm512_mul_ps(sx, px), _mm512_mul_ps(sy, py)),
                _mm512_mul_ps(sz, pz),
            );
            // No early exit: with thesis-like batches a bundle of sixteen goes on past these
            // first checks for too many triangles for a branch to guess, so every test runs
            // to the end and the masks decide (`coray bench kernel`: about 1.35 times the
            // kernel with exits). The AVX2 kernel keeps its exits: without them it was no
            // faster, its division costing twice as much per ray.
            let inv = _mm512_div_ps(ones, det);
            let u = _mm512_mul_ps(unum, inv);
            ok = _mm512_mask_cmp_ps_mask(ok, u, neps, _CMP_GE_OQ);
            ok = _mm512_mask_cmp_ps_mask(ok, u, one_eps, _CMP_LE_OQ);
            let qx = _mm512_sub_ps(_mm512_mul_ps(sy, e1z), _mm512_mul_ps(sz, e1y));
            let qy = _mm512_sub_ps(_mm512_mul_ps(sz, e1x), _mm512_mul_ps(sx, e1z));
            let qz = _mm512_sub_ps(_mm512_mul_ps(sx, e1y), _mm512_mul_ps(sy, e1x));
            let v = _mm512_mul_ps(
                _mm512_add_ps(
                    _mm512_add_ps(_mm512_mul_ps(dx, qx), _mm512_mul_ps(dy, qy)),
                    _mm512_mul_ps(dz, qz),
                ),
                inv,
            );
            ok = _mm512_mask_cmp_ps_mask(ok, v, neps, _CMP_GE_OQ);
            ok = _mm512_mask_cmp_ps_mask(ok, _mm512_add_ps(u, v), one_eps, _CMP_LE_OQ);
            let tt = _mm512_mul_ps(
                _mm512_add_ps(
                    _mm512_add_ps(_mm512_mul_ps(e2x, qx), _mm512_mul_ps(e2y, qy)),
                    _mm512_mul_ps(e2z, qz),
                ),
                inv,
            );
            // First hit: t <= tmax; later: strictly closer than the best.
            let closer = _mm512_mask_cmp_ps_mask(ok, tt, best_t, _CMP_LT_OQ)
                | _mm512_mask_cmp_ps_mask(ok & !has, tt, best_t, _CMP_LE_OQ);
            ok = _mm512_mask_cmp_ps_mask(closer, tt, tmin, _CMP_GE_OQ);
            best_t = _mm512_mask_blend_ps(ok, best_t, tt);
            best_u = _mm512_mask_blend_ps(ok, best_u, u);
            best_v = _mm512_mask_blend_ps(ok, best_v, v);
            best_i = _mm512_mask_blend_epi32(ok, best_i, _mm512_set1_epi32(j as i32));
            has |= ok;
            if ANY && has == 0xffff {
                tests = j as u64 + 1;
                break;
            }
        }
        let mut bt = [0f32; 16];
        let mut bu = [0f32; 16];
        let mut bv = [0f32; 16];
        let mut bi = [0i32; 16];
        _mm512_storeu_ps(bt.as_mut_ptr(), best_t);
        _mm512_storeu_ps(bu.as_mut_ptr(), best_u);
        _mm512_storeu_ps(bv.as_mut_ptr(), best_v);
        _mm512_storeu_epi32(bi.as_mut_ptr(), best_i);
        for k in 0..16 {
            out[k] = if bi[k] < 0 {
                WireHit::MISS
            } else {
                WireHit { t: bt[k], u: bu[k], v: bv[k], index: bi[k] as u32 }
            };
        }
        tests
    }
}

/// Runs a whole task on one thread at the given level: the results, in task order, and the tests.
pub fn run_task(view: &TaskView, level: Level) -> (Vec<WireHit>, u64) {
    let mut out = vec![WireHit::MISS; view.total_rays as usize];
    let mut tests = 0;
    for b in 0..view.batch_count {
        let h = view.batch(b);
        let o = h.result_offset as usize;
        tests +=
            run_bundles(view, &h, 0, h.ray_bundles as usize, level, &mut out[o..o + h.ray_count as usize]);
    }
    (out, tests)
}
