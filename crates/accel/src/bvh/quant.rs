//! Quantised 8-wide nodes, for the instance BVH (a scene of tens of millions of instances
//! holds more of them than of anything else per instance) and, stored so, the mesh BVHs
//! (`MeshBvh::quant8`, `coray bvh --quantised`): 96 bytes where a [`WideNode`] takes 224. A node keeps a grid per axis, its origin the least coordinate of its children's boxes
//! and its step a power of two (`2^exp`: the least that spans them in 255 steps, and at least
//! four units in the last place of their largest magnitude, so that no two lines coincide), and
//! each child's box as grid lines: the greatest at or below the box's minimum and the least at
//! or above its maximum. A plane is `origin + q * 2^exp` in `f32` (the product exact unless it
//! overflows to infinity, which only bounds a box from above; the sum rounded once), so the
//! boxes grow outwards by under a step. The packets decode a node into the [`WideNode`] their
//! tests read ([`QNode8::decode`], or the AVX2 `qdecode_avx2!`); the single-ray walk decodes
//! the planes in registers inside its box test (`qbox8_avx2!`).
//!
//! Everything about a node follows from its children's exact boxes (for the instance BVH, the
//! union of the instance boxes below each), so an instance tree loaded from a file is checked
//! to be exactly the tree a build over the same boxes gives (`InstanceBvh::check`). A mesh
//! tree's are checked for their structure and fields ([`QuantBvh::validate`]), and, as a plain
//! mesh tree's `f32` boxes are, to hold the boxes of the triangles below them
//! (`MeshBvh::check_against`), not to be the build's exactly.

use super::store::{Plain, Store};
use super::wide::{validate_nodes, Children, Owned, TreeLeaf, WideBvh, WideNode, EMPTY};

/// Bytes of a [`QNode8`].
pub const QNODE_BYTES: usize = 96;

/// An 8-wide node with quantised child boxes. `q[2a][k]..q[2a + 1][k]` are child `k`'s grid
/// lines on axis `a`; an unused slot (`child[k] == EMPTY`) has zero lines and decodes to the
/// empty box. `pad` is zero.
#[repr(C, align(32))]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QNode8 {
    pub origin: [f32; 3],
    pub exp: [i8; 3],
    pub pad: u8,
    pub q: [[u8; 8]; 6],
    pub child: [u32; 8],
}

// SAFETY: `repr(C)` of `f32`, `i8`, `u8` and `u32` arrays, with no padding (96 bytes).
unsafe impl Plain for QNode8 {}
const _: () = assert!(size_of::<QNode8>() == QNODE_BYTES);

/// The exponents a grid may have: its step `2^exp` is a normal `f32` (from 121 up, lines far
/// enough along overflow to infinity, which still bounds any box from above).
pub const EXP_RANGE: std::ops::RangeInclusive<i32> = -126..=127;

/// The step `2^exp` (`exp` in [`EXP_RANGE`]).
#[inline(always)]
pub fn step(exp: i8) -> f32 {
    f32::from_bits(((exp as i32 + 127) as u32) << 23)
}

/// Grid line `q` of an axis: `origin + q * step`, as every decoder computes it.
#[inline(always)]
pub fn plane(origin: f32, step: f32, q: u8) -> f32 {
    origin + q as f32 * step
}

/// The least exponent whose grid from `lo` reaches `hi` in 255 steps and whose step is at least
/// four units in the last place of `lo` and `hi` (so that its lines, rounded, are all distinct).
fn axis_exp(lo: f32, hi: f32) -> i8 {
    let covers = |e: i32| plane(lo, step(e as i8), 255) >= hi;
    // 4 ulp(x) = 2^(biased exponent - 127 - 23 + 2) for a normal x; 2^-126 below.
    let ulp4 = |x: f32| ((x.to_bits() >> 23 & 0xff) as i32 - 148).max(*EXP_RANGE.start());
    let floor = ulp4(lo).max(ulp4(hi));
    if !(hi > lo) {
        return floor as i8;
    }
    // An estimate (a saturating cast: an infinite span gives the largest), then the least.
    let mut e = (((hi - lo) / 255.0).log2().floor() as i32).clamp(floor, *EXP_RANGE.end());
    while e > floor && covers(e - 1) {
        e -= 1;
    }
    while e < *EXP_RANGE.end() && !covers(e) {
        e += 1;
    }
    e as i8
}

