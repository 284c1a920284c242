//! Moller-Trumbore written once per arithmetic, generic over the lane width (as Embree's
//! `MoellerTrumboreIntersectorK<M, K>`): one lane (`f32`, the reference
//! [`crate::intersect_triangle`]), eight (AVX2, `__m256`) or sixteen (AVX-512, `__m512`), and
//! the FPGA's reduced precision ([`crate::narrow::Narrow`], one lane).
//!
//! - [`moller_trumbore`] is the exact test: the IEEE operations of the reference in its order
//!   (no fused multiply-add, a true division), so every width gives the same bits. Where a
//!   kernel leaves early when no lane can hit is a [`Schedule`] (a type parameter, so each
//!   kernel keeps the exits it was measured with); exits only skip lanes that fail anyway, so
//!   they never change a result.
//! - [`fused_numerators`] and [`fused_accepts`] are the fast kernel's test (`coray_coproc::fast`):
//!   numerators with fused multiply-adds and no division, the same operations at every width.
//!
//! The arithmetic is the [`SimdF32`] trait (and [`Fused`] for multiply-adds), implemented with
//! `#[inline(always)]` methods. Call the generic functions from inside a function compiled with
//! the lane type's processor features (`#[target_feature(enable = "avx2")]`, say), so that they
//! inline with those instructions.
//!
//! ```
//! use coray_geom::mt::{moller_trumbore, Scalar};
//! let (o, d) = ([0.25f32, 0.25, 1.0], [0.0f32, 0.0, -2.0]);
//! let (a, e1, e2) = ([0f32; 3], [1.0f32, 0.0, 0.0], [0.0f32, 1.0, 0.0]);
//! // SAFETY: `f32` lanes need no processor features.
//! let c = unsafe { moller_trumbore::<f32, Scalar>(&o, &d, &a, &e1, &e2, 1) }.unwrap();
//! assert!(c.ok && c.t == 0.5 && c.u == 0.25 && c.v == 0.25);
//! ```

use crate::EDGE_EPS;

/// Lanes of `f32`: the operations the triangle tests are made of.
///
/// Comparisons are ordered (false where either operand is NaN) and give a [`SimdF32::Mask`]
/// (`bool` for one lane, a vector of all-ones lanes for AVX2, a bit mask for AVX-512).
///
/// # Safety
///
/// Every method needs the lane type's processor features (none for `f32`, AVX for `__m256`,
/// AVX-512F for `__m512`): call them only where the processor has those, from code compiled
/// with them (inside a `#[target_feature]` function) so that they inline.
pub trait SimdF32: Copy {
    /// Which lanes a comparison holds in.
    type Mask: Copy;

    /// `x` in every lane, unchanged (not rounded to a narrower format).
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn splat(x: f32) -> Self;
    /// # Safety
    ///
    /// See the trait.
    unsafe fn add(self, o: Self) -> Self;
    /// # Safety
    ///
    /// See the trait.
    unsafe fn sub(self, o: Self) -> Self;
    /// # Safety
    ///
    /// See the trait.
    unsafe fn mul(self, o: Self) -> Self;
    /// `1 / self`, correctly rounded (a true division, never an approximation).
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn recip(self) -> Self;
    /// `|self|` (the sign bit cleared).
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn abs(self) -> Self;
    /// `self` with its sign flipped in the lanes where `by` has its sign bit set.
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn flip_sign(self, by: Self) -> Self;
    /// `self p o`, ordered: false where either is NaN.
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn cmp(self, o: Self, p: Cmp) -> Self::Mask;
    /// [`SimdF32::cmp`] in the lanes of `m`, false in the others (one masked compare on
    /// AVX-512, where the mask ANDs in for free).
    ///
    /// # Safety
    ///
    /// See the trait.
    #[inline(always)]
    unsafe fn cmp_in(self, o: Self, p: Cmp, m: Self::Mask) -> Self::Mask {
        Self::and(m, self.cmp(o, p))
    }
    /// # Safety
    ///
    /// See the trait.
    unsafe fn and(m: Self::Mask, n: Self::Mask) -> Self::Mask;
    /// # Safety
    ///
    /// See the trait.
    unsafe fn or(m: Self::Mask, n: Self::Mask) -> Self::Mask;
    /// The mask as bits, lane `k` in bit `k`.
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn bits(m: Self::Mask) -> u32;

