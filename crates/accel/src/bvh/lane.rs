//! The lane operations the packet traversal needs beyond [`SimdF32`] (what the triangle test
//! needs): loads and stores of a packet's rays, `min`/`max` in `minps`/`maxps`'s operand order,
//! reductions over a lane mask, blends, and the integer lanes of a hit's ids. One ray per lane:
//! eight on AVX2 (`__m256`, masks as all-ones lanes) or sixteen on AVX-512 (`__m512`, masks in
//! mask registers), so that [`super::packet`] writes the box test and the closest-hit update once
//! for both widths.

#![cfg(target_arch = "x86_64")]

use super::wide::Slab;
use coray_geom::mt::SimdF32;
use std::arch::x86_64::*;

/// The box test's `minps` and `maxps` (`wide::triangle_slab`): the packet's own `min` and `max`.
macro_rules! slab {
    ($v:ty) => {
        impl Slab for $v {
            #[inline(always)]
            unsafe fn least(self, o: $v) -> $v {
                PacketLane::min(self, o)
            }
            #[inline(always)]
            unsafe fn most(self, o: $v) -> $v {
                PacketLane::max(self, o)
            }
        }
    };
}
slab!(__m256);
slab!(__m512);
slab!(M256x2);

/// One `f32` per ray of a packet, with what the packet traversal does to it.
///
/// # Safety
///
/// As for [`SimdF32`]: every method needs the processor features of its width, which the
/// `#[target_feature]` entry point of that width enables. An implementor is `N` contiguous
/// `f32` lanes, lane 0 first (as its `store` writes them), which [`PacketLane::lane`] reads in
/// place.
pub(super) trait PacketLane: Slab {
    /// Rays (lanes) per packet.
    const N: usize;
    /// One `i32` per ray (instance and triangle ids, below 2^31).
    type Int: Copy;
    /// The first lanes of `x`.
    unsafe fn load(x: &[f32; 16]) -> Self;
    /// Into the first lanes of `x`.
    unsafe fn store(self, x: &mut [f32; 16]);
    /// `minps(self, o)`: `o` where either is NaN.
    unsafe fn min(self, o: Self) -> Self;
    /// `maxps(self, o)`: `o` where either is NaN.
    unsafe fn max(self, o: Self) -> Self;
    /// `self <= o` (ordered) in the lanes of `active`, as bits.
    unsafe fn le_bits(self, o: Self, active: u32) -> u32;
    /// The smallest lane among those of `m` (not empty; those lanes are not NaN).
    unsafe fn min_in(self, m: u32) -> f32;
    /// The largest lane among those of `m` (`-inf` when `m` is empty).
    unsafe fn max_in(self, m: u32) -> f32;
    /// The mask of the lanes set in `bits`.
    unsafe fn mask(bits: u32) -> Self::Mask;
    /// The lanes not in `m`.
    unsafe fn not(m: Self::Mask) -> Self::Mask;
    /// `b` in the lanes of `m`, `a` in the others.
    unsafe fn blend(m: Self::Mask, a: Self, b: Self) -> Self;
    /// `x` in every lane.
    unsafe fn splat_i(x: i32) -> Self::Int;
    /// `b` in the lanes of `m`, `a` in the others.
    unsafe fn blend_i(m: Self::Mask, a: Self::Int, b: Self::Int) -> Self::Int;
    /// `a > b`, signed.
    unsafe fn gt_i(a: Self::Int, b: Self::Int) -> Self::Mask;
    /// `a == b`.
    unsafe fn eq_i(a: Self::Int, b: Self::Int) -> Self::Mask;
    /// Into the first lanes of `x`.
    unsafe fn store_i(a: Self::Int, x: &mut [u32; 16]);
    /// Lane `k` (below [`PacketLane::N`]), read where the value lies: a packet's rays one at a
    /// time without a copy of them lane by lane.
    #[inline(always)]
    unsafe fn lane(&self, k: usize) -> f32 {
        debug_assert!(k < Self::N);
        // SAFETY: an implementor is `N` contiguous `f32` lanes (the trait's contract; `M256x2`
        // is transparent over two `__m256`), and `k < N`.
        unsafe { (self as *const Self as *const f32).add(k).read() }
    }
}