/// The grid lines of `lo..hi` on an axis with `origin` at or below `lo` and 255 steps reaching
/// `hi`: the greatest line at or below `lo` and the least at or above `hi` (the lines are
/// distinct, [`axis_exp`], so a few steps from the estimates find them).
fn lines(origin: f32, step: f32, lo: f32, hi: f32) -> (u8, u8) {
    let at = |q: i32| plane(origin, step, q as u8);
    // Estimates (saturating casts), then the exact lines: a plane grows with `q`.
    let mut a = (((lo - origin) / step) as i32).clamp(0, 255);
    while a > 0 && at(a) > lo {
        a -= 1;
    }
    while a < 255 && at(a + 1) <= lo {
        a += 1;
    }
    let mut b = (((hi - origin) / step).ceil() as i32).clamp(a, 255);
    while b > a && at(b - 1) >= hi {
        b -= 1;
    }
    while b < 255 && at(b) < hi {
        b += 1;
    }
    (a as u8, b as u8)
}

impl QNode8 {
    /// The node whose children's exact boxes and references are `n`'s.
    pub fn quantise(n: &WideNode<8>) -> QNode8 {
        let used = |k: usize| n.child[k] != EMPTY;
        let mut q = QNode8 { origin: [0.0; 3], exp: [0; 3], pad: 0, q: [[0; 8]; 6], child: n.child };
        for a in 0..3 {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for k in (0..8).filter(|&k| used(k)) {
                (lo, hi) = (lo.min(n.b[2 * a][k]), hi.max(n.b[2 * a + 1][k]));
            }
            // A finite origin, and +0 for a zero (`min` may give either zero).
            let lo = if lo.is_finite() && lo != 0.0 { lo } else { 0.0 };
            q.origin[a] = lo;
            q.exp[a] = axis_exp(lo, hi);
            let s = step(q.exp[a]);
            for k in (0..8).filter(|&k| used(k)) {
                (q.q[2 * a][k], q.q[2 * a + 1][k]) = lines(lo, s, n.b[2 * a][k], n.b[2 * a + 1][k]);
            }
        }
        q
    }

    /// Slot `k`'s box as planes (min x, max x, min y, ...), as [`QNode8::decode`] gives them
    /// (an unused slot's box empty).
    #[inline(always)]
    pub fn slot(&self, k: usize) -> [f32; 6] {
        if self.child[k] == EMPTY {
            return std::array::from_fn(|r| if r % 2 == 0 { f32::INFINITY } else { f32::NEG_INFINITY });
        }
        std::array::from_fn(|r| plane(self.origin[r / 2], step(self.exp[r / 2]), self.q[r][k]))
    }

    /// The node's boxes as planes (unused slots empty), portably; the AVX2 decoder
    /// (`qdecode_avx2!`) gives the same bits.
    #[inline]
    pub fn decode(&self) -> WideNode<8> {
        let mut n = WideNode::<8> { b: [[0.0; 8]; 6], child: self.child };
        for k in 0..8 {
            for (row, p) in n.b.iter_mut().zip(self.slot(k)) {
                row[k] = p;
            }
        }
        n
    }
}

impl Children for QNode8 {
    #[inline(always)]
    fn child(&self, k: usize) -> u32 {
        self.child[k]
    }
}

/// Row `r` (min x, max x, min y, ...) of a quantised node's planes with AVX2, unused slots
/// not blanked: [`plane`] lane by lane. Expanded in place (inside a function compiled with
/// AVX2).
#[cfg(target_arch = "x86_64")]
macro_rules! qrow_avx2 {
    ($n:expr, $r:expr) => {{
        use std::arch::x86_64::*;
        let (n, r): (&$crate::bvh::quant::QNode8, usize) = ($n, $r);
        let q = _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(n.q[r].as_ptr() as *const __m128i)));
        let s = _mm256_set1_ps($crate::bvh::quant::step(n.exp[r / 2]));
        _mm256_add_ps(_mm256_set1_ps(n.origin[r / 2]), _mm256_mul_ps(q, s))
    }};
}
#[cfg(target_arch = "x86_64")]
pub(crate) use qrow_avx2;

