//! The batch kernel: every ray of a batch against every triangle of it, closest hit or any hit.
//!
//! Three implementations compute bit-identical results: [`Level::Scalar`] (the reference:
//! `coray_geom::intersect_triangle` per pair), [`Level::Avx2`] (8 rays per instruction) and
//! [`Level::Avx512`] (16 rays). All three are `coray_geom::mt::moller_trumbore` (at one, eight and
//! sixteen lanes): the scalar sequence of IEEE operations (no fused multiply-add, a true
//! division), so they agree to the bit; the level is
//! chosen at run time, so one binary runs on any x86-64. Two further levels run the opt-in fast
//! kernel ([`crate::fast`]: fused multiply-adds, no division per test), which is not
//! bit-identical to these, and [`Level::Narrow`] emulates the FPGA design's reduced-precision
//! arithmetic (`coray_geom::narrow`) in scalar code.

use crate::bundle::{Kernel, Two, Widths};
use crate::protocol::{BatchHeader, Program, TaskView, WireHit, TRI_WORDS};
use coray_geom::{intersect_triangle, Ray, Vec3};

pub use crate::level::Level;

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
    let simd = matches!(level, Level::Avx2 | Level::Avx512);
    let widths = Widths { sixteen: level == Level::Avx512, lone_sixteen: false, eight: simd };
    let mut kernel =
        Exact { tris, pre: &pre, raw, any: view.program == Program::AnyHit, narrow: level == Level::Narrow };
    crate::bundle::walk(view, h, first_bundle, n_bundles, widths, &mut kernel, out)
}

/// The exact kernel over one batch's triangles, as the bundle walk takes it: raw (a, b, c), or
/// prepared (a, b - a, c - a) for the SIMD widths unless `raw`.
struct Exact<'a> {
    tris: &'a [f32],
    pre: &'a [f32],
    raw: bool,
    any: bool,
    /// The narrow model instead of the reference, ray by ray.
    narrow: bool,
}