    /// `self < o`.
    ///
    /// # Safety
    ///
    /// See the trait.
    #[inline(always)]
    unsafe fn lt(self, o: Self) -> Self::Mask {
        self.cmp(o, Cmp::Lt)
    }
    /// `self <= o`.
    ///
    /// # Safety
    ///
    /// See the trait.
    #[inline(always)]
    unsafe fn le(self, o: Self) -> Self::Mask {
        self.cmp(o, Cmp::Le)
    }
    /// `self > o`.
    ///
    /// # Safety
    ///
    /// See the trait.
    #[inline(always)]
    unsafe fn gt(self, o: Self) -> Self::Mask {
        self.cmp(o, Cmp::Gt)
    }
    /// `self >= o`.
    ///
    /// # Safety
    ///
    /// See the trait.
    #[inline(always)]
    unsafe fn ge(self, o: Self) -> Self::Mask {
        self.cmp(o, Cmp::Ge)
    }
}

/// An ordered comparison (false where either operand is NaN).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cmp {
    Lt,
    Le,
    Gt,
    Ge,
}

/// [`SimdF32`] with fused multiply-adds (each rounded once), for the fast kernel.
///
/// # Safety
///
/// As for [`SimdF32`], with FMA as well for the vector types.
pub trait Fused: SimdF32 {
    /// `self * b + c`, rounded once.
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn mul_add(self, b: Self, c: Self) -> Self;
    /// `self * b - c`, rounded once.
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn mul_sub(self, b: Self, c: Self) -> Self;
    /// `self` where `self < o`, else `o` (as `minps`: `o` when either is NaN).
    ///
    /// # Safety
    ///
    /// See the trait.
    unsafe fn min(self, o: Self) -> Self;
}

/// The mask methods of a one-lane [`SimdF32`] (`Mask = bool`): `f32` here, and
/// [`crate::narrow::Narrow`].
macro_rules! bool_mask {
    () => {
        type Mask = bool;
        #[inline(always)]
        unsafe fn and(m: bool, n: bool) -> bool {
            m & n
        }
        #[inline(always)]
        unsafe fn or(m: bool, n: bool) -> bool {
            m | n
        }
        #[inline(always)]
        unsafe fn bits(m: bool) -> u32 {
            m as u32
        }
    };
}
pub(crate) use bool_mask;

impl SimdF32 for f32 {
    bool_mask!();
    #[inline(always)]
    unsafe fn splat(x: f32) -> f32 {
        x
    }
    #[inline(always)]
    unsafe fn add(self, o: f32) -> f32 {
        self + o
    }
    #[inline(always)]
    unsafe fn sub(self, o: f32) -> f32 {
        self - o
    }
    #[inline(always)]
    unsafe fn mul(self, o: f32) -> f32 {
        self * o
    }
    #[inline(always)]
    unsafe fn recip(self) -> f32 {
        1.0 / self
    }
    #[inline(always)]
    unsafe fn abs(self) -> f32 {
        f32::abs(self)
    }
    #[inline(always)]
    unsafe fn flip_sign(self, by: f32) -> f32 {
        f32::from_bits(self.to_bits() ^ (by.to_bits() & 0x8000_0000))
    }
    #[inline(always)]
    unsafe fn cmp(self, o: f32, p: Cmp) -> bool {
        match p {
            Cmp::Lt => self < o,
            Cmp::Le => self <= o,
            Cmp::Gt => self > o,
            Cmp::Ge => self >= o,
        }
    }
}