/// The single-ray box test (`wide::box8_avx2!`) of a quantised node, its planes decoded in
/// registers as [`QNode8::decode`] decodes them (so the same mask, and the same entry
/// distances for the slots in use), unused slots left out of the mask. Expanded in place
/// (inside a function compiled with AVX2).
#[cfg(target_arch = "x86_64")]
macro_rules! qbox8_avx2 {
    ($br:expr, $n:expr, $tmax:expr, $tn:expr) => {{
        use std::arch::x86_64::*;
        let br: &$crate::bvh::wide::BoxRay = $br;
        let n: &$crate::bvh::quant::QNode8 = $n;
        let tn: &mut [f32; 8] = $tn;
        let mask =
            $crate::bvh::wide::slab8_avx2!(br, |r: usize| $crate::bvh::quant::qrow_avx2!(n, r), $tmax, tn);
        let child = _mm256_loadu_si256(n.child.as_ptr() as *const __m256i);
        let unused =
            _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(child, _mm256_set1_epi32(-1))));
        mask & !(unused as u32)
    }};
}
#[cfg(target_arch = "x86_64")]
pub(crate) use qbox8_avx2;

/// [`QNode8::decode`] with AVX2, expanded in place (inside a function compiled with AVX2).
#[cfg(target_arch = "x86_64")]
macro_rules! qdecode_avx2 {
    ($n:expr) => {{
        use std::arch::x86_64::*;
        let n: &$crate::bvh::quant::QNode8 = $n;
        let child = _mm256_loadu_si256(n.child.as_ptr() as *const __m256i);
        let empty = _mm256_castsi256_ps(_mm256_cmpeq_epi32(child, _mm256_set1_epi32(-1)));
        let mut out = $crate::bvh::wide::WideNode::<8> { b: [[0.0; 8]; 6], child: n.child };
        for r in 0..6 {
            let v = $crate::bvh::quant::qrow_avx2!(n, r);
            let blank = _mm256_set1_ps(if r % 2 == 0 { f32::INFINITY } else { f32::NEG_INFINITY });
            _mm256_store_ps(out.b[r].as_mut_ptr(), _mm256_blendv_ps(v, blank, empty));
        }
        out
    }};
}
#[cfg(target_arch = "x86_64")]
pub(crate) use qdecode_avx2;

/// A tree of quantised nodes: nodes (root first) and, through the leaf payloads, whatever the
/// leaves hold (the instance BVH's: runs of instances, [`super::instances::leaf_run`]).
#[derive(Clone, Debug, Default)]
pub struct QuantBvh {
    pub nodes: Store<QNode8>,
    /// The root when the whole tree is one leaf (`nodes` is then empty); `EMPTY` for no tree.
    pub root_leaf: u32,
}

impl QuantBvh {
    /// The wide tree's nodes quantised, in its order.
    pub fn quantise(tree: &WideBvh<8>) -> QuantBvh {
        use rayon::prelude::*;
        let nodes: Vec<QNode8> = tree.nodes.par_iter().with_min_len(1 << 12).map(QNode8::quantise).collect();
        QuantBvh { nodes: nodes.into(), root_leaf: tree.root_leaf }
    }

    /// The structure's invariants ([`WideBvh::validate`], on the decoded nodes), exponents in
    /// range, padding and unused slots zero. Returns the leaves in traversal order, each with
    /// the box (of the decoded boxes) its payload must lie in.
    pub fn validate(&self) -> Result<Vec<TreeLeaf>, String> {
        let mut leaves = Vec::new();
        self.validate_with(|l| leaves.push(l))?;
        Ok(leaves)
    }

    /// [`QuantBvh::validate`], handing each leaf to `leaf` instead of collecting them (an
    /// instance tree's eleven million would take 28 bytes each).
    pub(crate) fn validate_with(&self, leaf: impl FnMut(TreeLeaf)) -> Result<(), String> {
        for (i, n) in self.nodes.iter().enumerate() {
            if let Some(a) = (0..3).find(|&a| !EXP_RANGE.contains(&(n.exp[a] as i32))) {
                return Err(format!("quantised node {i} axis {a} has exponent {}", n.exp[a]));
            }
            if n.pad != 0 || !n.origin.iter().all(|o| o.is_finite()) {
                return Err(format!("quantised node {i} has a non-zero pad or a non-finite origin"));
            }
            if let Some(k) = (0..8).find(|&k| n.child[k] == EMPTY && (0..6).any(|r| n.q[r][k] != 0)) {
                return Err(format!("quantised node {i} slot {k} is unused but has a box"));
            }
        }
        // A maximum may decode to infinity (an overflowing line), which bounds it still.
        validate_nodes(self.nodes.len(), self.root_leaf, true, |i| Owned(self.nodes[i].decode()), leaf)
    }

