//! The reduced-precision arithmetic of the FPGA co-processor's narrow variant (`CORAY_NARROW`
//! in `rtl/`, `docs/fpga.md`, "Reduced precision"), as a software model that agrees with the RTL
//! bit for bit.
//!
//! The format has the sign and 8 exponent bits of `f32` and [`NARROW_FRAC`] fraction bits (an
//! 18-bit significand: one 18 x 18 DSP block per product on the ECP5). A narrow value is an
//! `f32` whose low `23 - NARROW_FRAC` fraction bits are zero, so it travels and compares as an
//! `f32`. Every operation returns the exact result rounded once: to nearest, ties to even, at
//! the narrow width; a result whose magnitude after rounding is below `2^-126` becomes a zero of
//! its sign (no subnormals), one at `2^128` or above an infinity; a NaN is `0x7FC00000`.
//! Operands with a zero exponent field count as zeros.
//!
//! Sums, products and reciprocals are formed in `f64` and rounded from there. That is exact for
//! products (two 18-bit significands) and for sums whose operands lie within 34 binades of each
//! other; a sum whose smaller operand lies further below cannot reach a rounding boundary of
//! the narrow format, nor can a reciprocal (its `f64` value is within `2^-53`, and the exact
//! one is more than `2^-39` away from a narrow midpoint). `rtl/tb/narrow.h` is the same model
//! in C++, which the RTL's unit testbenches check the hardware against.

use crate::mt::{bool_mask, moller_trumbore_in, sub3, Cmp, NoExit, SimdF32};
use crate::{Ray, TriHit, Vec3};

/// Fraction bits of the narrow format (the RTL's default `CORAY_FRAC`).
pub const NARROW_FRAC: u32 = 17;

/// `x` rounded to the narrow format with `frac` fraction bits (`8 <= frac <= 22`).
pub fn round(x: f64, frac: u32) -> f32 {
    debug_assert!((8..=22).contains(&frac));
    if x.is_nan() {
        return f32::from_bits(0x7fc0_0000);
    }
    let sign = if x.is_sign_negative() { 0x8000_0000u32 } else { 0 };
    if x.is_infinite() {
        return f32::from_bits(sign | 0x7f80_0000);
    }
    if x == 0.0 {
        return f32::from_bits(sign);
    }
    let b = x.to_bits();
    let mut e = ((b >> 52) & 0x7ff) as i32 - 1023;
    if e == -1023 {
        // An f64 subnormal: far below the narrow range.
        return f32::from_bits(sign);
    }
    let m = (b & ((1u64 << 52) - 1)) | (1u64 << 52);
    let drop = 52 - frac;
    let mut keep = m >> drop;
    let rest = m & ((1u64 << drop) - 1);
    let half = 1u64 << (drop - 1);
    if rest > half || (rest == half && keep & 1 == 1) {
        keep += 1;
    }
    if keep >> (frac + 1) != 0 {
        keep >>= 1;
        e += 1;
    }
    if e > 127 {
        return f32::from_bits(sign | 0x7f80_0000);
    }
    if e < -126 {
        return f32::from_bits(sign);
    }
    let fraction = ((keep & ((1u64 << frac) - 1)) as u32) << (23 - frac);
    f32::from_bits(sign | (((e + 127) as u32) << 23) | fraction)
}

/// An operand as the narrow units read it: a zero exponent field is a zero.
#[inline]
fn operand(a: f32) -> f64 {
    if a.to_bits() & 0x7f80_0000 == 0 {
        if a.is_sign_negative() {
            -0.0
        } else {
            0.0
        }
    } else {
        a as f64
    }
}

/// An `f32` rounded to the narrow format (the co-processor's inputs; subnormals are zeros).
#[inline]
pub fn from_f32(a: f32) -> f32 {
    round(operand(a), NARROW_FRAC)
}

/// `a + b` in the narrow format.
#[inline]
pub fn add(a: f32, b: f32) -> f32 {
    round(operand(a) + operand(b), NARROW_FRAC)
}

/// `a * b` in the narrow format.
#[inline]
pub fn mul(a: f32, b: f32) -> f32 {
    round(operand(a) * operand(b), NARROW_FRAC)
}

/// `1 / a` in the narrow format.
#[inline]
pub fn rcp(a: f32) -> f32 {
    round(1.0 / operand(a), NARROW_FRAC)
}

/// One lane of the narrow format, for [`crate::mt::moller_trumbore`]: every sum, product and
/// reciprocal rounded as the RTL rounds it ([`add`], [`mul`], [`rcp`]; a difference is the sum
/// with the negated operand, as the RTL's subtractor), and comparisons with subnormal operands
/// taken as zeros (the RTL's flush-to-zero compare). [`SimdF32::splat`] does not round: the
/// edge bounds `-EDGE_EPS` and `1 + EDGE_EPS` and the ray's interval compare as `f32` values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Narrow(pub f32);