impl Fused for f32 {
    /// `f32::mul_add`: the instruction where the caller is compiled with FMA, else a library
    /// call (correctly rounded either way).
    #[inline(always)]
    unsafe fn mul_add(self, b: f32, c: f32) -> f32 {
        f32::mul_add(self, b, c)
    }
    #[inline(always)]
    unsafe fn mul_sub(self, b: f32, c: f32) -> f32 {
        f32::mul_add(self, b, -c)
    }
    #[inline(always)]
    unsafe fn min(self, o: f32) -> f32 {
        if self < o {
            self
        } else {
            o
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Cmp, Fused, SimdF32};
    use std::arch::x86_64::*;

    /// The methods of a vector [`SimdF32`] and [`Fused`] that are one intrinsic each, named
    /// by the vector's prefix (`_mm256`, `_mm512`): `$v` the type, then its `set1`, `add`,
    /// `sub`, `mul`, `div`, `fmadd`, `fmsub` and `min` intrinsics.
    macro_rules! vector {
        ($v:ty, $set1:ident, $add:ident, $sub:ident, $mul:ident, $div:ident) => {
            #[inline(always)]
            unsafe fn splat(x: f32) -> $v {
                $set1(x)
            }
            #[inline(always)]
            unsafe fn add(self, o: $v) -> $v {
                $add(self, o)
            }
            #[inline(always)]
            unsafe fn sub(self, o: $v) -> $v {
                $sub(self, o)
            }
            #[inline(always)]
            unsafe fn mul(self, o: $v) -> $v {
                $mul(self, o)
            }
            #[inline(always)]
            unsafe fn recip(self) -> $v {
                $div($set1(1.0), self)
            }
        };
        (fused $v:ty, $fmadd:ident, $fmsub:ident, $min:ident) => {
            impl Fused for $v {
                #[inline(always)]
                unsafe fn mul_add(self, b: $v, c: $v) -> $v {
                    $fmadd(self, b, c)
                }
                #[inline(always)]
                unsafe fn mul_sub(self, b: $v, c: $v) -> $v {
                    $fmsub(self, b, c)
                }
                #[inline(always)]
                unsafe fn min(self, o: $v) -> $v {
                    $min(self, o)
                }
            }
        };
    }

    /// Eight lanes, AVX (the kernels that use it enable AVX2); masks are all-ones lanes.
    impl SimdF32 for __m256 {
        type Mask = __m256;
        vector!(__m256, _mm256_set1_ps, _mm256_add_ps, _mm256_sub_ps, _mm256_mul_ps, _mm256_div_ps);
        #[inline(always)]
        unsafe fn abs(self) -> __m256 {
            _mm256_andnot_ps(_mm256_set1_ps(-0.0), self)
        }
        #[inline(always)]
        unsafe fn flip_sign(self, by: __m256) -> __m256 {
            _mm256_xor_ps(self, _mm256_and_ps(by, _mm256_set1_ps(-0.0)))
        }
        #[inline(always)]
        unsafe fn cmp(self, o: __m256, p: Cmp) -> __m256 {
            match p {
                Cmp::Lt => _mm256_cmp_ps(self, o, _CMP_LT_OQ),
                Cmp::Le => _mm256_cmp_ps(self, o, _CMP_LE_OQ),
                Cmp::Gt => _mm256_cmp_ps(self, o, _CMP_GT_OQ),
                Cmp::Ge => _mm256_cmp_ps(self, o, _CMP_GE_OQ),
            }
        }
        #[inline(always)]
        unsafe fn and(m: __m256, n: __m256) -> __m256 {
            _mm256_and_ps(m, n)
        }
        #[inline(always)]
        unsafe fn or(m: __m256, n: __m256) -> __m256 {
            _mm256_or_ps(m, n)
        }
        #[inline(always)]
        unsafe fn bits(m: __m256) -> u32 {
            _mm256_movemask_ps(m) as u32
        }
    }

    // Needs FMA as well.
    vector!(fused __m256, _mm256_fmadd_ps, _mm256_fmsub_ps, _mm256_min_ps);

    /// Sixteen lanes, AVX-512F; masks are mask registers.
    impl SimdF32 for __m512 {
        type Mask = __mmask16;
        vector!(__m512, _mm512_set1_ps, _mm512_add_ps, _mm512_sub_ps, _mm512_mul_ps, _mm512_div_ps);
        #[inline(always)]
        unsafe fn abs(self) -> __m512 {
            _mm512_abs_ps(self)
        }
        /// `self ^ (by & sign)` in one instruction (truth table `0xf0 ^ (0xcc & 0xaa) = 0x78`).
        #[inline(always)]
        unsafe fn flip_sign(self, by: __m512) -> __m512 {
            _mm512_castsi512_ps(_mm512_ternarylogic_epi32(
                _mm512_castps_si512(self),
                _mm512_castps_si512(by),
                _mm512_set1_epi32(i32::MIN),
                0x78,
            ))
        }
        #[inline(always)]
        unsafe fn cmp(self, o: __m512, p: Cmp) -> __mmask16 {
            self.cmp_in(o, p, 0xffff)
        }
        #[inline(always)]
        unsafe fn cmp_in(self, o: __m512, p: Cmp, m: __mmask16) -> __mmask16 {
            match p {
                Cmp::Lt => _mm512_mask_cmp_ps_mask(m, self, o, _CMP_LT_OQ),
                Cmp::Le => _mm512_mask_cmp_ps_mask(m, self, o, _CMP_LE_OQ),
                Cmp::Gt => _mm512_mask_cmp_ps_mask(m, self, o, _CMP_GT_OQ),
                Cmp::Ge => _mm512_mask_cmp_ps_mask(m, self, o, _CMP_GE_OQ),
            }
        }
        #[inline(always)]
        unsafe fn and(m: __mmask16, n: __mmask16) -> __mmask16 {
            m & n
        }
        #[inline(always)]
        unsafe fn or(m: __mmask16, n: __mmask16) -> __mmask16 {
            m | n
        }
        #[inline(always)]
        unsafe fn bits(m: __mmask16) -> u32 {
            m as u32
        }
    }

    // Needs FMA as well.
    vector!(fused __m512, _mm512_fmadd_ps, _mm512_fmsub_ps, _mm512_min_ps);
}

/// `a - b`, lane by lane on each axis.
///
/// # Safety
///
/// As for [`SimdF32`].
#[inline(always)]
pub unsafe fn sub3<L: SimdF32>(a: &[L; 3], b: &[L; 3]) -> [L; 3] {
    [a[0].sub(b[0]), a[1].sub(b[1]), a[2].sub(b[2])]
}

/// `a x b`, in [`crate::Vec3::cross`]'s order of operations.
#[inline(always)]
unsafe fn cross<L: SimdF32>(a: &[L; 3], b: &[L; 3]) -> [L; 3] {
    [
        a[1].mul(b[2]).sub(a[2].mul(b[1])),
        a[2].mul(b[0]).sub(a[0].mul(b[2])),
        a[0].mul(b[1]).sub(a[1].mul(b[0])),
    ]
}

/// `a . b`, in [`crate::Vec3::dot`]'s order of operations.
#[inline(always)]
unsafe fn dot<L: SimdF32>(a: &[L; 3], b: &[L; 3]) -> L {
    a[0].mul(b[0]).add(a[1].mul(b[1])).add(a[2].mul(b[2]))
}

/// The conservative pre-test of the SIMD kernels ([`Pretest`]). With `det` the determinant and
/// `n = s . p`, the exact `u = n * (1 / det)` lies within about 2.4e-7 of `n / det` for `u` near
/// the accepted range `[-EDGE_EPS, 1 + EDGE_EPS]`; so a lane with `n * sign(det)` outside
/// `[MAY_LO |det|, MAY_HI |det|]` (margins of 1e-6) cannot pass the exact test (likewise `v`
/// and `u + v`), and a test in which no lane can pass skips the division. Below `MAY_TINY` the
/// products could underflow, so such lanes always go to the exact test. The results are
/// unchanged (tested bit for bit against the scalar reference).
pub const MAY_LO: f32 = -(EDGE_EPS + 1e-6);
/// See [`MAY_LO`].
pub const MAY_HI: f32 = 1.0 + EDGE_EPS + 1e-6;
/// See [`MAY_LO`].
pub const MAY_TINY: f32 = 1e-30;

/// Which conservative pre-test (see [`MAY_LO`]) runs before the division.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pretest {
    None,
    /// On the unscaled `u`.
    U,
    /// On the unscaled `u`, `v` and `u + v` (with `q` computed before the division), and its
    /// mask kept in the answer.
    Uv,
}