    /// Bytes of the nodes (held, or mapped).
    pub fn bytes(&self) -> usize {
        std::mem::size_of_val(&self.nodes[..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(seed: &mut u64) -> f32 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32) / (1u64 << 24) as f32
    }

    /// Random nodes, some slots unused, at scales from tiny to huge: every decoded box holds its
    /// child's box, lies within a step of it, and the AVX2 decoder gives the portable bits.
    #[test]
    fn quantised_boxes_hold_their_children_within_a_step() {
        let mut seed = 5;
        for t in 0..3000 {
            let scale = [1e-30f32, 1e-3, 1.0, 1e3, 1e20, 1e37, f32::MAX][t % 7];
            // Far from the origin too (boxes a few ulps wide), and out to f32::MAX.
            let shift = [0.0f32, 1.0, -1e6, 3e5, 1e12][t / 7 % 5] * scale.min(1e25);
            let mut n = WideNode::<8>::BLANK;
            for k in 0..8 {
                if k > 1 && rng(&mut seed) < 0.3 {
                    continue;
                }
                n.child[k] = k as u32 * 3;
                for a in 0..3 {
                    let x = (shift + (rng(&mut seed) - 0.5) * scale).clamp(-f32::MAX, f32::MAX);
                    let w = if rng(&mut seed) < 0.2 { 0.0 } else { rng(&mut seed) * scale * 0.3 };
                    (n.b[2 * a][k], n.b[2 * a + 1][k]) = (x, (x + w).min(f32::MAX));
                }
            }
            let q = QNode8::quantise(&n);
            let d = q.decode();
            for k in 0..8 {
                if n.child[k] == EMPTY {
                    assert_eq!(d.child_bounds(k).min.x, f32::INFINITY);
                    continue;
                }
                for a in 0..3 {
                    let s = step(q.exp[a]);
                    let (lo, hi) = (d.b[2 * a][k], d.b[2 * a + 1][k]);
                    let (xl, xh) = (n.b[2 * a][k], n.b[2 * a + 1][k]);
                    assert!(lo <= xl && hi >= xh, "node {t} slot {k} axis {a}: {lo}..{hi} holds {xl}..{xh}");
                    assert!(xl - lo <= 2.0 * s && hi - xh <= 2.0 * s || hi.is_infinite(), "node {t}: loose");
                }
            }
            #[cfg(target_arch = "x86_64")]
            if crate::bvh::wide::avx2_level() {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2(q: &QNode8) -> WideNode<8> {
                    qdecode_avx2!(q)
                }
                // SAFETY: AVX2 runs here.
                let v = unsafe { avx2(&q) };
                let bits = |w: &WideNode<8>| w.b.map(|r| r.map(f32::to_bits));
                assert_eq!(bits(&v), bits(&d));
                assert_eq!(v.child, d.child);
            }
        }
    }

    /// Instance boxes out to the largest floats: the quantised tree (whose maxima may decode to
    /// infinity) validates and checks as the tree of these boxes, and one flat on an axis too.
    #[test]
    fn trees_of_huge_and_flat_boxes_check() {
        use coray_geom::{Aabb, Vec3};
        let mut seed = 9;
        for (spread, flat) in [(3e38f32, false), (1e30, false), (1.0, true), (1e-3, false)] {
            let boxes: Vec<Aabb> = (0..200)
                .map(|_| {
                    let c =
                        Vec3::new(rng(&mut seed) - 0.5, rng(&mut seed) - 0.5, rng(&mut seed) - 0.5) * spread;
                    let e =
                        Vec3::new(rng(&mut seed), rng(&mut seed), if flat { 0.0 } else { rng(&mut seed) })
                            * (spread * 0.01);
                    let min = Vec3::new(c.x, c.y, if flat { 2.0 } else { c.z });
                    Aabb::new(
                        min,
                        Vec3::new((min.x + e.x).min(f32::MAX), (min.y + e.y).min(f32::MAX), min.z + e.z),
                    )
                })
                .collect();
            let bvh = crate::bvh::InstanceBvh::build(&boxes);
            bvh.check(boxes.len(), |i| boxes[i]).unwrap_or_else(|e| panic!("spread {spread}: {e}"));
        }
        // Spanning nearly all the floats: lines beyond the largest overflow to infinity.
        let boxes = [
            Aabb::new(Vec3::splat(-3.0e38), Vec3::splat(-2.9e38)),
            Aabb::new(Vec3::splat(2.9e38), Vec3::splat(3.3e38)),
            Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0)),
        ];
        let bvh = crate::bvh::InstanceBvh::build(&boxes);
        let root = bvh.tree.nodes[0].decode();
        assert!((0..8).any(|k| root.child[k] != EMPTY && root.b[1][k] == f32::INFINITY));
        bvh.check(boxes.len(), |i| boxes[i]).unwrap();
    }
}