/// The methods of [`PacketLane`] that are one intrinsic each: `$v` the type, `$i` its integer
/// lanes, then its `loadu`, `storeu`, `min`, `max` and `set1_epi32` intrinsics.
macro_rules! one_op {
    ($v:ty, $i:ty, $load:ident, $store:ident, $min:ident, $max:ident, $set1_epi32:ident) => {
        type Int = $i;
        #[inline(always)]
        unsafe fn load(x: &[f32; 16]) -> $v {
            $load(x.as_ptr())
        }
        #[inline(always)]
        unsafe fn store(self, x: &mut [f32; 16]) {
            $store(x.as_mut_ptr(), self)
        }
        #[inline(always)]
        unsafe fn min(self, o: $v) -> $v {
            $min(self, o)
        }
        #[inline(always)]
        unsafe fn max(self, o: $v) -> $v {
            $max(self, o)
        }
        #[inline(always)]
        unsafe fn splat_i(x: i32) -> $i {
            $set1_epi32(x)
        }
    };
}

/// Eight rays, AVX2.
impl PacketLane for __m256 {
    const N: usize = 8;
    one_op!(
        __m256,
        __m256i,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        _mm256_min_ps,
        _mm256_max_ps,
        _mm256_set1_epi32
    );
    #[inline(always)]
    unsafe fn le_bits(self, o: __m256, active: u32) -> u32 {
        (_mm256_movemask_ps(_mm256_cmp_ps(self, o, _CMP_LE_OQ)) as u32) & active
    }
    #[inline(always)]
    unsafe fn min_in(self, m: u32) -> f32 {
        let x = Self::blend(Self::mask(m), _mm256_set1_ps(f32::INFINITY), self);
        let x = _mm256_min_ps(x, _mm256_permute2f128_ps(x, x, 1));
        let x = _mm256_min_ps(x, _mm256_shuffle_ps(x, x, 0b01_00_11_10));
        let x = _mm256_min_ps(x, _mm256_shuffle_ps(x, x, 0b10_11_00_01));
        _mm256_cvtss_f32(x)
    }
    #[inline(always)]
    unsafe fn max_in(self, m: u32) -> f32 {
        let x = Self::blend(Self::mask(m), _mm256_set1_ps(f32::NEG_INFINITY), self);
        let x = _mm256_max_ps(x, _mm256_permute2f128_ps(x, x, 1));
        let x = _mm256_max_ps(x, _mm256_shuffle_ps(x, x, 0b01_00_11_10));
        let x = _mm256_max_ps(x, _mm256_shuffle_ps(x, x, 0b10_11_00_01));
        _mm256_cvtss_f32(x)
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> __m256 {
        let lane = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let set = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lane);
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lane))
    }
    #[inline(always)]
    unsafe fn not(m: __m256) -> __m256 {
        _mm256_xor_ps(m, _mm256_castsi256_ps(_mm256_set1_epi32(-1)))
    }
    #[inline(always)]
    unsafe fn blend(m: __m256, a: __m256, b: __m256) -> __m256 {
        _mm256_blendv_ps(a, b, m)
    }
    #[inline(always)]
    unsafe fn blend_i(m: __m256, a: __m256i, b: __m256i) -> __m256i {
        _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(a), _mm256_castsi256_ps(b), m))
    }
    #[inline(always)]
    unsafe fn gt_i(a: __m256i, b: __m256i) -> __m256 {
        _mm256_castsi256_ps(_mm256_cmpgt_epi32(a, b))
    }
    #[inline(always)]
    unsafe fn eq_i(a: __m256i, b: __m256i) -> __m256 {
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(a, b))
    }
    #[inline(always)]
    unsafe fn store_i(a: __m256i, x: &mut [u32; 16]) {
        _mm256_storeu_si256(x.as_mut_ptr() as *mut __m256i, a)
    }
}