/// Where [`moller_trumbore`] leaves early, returning `None`, when no lane of `active` can hit
/// any more. Exits and pre-tests skip only work whose lanes would fail anyway: every schedule
/// gives the same answers, and each kernel uses the one it was measured fastest with.
pub trait Schedule {
    /// After the determinant (none is non-zero and finite).
    const EXIT_DET: bool;
    /// The pre-test before the division, which leaves when no lane passes it.
    const PRETEST: Pretest;
    /// After the tests on `u`.
    const EXIT_U: bool;
    /// After the tests on `v` and `u + v`.
    const EXIT_V: bool;
}

/// A [`Schedule`]: `name: exit_det, pretest, exit_u, exit_v`.
macro_rules! schedule {
    ($(#[$doc:meta])* $name:ident: $det:expr, $pre:expr, $u:expr, $v:expr) => {
        $(#[$doc])*
        pub struct $name;
        impl Schedule for $name {
            const EXIT_DET: bool = $det;
            const PRETEST: Pretest = $pre;
            const EXIT_U: bool = $u;
            const EXIT_V: bool = $v;
        }
    };
}

schedule!(
    /// One lane that branches at every step: the scalar reference [`crate::intersect_triangle`].
    Scalar: true, Pretest::None, true, true
);
schedule!(
    /// The BVH leaves and packets (`coray_accel`): one exit, after the pre-test on `u` and `v`.
    PretestUv: false, Pretest::Uv, false, false
);
schedule!(
    /// The co-processor's AVX2 kernel: the pre-test on `u`, then an exit after `u`.
    PretestU: false, Pretest::U, true, false
);
schedule!(
    /// No exits: every test runs to the end and the masks decide (the co-processor's AVX-512
    /// kernel, whose branches would guess badly, and the narrow model, as the RTL's pipeline).
    NoExit: false, Pretest::None, false, false
);

/// What [`moller_trumbore`] finds: the lanes whose determinant is usable and whose barycentrics
/// lie within [`EDGE_EPS`] of the triangle (`ok`), and per lane `u`, `v` and `t`. The interval
/// on `t` is the caller's to test (a ray's `[tmin, tmax]`, or closer than the best hit so far).
#[derive(Clone, Copy)]
pub struct Candidate<L: SimdF32> {
    pub ok: L::Mask,
    pub u: L,
    pub v: L,
    pub t: L,
}

/// `q = s x e1` and `d . q`.
#[inline(always)]
unsafe fn q_and_v<L: SimdF32>(s: &[L; 3], e1: &[L; 3], d: &[L; 3]) -> ([L; 3], L) {
    let q = cross(s, e1);
    let vnum = dot(d, &q);
    (q, vnum)
}

/// Moller-Trumbore, two-sided, for rays `o + t d` against triangles given as the corner `a`
/// and the edges `e1 = b - a`, `e2 = c - a` (each a ray or triangle per lane, or one broadcast):
/// `p = d x e2`, `det = e1 . p`, `s = o - a`, `q = s x e1`, `inv = 1 / det`, `u = (s . p) inv`,
/// `v = (d . q) inv`, `t = (e2 . q) inv`, accepting a non-zero finite `det` and `u, v >=
/// -EDGE_EPS`, `u <= 1 + EDGE_EPS`, `u + v <= 1 + EDGE_EPS`. In `f32` lanes these are the
/// reference's operations in its order; in [`crate::narrow::Narrow`] lanes, the RTL's.
///
/// `None` where the schedule `S` left early because no lane of `active` (a bit mask) could
/// hit; lanes outside `active` are computed too, only not waited for.
///
/// # Safety
///
/// The processor has `L`'s features (see [`SimdF32`]).
#[inline(always)]
pub unsafe fn moller_trumbore<L: SimdF32, S: Schedule>(
    o: &[L; 3],
    d: &[L; 3],
    a: &[L; 3],
    e1: &[L; 3],
    e2: &[L; 3],
    active: u32,
) -> Option<Candidate<L>> {
    let p = cross(d, e2);
    let det = dot(e1, &p);
    let adet = det.abs();
    // Also rejects NaN determinants.
    // Each further test refines `ok` (a masked compare on AVX-512: the mask ANDs in for free).
    let mut ok = adet.cmp_in(L::splat(f32::INFINITY), Cmp::Lt, adet.gt(L::splat(0.0)));
    if S::EXIT_DET && L::bits(ok) & active == 0 {
        return None;
    }
    let s = sub3(o, a);
    let unum = dot(&s, &p);
    let early = if S::PRETEST == Pretest::Uv { Some(q_and_v(&s, e1, d)) } else { None };
    if S::PRETEST != Pretest::None {
        let us = unum.flip_sign(det);
        let lo = adet.mul(L::splat(MAY_LO));
        let hi = adet.mul(L::splat(MAY_HI));
        let mut may = L::and(us.ge(lo), us.le(hi));
        if let Some((_, vnum)) = early {
            let vs = vnum.flip_sign(det);
            may = L::and(may, L::and(vs.ge(lo), us.add(vs).le(hi)));
        }
        let may = L::or(may, adet.lt(L::splat(MAY_TINY)));
        if L::bits(L::and(ok, may)) & active == 0 {
            return None;
        }
        if S::PRETEST == Pretest::Uv {
            ok = L::and(ok, may);
        }
    }
    let inv = det.recip();
    let u = unum.mul(inv);
    let (neps, one_eps) = (L::splat(-EDGE_EPS), L::splat(1.0 + EDGE_EPS));
    ok = u.cmp_in(one_eps, Cmp::Le, u.cmp_in(neps, Cmp::Ge, ok));
    if S::EXIT_U && L::bits(ok) & active == 0 {
        return None;
    }
    let (q, vnum) = match early {
        Some(qv) => qv,
        None => q_and_v(&s, e1, d),
    };
    let v = vnum.mul(inv);
    ok = u.add(v).cmp_in(one_eps, Cmp::Le, v.cmp_in(neps, Cmp::Ge, ok));
    if S::EXIT_V && L::bits(ok) & active == 0 {
        return None;
    }
    let t = dot(e2, &q).mul(inv);
    Some(Candidate { ok, u, v, t })
}

/// [`moller_trumbore`] for rays with an interval: `ok` also holds `tmin <= t <= tmax`.
///
/// # Safety
///
/// The processor has `L`'s features (see [`SimdF32`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub unsafe fn moller_trumbore_in<L: SimdF32, S: Schedule>(
    o: &[L; 3],
    d: &[L; 3],
    a: &[L; 3],
    e1: &[L; 3],
    e2: &[L; 3],
    tmin: L,
    tmax: L,
    active: u32,
) -> Option<Candidate<L>> {
    let c = moller_trumbore::<L, S>(o, d, a, e1, e2, active)?;
    Some(Candidate { ok: c.t.cmp_in(tmax, Cmp::Le, c.t.cmp_in(tmin, Cmp::Ge, c.ok)), ..c })
}

/// Floats per triangle prepared for the fused test: `a`, `e1`, `-e2`, `n = e1 x e2`.
pub const FUSED_WORDS: usize = 12;

/// `x . y` fused: `x2 y2 + (x1 y1 + x0 y0)`, each sum with a multiply-add.
#[inline(always)]
unsafe fn fused_dot<L: Fused>(x: &[L; 3], y: &[L; 3]) -> L {
    x[2].mul_add(y[2], x[1].mul_add(y[1], x[0].mul(y[0])))
}

/// The fast kernel's test of rays `o + t d` against one prepared triangle `tri` (`a`, `e1`,
/// `-e2`, `n = e1 x e2`: [`FUSED_WORDS`] floats, broadcast to every lane): `s = a - o`,
/// `c = d x s`, `den = n . d` and the numerators `U = -e2 . c`, `V = e1 . c`, `T = n . s`, every
/// product summed with a fused multiply-add, the sign of `den` folded into each. Returns
/// `(U, V, T, |den|)`: `u = U / |den|` and so on are Moller-Trumbore's quantities, rounded
/// differently.
///
/// # Safety
///
/// The processor has `L`'s features, FMA included (see [`Fused`]).
#[inline(always)]
pub unsafe fn fused_numerators<L: Fused>(o: &[L; 3], d: &[L; 3], tri: &[f32]) -> (L, L, L, L) {
    let s = [L::splat(tri[0]).sub(o[0]), L::splat(tri[1]).sub(o[1]), L::splat(tri[2]).sub(o[2])];
    let c = [
        d[1].mul_sub(s[2], d[2].mul(s[1])),
        d[2].mul_sub(s[0], d[0].mul(s[2])),
        d[0].mul_sub(s[1], d[1].mul(s[0])),
    ];
    let e1 = [L::splat(tri[3]), L::splat(tri[4]), L::splat(tri[5])];
    let ne2 = [L::splat(tri[6]), L::splat(tri[7]), L::splat(tri[8])];
    let n = [L::splat(tri[9]), L::splat(tri[10]), L::splat(tri[11])];
    let den = fused_dot(&n, d);
    let un = fused_dot(&ne2, &c);
    let vn = fused_dot(&e1, &c);
    let tn = fused_dot(&n, &s);
    (un.flip_sign(den), vn.flip_sign(den), tn.flip_sign(den), den.abs())
}

/// Whether the numerators `(U, V, T, |den|)` of [`fused_numerators`] are a hit within
/// `[tmin, ...)` and closer than the best so far, `best_t / best_a`: `|den|` finite,
/// `min(U, V) >= -EDGE_EPS |den|`, `U + V <= (1 + EDGE_EPS) |den|`, `T >= tmin |den|` and
/// `T best_a - best_t |den| < 0` (fused). A zero `den` fails the last two at once.
///
/// # Safety
///
/// The processor has `L`'s features, FMA included (see [`Fused`]).
#[inline(always)]
pub unsafe fn fused_accepts<L: Fused>(p: (L, L, L, L), tmin: L, best_t: L, best_a: L) -> L::Mask {
    let (u, v, t, a) = p;
    let mut ok = a.lt(L::splat(f32::INFINITY));
    ok = u.min(v).cmp_in(a.mul(L::splat(-EDGE_EPS)), Cmp::Ge, ok);
    ok = u.add(v).cmp_in(a.mul(L::splat(1.0 + EDGE_EPS)), Cmp::Le, ok);
    ok = t.cmp_in(tmin.mul(a), Cmp::Ge, ok);
    let diff = t.mul_sub(best_a, best_t.mul(a));
    diff.cmp_in(L::splat(0.0), Cmp::Lt, ok)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small generator of rays and triangles around the unit cube, with edge cases mixed in.
    struct Rng(u64);
    impl Rng {
        fn f(&mut self) -> f32 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((self.0 >> 40) as f32) / (1u64 << 24) as f32 * 2.0 - 1.0
        }
        fn v(&mut self) -> [f32; 3] {
            [self.f(), self.f(), self.f()]
        }
    }

    /// `[o, d, a, e1, e2]` per case.
    fn cases(n: usize) -> Vec<[[f32; 3]; 5]> {
        let mut r = Rng(7);
        (0..n)
            .map(|k| {
                let a = r.v();
                let mut e1 = r.v();
                let e2 = if k % 17 == 0 { e1 } else { r.v() };
                if k % 29 == 0 {
                    e1[1] = f32::NAN;
                }
                let o = [r.f() * 0.3, r.f() * 0.3, 2.0];
                let d = [r.f() * 0.5, r.f() * 0.5, -1.0];
                [o, d, a, e1, e2]
            })
            .collect()
    }

    type Answer = Option<(u32, u32, u32)>;

    fn answer<S: Schedule>(o: &[f32; 3], d: &[f32; 3], a: &[f32; 3], e1: &[f32; 3], e2: &[f32; 3]) -> Answer {
        // SAFETY: f32 lanes need no processor features.
        let c = unsafe { moller_trumbore::<f32, S>(o, d, a, e1, e2, 1) }?;
        c.ok.then_some((c.t.to_bits(), c.u.to_bits(), c.v.to_bits()))
    }

    /// Every schedule accepts the same lanes with the same bits as the scalar one (exits and
    /// pre-tests only skip lanes that fail).
    #[test]
    fn schedules_agree_with_the_scalar_one() {
        let mut hits = 0;
        for [o, d, a, e1, e2] in cases(20000) {
            let want = answer::<Scalar>(&o, &d, &a, &e1, &e2);
            hits += want.is_some() as u32;
            assert_eq!(answer::<PretestUv>(&o, &d, &a, &e1, &e2), want);
            assert_eq!(answer::<PretestU>(&o, &d, &a, &e1, &e2), want);
            assert_eq!(answer::<NoExit>(&o, &d, &a, &e1, &e2), want);
        }
        assert!(hits > 400, "only {hits} hits: the comparison would mean little");
    }

    /// Eight AVX2 lanes give each lane's scalar answer, bit for bit, exact and fused.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_lanes_agree_with_scalar_lanes() {
        if !(std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")) {
            eprintln!("no AVX2 with FMA here: skipped");
            return;
        }
        use std::arch::x86_64::*;
        #[target_feature(enable = "avx2,fma")]
        unsafe fn eight(lanes: &[[[f32; 3]; 5]], fused: bool) -> [Answer; 8] {
            let ld = |i: usize, ax: usize| {
                let x: [f32; 8] = std::array::from_fn(|k| lanes[k][i][ax]);
                _mm256_loadu_ps(x.as_ptr())
            };
            let v3 = |i: usize| [ld(i, 0), ld(i, 1), ld(i, 2)];
            let (o, d) = (v3(0), v3(1));
            let (mut ok, mut t, mut u, mut v) = (0u32, [0f32; 8], [0f32; 8], [0f32; 8]);
            if fused {
                let tri = prepared(&lanes[0]);
                let p = fused_numerators::<__m256>(&o, &d, &tri);
                let m =
                    fused_accepts(p, _mm256_setzero_ps(), _mm256_set1_ps(f32::INFINITY), _mm256_set1_ps(1.0));
                ok = __m256::bits(m);
                _mm256_storeu_ps(t.as_mut_ptr(), p.2);
                _mm256_storeu_ps(u.as_mut_ptr(), p.0);
                _mm256_storeu_ps(v.as_mut_ptr(), p.1);
            } else if let Some(c) = moller_trumbore::<__m256, PretestUv>(&o, &d, &v3(2), &v3(3), &v3(4), 0xff)
            {
                ok = __m256::bits(c.ok);
                _mm256_storeu_ps(t.as_mut_ptr(), c.t);
                _mm256_storeu_ps(u.as_mut_ptr(), c.u);
                _mm256_storeu_ps(v.as_mut_ptr(), c.v);
            }
            std::array::from_fn(|k| {
                (ok >> k & 1 != 0).then_some((t[k].to_bits(), u[k].to_bits(), v[k].to_bits()))
            })
        }
        let cases = cases(8000);
        let mut hits = 0;
        for chunk in cases.chunks_exact(8) {
            // SAFETY: AVX2 and FMA are present (checked above).
            let got = unsafe { eight(chunk, false) };
            for (k, c) in chunk.iter().enumerate() {
                let want = answer::<Scalar>(&c[0], &c[1], &c[2], &c[3], &c[4]);
                hits += want.is_some() as u32;
                assert_eq!(got[k], want, "lane {k}");
            }
            // The fused test: every lane against the first lane's triangle.
            // SAFETY: as above.
            let got = unsafe { eight(chunk, true) };
            let tri = prepared(&chunk[0]);
            for (k, c) in chunk.iter().enumerate() {
                // SAFETY: f32 lanes need no processor features.
                let (p, m) = unsafe {
                    let p = fused_numerators::<f32>(&c[0], &c[1], &tri);
                    (p, fused_accepts(p, 0.0, f32::INFINITY, 1.0))
                };
                assert_eq!(
                    got[k],
                    m.then_some((p.2.to_bits(), p.0.to_bits(), p.1.to_bits())),
                    "fused lane {k}"
                );
            }
        }
        assert!(hits > 150, "only {hits} hits: the comparison would mean little");
    }

    /// A triangle `[_, _, a, e1, e2]` prepared for the fused test.
    fn prepared(c: &[[f32; 3]; 5]) -> [f32; FUSED_WORDS] {
        let (a, e1, e2) = (c[2], c[3], c[4]);
        let n = [
            e1[1].mul_add(e2[2], -(e1[2] * e2[1])),
            e1[2].mul_add(e2[0], -(e1[0] * e2[2])),
            e1[0].mul_add(e2[1], -(e1[1] * e2[0])),
        ];
        [a[0], a[1], a[2], e1[0], e1[1], e1[2], -e2[0], -e2[1], -e2[2], n[0], n[1], n[2]]
    }
}
