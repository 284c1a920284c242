//! Seeded pseudo-random streams for tests: deterministic, dependency-free, fast.

use coray_geom::Vec3;

/// A seeded pseudo-random stream. Two generators, each kept exactly as the tests that use it
/// were written (their inputs, and so what they assert, follow from the seed):
///
/// - [`Rng::lcg`]: Knuth's MMIX linear congruential generator (multiplier 6364136223846793005,
///   increment 1442695040888963407); a float takes the state's top 24 bits.
/// - [`Rng::xorshift`]: Marsaglia's xorshift64 with shifts (13, 7, 17); [`Rng::next_u32`] takes
///   bits 16 to 47 of the state and a float is that word over 2^32.
///
/// Neither is fit for anything but tests.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
    kind: Kind,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Lcg,
    XorShift,
}

impl Rng {
    /// Knuth's MMIX linear congruential generator from `seed` (any value).
    pub fn lcg(seed: u64) -> Rng {
        Rng { state: seed, kind: Kind::Lcg }
    }

    /// Marsaglia's xorshift64 (13, 7, 17) from `seed`, which must not be 0 (the generator's
    /// fixed point).
    pub fn xorshift(seed: u64) -> Rng {
        assert!(seed != 0, "xorshift64 from 0 stays at 0");
        Rng { state: seed, kind: Kind::XorShift }
    }

    /// The next state, whole.
    pub fn next_u64(&mut self) -> u64 {
        match self.kind {
            Kind::Lcg => {
                self.state = self.state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            }
            Kind::XorShift => {
                self.state ^= self.state << 13;
                self.state ^= self.state >> 7;
                self.state ^= self.state << 17;
            }
        }
        self.state
    }

    /// 32 bits of the next state: the top ones of the LCG's (its low bits are weak), bits 16 to
    /// 47 of xorshift's.
    pub fn next_u32(&mut self) -> u32 {
        match self.kind {
            Kind::Lcg => (self.next_u64() >> 32) as u32,
            Kind::XorShift => (self.next_u64() >> 16) as u32,
        }
    }

    /// A float in [0, 1) from the LCG (24 bits); from xorshift, [`Rng::next_u32`] over 2^32,
    /// rounded to f32, which can round up to 1.0.
    pub fn f(&mut self) -> f32 {
        match self.kind {
            Kind::Lcg => ((self.next_u64() >> 40) as f32) / (1u64 << 24) as f32,
            Kind::XorShift => self.next_u32() as f32 / 4294967296.0,
        }
    }

    /// `a + (b - a) * f()`: a float between `a` and `b`.
    pub fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.f()
    }

    /// A point whose coordinates are three [`Rng::range`]s, x first.
    pub fn vec(&mut self, a: f32, b: f32) -> Vec3 {
        Vec3::new(self.range(a, b), self.range(a, b), self.range(a, b))
    }

    /// `n` separate triangles (a soup): each a centre drawn by `vec(lo, hi)`, then three corners
    /// `centre + vec(-spread, spread)`; positions and index triples, in drawing order.
    pub fn triangle_soup(&mut self, n: usize, lo: f32, hi: f32, spread: f32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let (mut positions, mut triangles) = (Vec::with_capacity(3 * n), Vec::with_capacity(n));
        for _ in 0..n {
            let c = self.vec(lo, hi);
            let k = positions.len() as u32;
            for _ in 0..3 {
                positions.push(c + self.vec(-spread, spread));
            }
            triangles.push([k, k + 1, k + 2]);
        }
        (positions, triangles)
    }

    /// The next state modulo `n` (at least 1): an index below `n`, nearly uniform for small `n`.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first outputs, written out: a change to either generator changes every test's input.
    #[test]
    fn streams_are_the_ones_the_tests_were_written_with() {
        let mut l = Rng::lcg(1);
        let s1 = 1u64.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        assert_eq!(l.next_u64(), s1);
        let s2 = s1.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        assert_eq!(l.f(), (s2 >> 40) as f32 / 16777216.0);
        let mut x = Rng::xorshift(1);
        // xorshift64 (13, 7, 17) from 1, by hand: 0x2001, then 0x2041, then 0x4082_2041.
        let mut s = 1u64;
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        assert_eq!(s, 0x4082_2041);
        assert_eq!(x.next_u64(), s);
        let mut y = Rng::xorshift(1);
        assert_eq!(y.next_u32(), (s >> 16) as u32);
    }

    #[test]
    fn floats_stay_in_range_and_below_stays_below() {
        for mut r in [Rng::lcg(3), Rng::xorshift(3)] {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for _ in 0..10000 {
                let v = r.range(-2.0, 3.0);
                assert!((-2.0..=3.0).contains(&v), "{v}");
                lo = lo.min(v);
                hi = hi.max(v);
                assert!(r.below(7) < 7);
                assert_eq!(r.below(0), 0);
            }
            // Spread over the interval, not stuck.
            assert!(lo < -1.9 && hi > 2.9, "{lo} {hi}");
        }
    }

    #[test]
    #[should_panic(expected = "stays at 0")]
    fn xorshift_refuses_seed_zero() {
        Rng::xorshift(0);
    }
}