/// Sixteen rays, AVX-512F.
impl PacketLane for __m512 {
    const N: usize = 16;
    one_op!(
        __m512,
        __m512i,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        _mm512_min_ps,
        _mm512_max_ps,
        _mm512_set1_epi32
    );
    #[inline(always)]
    unsafe fn le_bits(self, o: __m512, active: u32) -> u32 {
        _mm512_mask_cmp_ps_mask(active as __mmask16, self, o, _CMP_LE_OQ) as u32
    }
    #[inline(always)]
    unsafe fn min_in(self, m: u32) -> f32 {
        _mm512_mask_reduce_min_ps(m as __mmask16, self)
    }
    #[inline(always)]
    unsafe fn max_in(self, m: u32) -> f32 {
        _mm512_mask_reduce_max_ps(m as __mmask16, self)
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> __mmask16 {
        bits as __mmask16
    }
    #[inline(always)]
    unsafe fn not(m: __mmask16) -> __mmask16 {
        !m
    }
    #[inline(always)]
    unsafe fn blend(m: __mmask16, a: __m512, b: __m512) -> __m512 {
        _mm512_mask_blend_ps(m, a, b)
    }
    #[inline(always)]
    unsafe fn blend_i(m: __mmask16, a: __m512i, b: __m512i) -> __m512i {
        _mm512_mask_blend_epi32(m, a, b)
    }
    #[inline(always)]
    unsafe fn gt_i(a: __m512i, b: __m512i) -> __mmask16 {
        _mm512_cmpgt_epi32_mask(a, b)
    }
    #[inline(always)]
    unsafe fn eq_i(a: __m512i, b: __m512i) -> __mmask16 {
        _mm512_cmpeq_epi32_mask(a, b)
    }
    #[inline(always)]
    unsafe fn store_i(a: __m512i, x: &mut [u32; 16]) {
        _mm512_storeu_si512(x.as_mut_ptr() as *mut __m512i, a)
    }
}

/// Sixteen rays on AVX2: two halves of eight lanes (lane `k` in half `k / 8`), so that a pixel's
/// 4 x 4 samples travel as one packet where AVX-512 is not there. Every operation is the
/// `__m256` one on each half, so each lane gets exactly the values it gets in a packet of eight.
#[derive(Clone, Copy)]
#[repr(transparent)]
pub(super) struct M256x2(pub [__m256; 2]);

impl SimdF32 for M256x2 {
    type Mask = M256x2;
    #[inline(always)]
    unsafe fn splat(x: f32) -> M256x2 {
        M256x2([_mm256_set1_ps(x); 2])
    }
    #[inline(always)]
    unsafe fn add(self, o: M256x2) -> M256x2 {
        M256x2([self.0[0].add(o.0[0]), self.0[1].add(o.0[1])])
    }
    #[inline(always)]
    unsafe fn sub(self, o: M256x2) -> M256x2 {
        M256x2([self.0[0].sub(o.0[0]), self.0[1].sub(o.0[1])])
    }
    #[inline(always)]
    unsafe fn mul(self, o: M256x2) -> M256x2 {
        M256x2([self.0[0].mul(o.0[0]), self.0[1].mul(o.0[1])])
    }
    #[inline(always)]
    unsafe fn recip(self) -> M256x2 {
        M256x2([self.0[0].recip(), self.0[1].recip()])
    }
    #[inline(always)]
    unsafe fn abs(self) -> M256x2 {
        M256x2([self.0[0].abs(), self.0[1].abs()])
    }
    #[inline(always)]
    unsafe fn flip_sign(self, by: M256x2) -> M256x2 {
        M256x2([self.0[0].flip_sign(by.0[0]), self.0[1].flip_sign(by.0[1])])
    }
    #[inline(always)]
    unsafe fn cmp(self, o: M256x2, p: coray_geom::mt::Cmp) -> M256x2 {
        M256x2([self.0[0].cmp(o.0[0], p), self.0[1].cmp(o.0[1], p)])
    }
    #[inline(always)]
    unsafe fn and(m: M256x2, n: M256x2) -> M256x2 {
        M256x2([_mm256_and_ps(m.0[0], n.0[0]), _mm256_and_ps(m.0[1], n.0[1])])
    }
    #[inline(always)]
    unsafe fn or(m: M256x2, n: M256x2) -> M256x2 {
        M256x2([_mm256_or_ps(m.0[0], n.0[0]), _mm256_or_ps(m.0[1], n.0[1])])
    }
    #[inline(always)]
    unsafe fn bits(m: M256x2) -> u32 {
        (_mm256_movemask_ps(m.0[0]) as u32) | (_mm256_movemask_ps(m.0[1]) as u32) << 8
    }
}

impl PacketLane for M256x2 {
    const N: usize = 16;
    type Int = [__m256i; 2];
    #[inline(always)]
    unsafe fn load(x: &[f32; 16]) -> M256x2 {
        M256x2([_mm256_loadu_ps(x.as_ptr()), _mm256_loadu_ps(x.as_ptr().add(8))])
    }
    #[inline(always)]
    unsafe fn store(self, x: &mut [f32; 16]) {
        _mm256_storeu_ps(x.as_mut_ptr(), self.0[0]);
        _mm256_storeu_ps(x.as_mut_ptr().add(8), self.0[1]);
    }
    #[inline(always)]
    unsafe fn min(self, o: M256x2) -> M256x2 {
        M256x2([_mm256_min_ps(self.0[0], o.0[0]), _mm256_min_ps(self.0[1], o.0[1])])
    }
    #[inline(always)]
    unsafe fn max(self, o: M256x2) -> M256x2 {
        M256x2([_mm256_max_ps(self.0[0], o.0[0]), _mm256_max_ps(self.0[1], o.0[1])])
    }
    #[inline(always)]
    unsafe fn le_bits(self, o: M256x2, active: u32) -> u32 {
        (self.0[0].le_bits(o.0[0], active) | self.0[1].le_bits(o.0[1], active >> 8) << 8) & active
    }
    #[inline(always)]
    unsafe fn min_in(self, m: u32) -> f32 {
        // Each half's lanes of `m` (an empty half gives +inf), then the smaller.
        let x = _mm256_min_ps(
            __m256::blend(__m256::mask(m), _mm256_set1_ps(f32::INFINITY), self.0[0]),
            __m256::blend(__m256::mask(m >> 8), _mm256_set1_ps(f32::INFINITY), self.0[1]),
        );
        x.min_in(0xff)
    }
    #[inline(always)]
    unsafe fn max_in(self, m: u32) -> f32 {
        let x = _mm256_max_ps(
            __m256::blend(__m256::mask(m), _mm256_set1_ps(f32::NEG_INFINITY), self.0[0]),
            __m256::blend(__m256::mask(m >> 8), _mm256_set1_ps(f32::NEG_INFINITY), self.0[1]),
        );
        x.max_in(0xff)
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> M256x2 {
        M256x2([__m256::mask(bits), __m256::mask(bits >> 8)])
    }
    #[inline(always)]
    unsafe fn not(m: M256x2) -> M256x2 {
        M256x2([__m256::not(m.0[0]), __m256::not(m.0[1])])
    }
    #[inline(always)]
    unsafe fn blend(m: M256x2, a: M256x2, b: M256x2) -> M256x2 {
        M256x2([__m256::blend(m.0[0], a.0[0], b.0[0]), __m256::blend(m.0[1], a.0[1], b.0[1])])
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> [__m256i; 2] {
        [_mm256_set1_epi32(x); 2]
    }
    #[inline(always)]
    unsafe fn blend_i(m: M256x2, a: [__m256i; 2], b: [__m256i; 2]) -> [__m256i; 2] {
        [__m256::blend_i(m.0[0], a[0], b[0]), __m256::blend_i(m.0[1], a[1], b[1])]
    }
    #[inline(always)]
    unsafe fn gt_i(a: [__m256i; 2], b: [__m256i; 2]) -> M256x2 {
        M256x2([__m256::gt_i(a[0], b[0]), __m256::gt_i(a[1], b[1])])
    }
    #[inline(always)]
    unsafe fn eq_i(a: [__m256i; 2], b: [__m256i; 2]) -> M256x2 {
        M256x2([__m256::eq_i(a[0], b[0]), __m256::eq_i(a[1], b[1])])
    }
    #[inline(always)]
    unsafe fn store_i(a: [__m256i; 2], x: &mut [u32; 16]) {
        _mm256_storeu_si256(x.as_mut_ptr() as *mut __m256i, a[0]);
        _mm256_storeu_si256(x.as_mut_ptr().add(8) as *mut __m256i, a[1]);
    }
}