impl SimdF32 for Narrow {
    bool_mask!();
    #[inline(always)]
    unsafe fn splat(x: f32) -> Narrow {
        Narrow(x)
    }
    #[inline(always)]
    unsafe fn add(self, o: Narrow) -> Narrow {
        Narrow(add(self.0, o.0))
    }
    #[inline(always)]
    unsafe fn sub(self, o: Narrow) -> Narrow {
        Narrow(add(self.0, -o.0))
    }
    #[inline(always)]
    unsafe fn mul(self, o: Narrow) -> Narrow {
        Narrow(mul(self.0, o.0))
    }
    #[inline(always)]
    unsafe fn recip(self) -> Narrow {
        Narrow(rcp(self.0))
    }
    #[inline(always)]
    unsafe fn abs(self) -> Narrow {
        Narrow(self.0.abs())
    }
    #[inline(always)]
    unsafe fn flip_sign(self, by: Narrow) -> Narrow {
        Narrow(self.0.flip_sign(by.0))
    }
    /// As `f32`, with each operand as the narrow units read it (subnormals are zeros).
    #[inline(always)]
    unsafe fn cmp(self, o: Narrow, p: Cmp) -> bool {
        // (`f64` to `f32` is exact here: the operand came from an `f32`, or is a zero.)
        let flushed = |a: f32| operand(a) as f32;
        flushed(self.0).cmp(flushed(o.0), p)
    }
}

/// Moller-Trumbore in the narrow format, operation for operation as the RTL's pipeline
/// (`rtl/coray_mt.v`) computes it: the ray's origin and direction and the corners rounded to the
/// format, the edges subtracted in it, then [`crate::mt::moller_trumbore`] in [`Narrow`] lanes
/// (the steps of [`crate::intersect_triangle`] in the same order, every result rounded, all of
/// them computed before the tests decide, as in the pipeline); the interval `[tmin, tmax]`
/// stays `f32`. The returned `t`, `u`, `v` are narrow values.
pub fn intersect_triangle_narrow(ray: &Ray, a: Vec3, b: Vec3, c: Vec3) -> Option<TriHit> {
    let narrow3 = |v: Vec3| [Narrow(from_f32(v.x)), Narrow(from_f32(v.y)), Narrow(from_f32(v.z))];
    let (o, d) = (narrow3(ray.origin), narrow3(ray.dir));
    let (v0, v1, v2) = (narrow3(a), narrow3(b), narrow3(c));
    let (tmin, tmax) = (Narrow(ray.tmin), Narrow(ray.tmax));
    // SAFETY: narrow lanes are scalar code, which needs no processor features.
    let c = unsafe {
        let (e1, e2) = (sub3(&v1, &v0), sub3(&v2, &v0));
        moller_trumbore_in::<Narrow, NoExit>(&o, &d, &v0, &e1, &e2, tmin, tmax, 1)?
    };
    c.ok.then_some(TriHit { t: c.t.0, u: c.u.0, v: c.v.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(x: f32) -> u32 {
        x.to_bits()
    }

    #[test]
    fn rounding_to_the_narrow_width() {
        let ulp = 2f64.powi(-(NARROW_FRAC as i32));
        // Ties go to even; just above a tie goes up.
        assert_eq!(round(1.0 + ulp / 2.0, NARROW_FRAC), 1.0);
        assert_eq!(round(1.0 + 1.5 * ulp, NARROW_FRAC) as f64, 1.0 + 2.0 * ulp);
        assert_eq!(round(1.0 + ulp / 2.0 + 1e-12, NARROW_FRAC) as f64, 1.0 + ulp);
        // Low bits are zero; the largest values round to infinity; tiny ones flush with sign.
        assert_eq!(bits(from_f32(f32::from_bits(0x3f80_003f))) & 0x3f, 0);
        assert_eq!(from_f32(f32::MAX), f32::INFINITY);
        assert_eq!(bits(mul(-1e-30, 1e-10)), 0x8000_0000);
        assert_eq!(from_f32(1e-40), 0.0);
        // Tininess after rounding: just below the smallest normal, rounding up to it.
        let below = (1.0 - ulp / 4.0) * 2f64.powi(-126);
        assert_eq!(round(below, NARROW_FRAC), f32::MIN_POSITIVE);
        assert!(rcp(0.0).is_infinite() && rcp(f32::INFINITY) == 0.0);
        assert!(add(f32::INFINITY, f32::NEG_INFINITY).is_nan());
        // Exact cancellation is +0.
        assert_eq!(bits(add(1.5, -1.5)), 0);
    }

    #[test]
    fn narrow_hits_agree_with_f32_to_the_format_precision() {
        // The same triangle and rays: the narrow test finds the same hits away from the edges,
        // with t within a few narrow ulps of the f32 one.
        let (a, b, c) = (Vec3::new(-1.0, -1.0, 0.3), Vec3::new(1.0, -1.0, 0.2), Vec3::new(0.0, 1.0, 0.1));
        let mut n = 0;
        for i in 0..50 {
            for j in 0..50 {
                let x = -0.9 + 1.8 * i as f32 / 49.0;
                let y = -0.9 + 1.8 * j as f32 / 49.0;
                let ray = Ray::new(Vec3::new(x * 0.3, y * 0.3, 5.0), Vec3::new(x * 0.7, y * 0.7, -5.0));
                let exact = crate::intersect_triangle(&ray, a, b, c);
                let nar = intersect_triangle_narrow(&ray, a, b, c);
                match (exact, nar) {
                    (Some(e), Some(h)) => {
                        n += 1;
                        assert!((e.t - h.t).abs() <= 4e-5 * e.t, "t {} vs {}", e.t, h.t);
                        assert_eq!(bits(h.t) & 0x3f, 0);
                    }
                    (None, None) => {}
                    (e, h) => {
                        // Only within the format's precision of an edge.
                        let h = e.or(h).unwrap();
                        let edge = h.u.min(h.v).min(1.0 - h.u - h.v).abs();
                        assert!(edge < 1e-4, "hit differs away from an edge: {e:?} vs {h:?}");
                    }
                }
            }
        }
        assert!(n > 500);
    }
}