impl Kernel for Exact<'_> {
    #[cfg(target_arch = "x86_64")]
    #[inline]
    fn sixteen(&mut self, two: Two<'_>, res: &mut [WireHit; 16]) -> u64 {
        // SAFETY: the walk takes sixteen lanes only at the AVX-512 level, which is only chosen
        // where the processor has AVX-512F.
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
        // SAFETY: the walk takes eight lanes only at the AVX2 and AVX-512 levels, which are only
        // chosen where the processor has AVX2.
        unsafe {
            if self.raw {
                x86::bundle8::<true>(r, lanes, self.tris, self.any, res)
            } else {
                x86::bundle8::<false>(r, lanes, self.pre, self.any, res)
            }
        }
    }

    #[inline]
    fn one(&mut self, bundle: &[f32], rb: usize, k: usize) -> (WireHit, u64) {
        let (org, dir, tmin, tmax) = crate::bundle::ray_at(bundle, rb, k);
        let ray = Ray::with_interval(Vec3::from(org), Vec3::from(dir), tmin, tmax);
        // Where no SIMD path took the bundle: the reference, or the narrow model.
        if self.narrow {
            ray_against(&ray, self.tris, self.any, coray_geom::narrow::intersect_triangle_narrow)
        } else {
            scalar_ray(&ray, self.tris, self.any)
        }
    }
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

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use crate::bundle::x86::{load16, load8, padding8};
    use coray_geom::mt::{moller_trumbore, NoExit, PretestU, SimdF32};
    use std::arch::x86_64::*;

    /// Eight rays (one SoA bundle, the first `lanes` real) against all triangles, given as
    /// (a, b - a, c - a), or with `RAW` as (a, b, c). Moller-Trumbore in eight lanes
    /// (`coray_geom::mt`) with the conservative pre-test on `u` before the division and an exit
    /// after `u` ([`PretestU`]). Returns the triangles processed (fewer than all when every ray
    /// found any hit).
    #[target_feature(enable = "avx2")]
    pub unsafe fn bundle8<const RAW: bool>(
        r: &[f32],
        lanes: usize,
        tris: &[f32],
        any: bool,
        out: &mut [WireHit; 8],
    ) -> u64 {
        let ld = |f: usize| load8(r, f);
        let (o, d, tmin) = ([ld(0), ld(1), ld(2)], [ld(3), ld(4), ld(5)], ld(6));
        let mut best_t = ld(7);
        let mut best_u = _mm256_setzero_ps();
        let mut best_v = _mm256_setzero_ps();
        let mut best_i = _mm256_set1_epi32(-1);
        // Padding lanes count as done, so that any-hit can stop when every real ray hit.
        let mut has = padding8(lanes);
        let mut tests = 0u64;
        for (j, t) in tris.chunks_exact(TRI_WORDS).enumerate() {
            tests += 1;
            let s = _mm256_set1_ps;
            let a = [s(t[0]), s(t[1]), s(t[2])];
            // Prepared: (a, b - a, c - a); raw: (a, b, c), subtracted here.
            let e = |k: usize| if RAW { t[k] - t[k % 3] } else { t[k] };
            let (e1, e2) = ([s(e(3)), s(e(4)), s(e(5))], [s(e(6)), s(e(7)), s(e(8))]);
            let Some(c) = moller_trumbore::<__m256, PretestU>(&o, &d, &a, &e1, &e2, 0xff) else {
                continue;
            };
            // First hit: t <= tmax; later: strictly closer than the best.
            let closer = _mm256_or_ps(c.t.lt(best_t), _mm256_andnot_ps(has, c.t.le(best_t)));
            let ok = _mm256_and_ps(c.ok, _mm256_and_ps(c.t.ge(tmin), closer));
            if _mm256_movemask_ps(ok) == 0 {
                continue;
            }
            best_t = _mm256_blendv_ps(best_t, c.t, ok);
            best_u = _mm256_blendv_ps(best_u, c.u, ok);
            best_v = _mm256_blendv_ps(best_v, c.v, ok);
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
        let (mut bt, mut bu, mut bv, mut bi) = ([0f32; 8], [0f32; 8], [0f32; 8], [0i32; 8]);
        _mm256_storeu_ps(bt.as_mut_ptr(), best_t);
        _mm256_storeu_ps(bu.as_mut_ptr(), best_u);
        _mm256_storeu_ps(bv.as_mut_ptr(), best_v);
        _mm256_storeu_si256(bi.as_mut_ptr() as *mut __m256i, best_i);
        answers(&bt, &bu, &bv, &bi, out);
        tests
    }

    /// Sixteen rays (two SoA bundles of eight, `lanes0` and `lanes1` of them real) against all
    /// triangles, given as (a, b - a, c - a): Moller-Trumbore in sixteen lanes with no exits
    /// ([`NoExit`]). Returns the triangles processed.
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
        let (o, d, tmin) = ([ld(0), ld(1), ld(2)], [ld(3), ld(4), ld(5)], ld(6));
        let mut best_t = ld(7);
        let mut best_u = _mm512_setzero_ps();
        let mut best_v = _mm512_setzero_ps();
        let mut best_i = _mm512_set1_epi32(-1);
        let mut has: __mmask16 = !crate::bundle::real16(lanes0, lanes1);
        // The triangles processed: all of them, unless any-hit stops early.
        let mut tests = (tris.len() / TRI_WORDS) as u64;
        for (j, t) in tris.chunks_exact(TRI_WORDS).enumerate() {
            let s = _mm512_set1_ps;
            let (a, e1, e2) =
                ([s(t[0]), s(t[1]), s(t[2])], [s(t[3]), s(t[4]), s(t[5])], [s(t[6]), s(t[7]), s(t[8])]);
            // No early exit: with thesis-like batches a bundle of sixteen goes on past the
            // first checks for too many triangles for a branch to guess, so every test runs
            // to the end and the masks decide (`coray bench kernel`: about 1.35 times the
            // kernel with exits). The AVX2 kernel keeps its exits: without them it was no
            // faster, its division costing twice as much per ray.
            let Some(c) = moller_trumbore::<__m512, NoExit>(&o, &d, &a, &e1, &e2, 0xffff) else {
                continue; // (never: NoExit does not leave early)
            };
            // First hit: t <= tmax; later: strictly closer than the best.
            let closer = _mm512_mask_cmp_ps_mask(c.ok, c.t, best_t, _CMP_LT_OQ)
                | _mm512_mask_cmp_ps_mask(c.ok & !has, c.t, best_t, _CMP_LE_OQ);
            let ok = _mm512_mask_cmp_ps_mask(closer, c.t, tmin, _CMP_GE_OQ);
            best_t = _mm512_mask_blend_ps(ok, best_t, c.t);
            best_u = _mm512_mask_blend_ps(ok, best_u, c.u);
            best_v = _mm512_mask_blend_ps(ok, best_v, c.v);
            best_i = _mm512_mask_blend_epi32(ok, best_i, _mm512_set1_epi32(j as i32));
            has |= ok;
            if ANY && has == 0xffff {
                tests = j as u64 + 1;
                break;
            }
        }
        let (mut bt, mut bu, mut bv, mut bi) = ([0f32; 16], [0f32; 16], [0f32; 16], [0i32; 16]);
        _mm512_storeu_ps(bt.as_mut_ptr(), best_t);
        _mm512_storeu_ps(bu.as_mut_ptr(), best_u);
        _mm512_storeu_ps(bv.as_mut_ptr(), best_v);
        _mm512_storeu_epi32(bi.as_mut_ptr(), best_i);
        answers(&bt, &bu, &bv, &bi, out);
        tests
    }

    /// Each lane's answer from the best `t`, `u`, `v` and triangle (`-1`: none) per lane.
    #[inline(always)]
    fn answers(bt: &[f32], bu: &[f32], bv: &[f32], bi: &[i32], out: &mut [WireHit]) {
        for k in 0..out.len() {
            out[k] = if bi[k] < 0 {
                WireHit::MISS
            } else {
                WireHit { t: bt[k], u: bu[k], v: bv[k], index: bi[k] as u32 }
            };
        }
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
