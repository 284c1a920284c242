//! Wide BVH layouts: the canonical binary tree collapsed into 4- or 8-wide nodes whose child
//! boxes are stored as structures of arrays, so one ray tests all of a node's boxes with one
//! SIMD instruction per slab (SSE for 4-wide, AVX2 for 8-wide, chosen at run time, with a
//! portable fallback that computes the same answer).

use super::build::{Bvh, MAX_DEPTH};
use super::store::{Plain, Store};
use coray_geom::mt::SimdF32;
use coray_geom::{Aabb, Ray, Vec3, EDGE_EPS};

/// The AVX2 8-wide box test of [`BoxRay::test8_avx2`], expanded in place; it must be used
/// inside a function compiled with AVX2.
#[cfg(target_arch = "x86_64")]
macro_rules! box8_avx2 {
    ($br:expr, $n:expr, $tmax:expr, $tn:expr) => {{
        let br: &$crate::bvh::wide::BoxRay = $br;
        let n: &$crate::bvh::wide::WideNode<8> = $n;
        $crate::bvh::wide::slab8_avx2!(
            br,
            |plane: usize| std::arch::x86_64::_mm256_load_ps(n.b[plane].as_ptr()),
            $tmax,
            $tn
        )
    }};
}
#[cfg(target_arch = "x86_64")]
pub(crate) use box8_avx2;

/// The slab test of [`BoxRay::test8_avx2`] for eight boxes whose planes `row(plane)` gives (a
/// row of `WideNode::b`, or one decoded from a quantised node): the mask of the boxes entered
/// and their entry distances in `tn`. Expanded in place (inside a function compiled with AVX2).
#[cfg(target_arch = "x86_64")]
macro_rules! slab8_avx2 {
    ($br:expr, $row:expr, $tmax:expr, $tn:expr) => {{
        use std::arch::x86_64::*;
        let br: &$crate::bvh::wide::BoxRay = $br;
        let row = $row;
        let tn: &mut [f32; 8] = $tn;
        let t = |a: usize, plane: usize| {
            _mm256_mul_ps(_mm256_sub_ps(row(plane), _mm256_set1_ps(br.o[a])), _mm256_set1_ps(br.inv[a]))
        };
        let tnear = _mm256_max_ps(
            _mm256_max_ps(t(0, br.near[0]), t(1, br.near[1])),
            _mm256_max_ps(t(2, br.near[2]), _mm256_set1_ps(br.tmin)),
        );
        let tfar = _mm256_mul_ps(
            _mm256_min_ps(_mm256_min_ps(t(0, br.far[0]), t(1, br.far[1])), t(2, br.far[2])),
            _mm256_set1_ps($crate::bvh::wide::FAR_SCALE),
        );
        let tfar = _mm256_min_ps(tfar, _mm256_set1_ps($tmax));
        _mm256_storeu_ps(tn.as_mut_ptr(), tnear);
        _mm256_movemask_ps(_mm256_cmp_ps(tnear, tfar, _CMP_LE_OQ)) as u32
    }};
}
#[cfg(target_arch = "x86_64")]
pub(crate) use slab8_avx2;

/// Whether the AVX2 traversal paths run here: AVX2 with the bit-manipulation instructions every
/// AVX2 processor has (BMI1, BMI2, POPCNT, LZCNT), which those paths are compiled with.
/// Asked once (every packet asks several times).
pub fn avx2_level() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static LEVEL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *LEVEL.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("bmi1")
                && std::arch::is_x86_feature_detected!("bmi2")
                && std::arch::is_x86_feature_detected!("popcnt")
                && std::arch::is_x86_feature_detected!("lzcnt")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// A child reference with this bit set is a leaf; its other bits are the layout's leaf payload.
pub const LEAF_BIT: u32 = 1 << 31;
/// An unused child slot.
pub const EMPTY: u32 = u32::MAX;

/// A `W`-wide node: child `k`'s box is `b[2a][k]..b[2a + 1][k]` on axis `a`. Unused slots have
/// the empty box `(+inf, -inf)`, which no ray enters.
#[repr(C, align(32))]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WideNode<const W: usize> {
    pub b: [[f32; W]; 6],
    pub child: [u32; W],
}

impl<const W: usize> WideNode<W> {
    /// A node with every slot unused.
    pub const BLANK: WideNode<W> = WideNode {
        b: [
            [f32::INFINITY; W],
            [f32::NEG_INFINITY; W],
            [f32::INFINITY; W],
            [f32::NEG_INFINITY; W],
            [f32::INFINITY; W],
            [f32::NEG_INFINITY; W],
        ],
        child: [EMPTY; W],
    };

    /// Child `k`'s box as planes (min x, max x, min y, ...).
    #[inline(always)]
    pub fn slot(&self, k: usize) -> [f32; 6] {
        std::array::from_fn(|r| self.b[r][k])
    }

    pub fn child_bounds(&self, k: usize) -> Aabb {
        Aabb::new(
            Vec3::new(self.b[0][k], self.b[2][k], self.b[4][k]),
            Vec3::new(self.b[1][k], self.b[3][k], self.b[5][k]),
        )
    }
}

// SAFETY: `repr(C)` of `f32` and `u32` arrays.
unsafe impl<const W: usize> Plain for WideNode<W> {}

/// What a walk reads of a node besides its boxes ([`walk_nodes`]): its children's references.
pub trait Children {
    /// Slot `k`'s reference ([`LEAF_BIT`] for a leaf, [`EMPTY`] for an unused slot).
    fn child(&self, k: usize) -> u32;
}

impl<const W: usize> Children for WideNode<W> {
    #[inline(always)]
    fn child(&self, k: usize) -> u32 {
        self.child[k]
    }
}

/// A wide BVH: nodes (root first) and, through the leaf payloads, whatever the leaves hold.
#[derive(Clone, Debug)]
pub struct WideBvh<const W: usize> {
    pub nodes: Store<WideNode<W>>,
    /// The root when the whole tree is one leaf (`nodes` is then empty); `EMPTY` for no tree.
    pub root_leaf: u32,
}

impl<const W: usize> Default for WideBvh<W> {
    /// The empty tree.
    fn default() -> WideBvh<W> {
        WideBvh { nodes: Store::default(), root_leaf: EMPTY }
    }
}

/// No wide traversal needs more stack entries than this: a node pushes at most `W - 1 = 7` of
/// its children (no walk is over a tree wider than eight: [`walk_nodes`] checks at compile time) and a path from the root
/// has at most `MAX_DEPTH + 1` nodes (`validate_nodes`; a built tree is no deeper than its
/// binary one). Sized for eight where it once was for sixteen, the packets' two stacks take
/// 14 KB of a walk's frame instead of 29 (the stack probe of each packet's call, and L1 lines,
/// three dragons' camera rays that miss everything).
pub const STACK: usize = (MAX_DEPTH + 1) * 7 + 1;

impl<const W: usize> WideBvh<W> {
    /// Collapses the binary tree: each wide node takes its binary node's two children and keeps
    /// opening an interior child until it has `W` children or only leaves: the largest (surface
    /// area) of those whose leaves all fit in the slots left, else the largest. `leaf(first, count)` gives the payload of a binary leaf (without
    /// [`LEAF_BIT`], which this adds; it must fit in 31 bits).
    pub fn collapse(bin: &Bvh, mut leaf: impl FnMut(u32, u32) -> u32) -> WideBvh<W> {
        assert!((2..=16).contains(&W));
        let mut out = WideBvh { nodes: Store::default(), root_leaf: EMPTY };
        let mut nodes: Vec<WideNode<W>> = Vec::new();
        let Some(root) = bin.nodes.first() else { return out };
        if root.is_leaf() {
            out.root_leaf = LEAF_BIT | leaf(root.first, root.count);
            return out;
        }
        nodes.push(WideNode::BLANK);
        // Leaves under each binary node (children come after their parents).
        let mut under = vec![1u32; bin.nodes.len()];
        for i in (0..bin.nodes.len()).rev() {
            let n = &bin.nodes[i];
            if !n.is_leaf() {
                under[i] = under[n.first as usize] + under[n.first as usize + 1];
            }
        }
        let area = |k: usize| bin.nodes[k].bounds().surface_area();
        let mut work = vec![(0usize, 0usize)];
        while let Some((bi, wi)) = work.pop() {
            let n = &bin.nodes[bi];
            let mut kids: Vec<usize> = vec![n.first as usize, n.first as usize + 1];
            while kids.len() < W {
                // A child whose leaves all fit in the slots left opens first (the largest such):
                // left closed, it would become a node of its own with few children (the
                // instance tree of `coray gen island` had 3.4 instances per node, 71 bytes per
                // instance; 4.5 and 50 this way). Otherwise the largest child opens.
                let room = (W - kids.len() + 1) as u32;
                let largest = |fits: bool| {
                    kids.iter()
                        .enumerate()
                        .filter(|&(_, &k)| !bin.nodes[k].is_leaf() && (!fits || under[k] <= room))
                        .max_by(|a, b| area(*a.1).total_cmp(&area(*b.1)))
                        .map(|(i, _)| i)
                };
                let open = largest(true).or_else(|| largest(false));
                let Some(i) = open else { break };
                let k = kids.swap_remove(i);
                kids.push(bin.nodes[k].first as usize);
                kids.push(bin.nodes[k].first as usize + 1);
            }
            let mut node = WideNode::<W>::BLANK;
            for (slot, &k) in kids.iter().enumerate() {
                let c = &bin.nodes[k];
                for a in 0..3 {
                    node.b[2 * a][slot] = c.min[a];
                    node.b[2 * a + 1][slot] = c.max[a];
                }
                node.child[slot] = if c.is_leaf() {
                    let p = leaf(c.first, c.count);
                    assert!(p & LEAF_BIT == 0, "leaf payload {p:#x} does not fit in 31 bits");
                    LEAF_BIT | p
                } else {
                    let ci = nodes.len();
                    nodes.push(WideNode::BLANK);
                    work.push((k, ci));
                    ci as u32
                };
            }
            nodes[wi] = node;
        }
        nodes.shrink_to_fit();
        out.nodes = nodes.into();
        out
    }

    /// Checks the wide tree's structure: children after parents, references in range, no node
    /// reached twice or not at all, unused slots empty, boxes finite, depth bounded. Returns the
    /// leaves in traversal order, each with the box its payload must lie in ([`TreeLeaf`]).
    pub fn validate(&self) -> Result<Vec<TreeLeaf>, String> {
        let mut leaves = Vec::new();
        validate_nodes(self.nodes.len(), self.root_leaf, false, |i| &self.nodes[i], |l| leaves.push(l))?;
        Ok(leaves)
    }
}

/// A leaf of a validated tree: its payload, and the intersection of the boxes of the slots on
/// its path from the root (everything for a tree that is one leaf). A ray meets the leaf only
/// inside every one of them, so what the leaf holds must lie within this box for no hit to be
/// lost (a stored tree whose box was shrunk, checksums made good again, would lose them).
#[derive(Clone, Copy, Debug)]
pub struct TreeLeaf {
    pub leaf: u32,
    pub bounds: Aabb,
}

/// [`WideBvh::validate`] of a tree of `len` nodes, `node(i)` each (a reference, or a node
/// decoded from another layout), its root `root_leaf` where it has none; with `infinite_max`,
/// a box's maximum may be `+inf` (a quantised node's overflowing line). Calls `leaf` for each
/// leaf in traversal order (a caller keeps what it needs: an instance tree's eleven million
/// leaves with their boxes would take 28 bytes each).
pub(crate) fn validate_nodes<const W: usize, N: std::ops::Deref<Target = WideNode<W>>>(
    len: usize,
    root_leaf: u32,
    infinite_max: bool,
    node: impl Fn(usize) -> N,
    mut leaf: impl FnMut(TreeLeaf),
) -> Result<(), String> {
    let everything = Aabb::new(Vec3::splat(f32::NEG_INFINITY), Vec3::splat(f32::INFINITY));
    if len == 0 {
        if root_leaf != EMPTY && root_leaf & LEAF_BIT == 0 {
            return Err(format!("the tree has no nodes but its root {root_leaf:#x} is not a leaf"));
        }
        if root_leaf != EMPTY {
            leaf(TreeLeaf { leaf: root_leaf & !LEAF_BIT, bounds: everything });
        }
        return Ok(());
    }
    let mut reached = vec![false; len];
    reached[0] = true;
    let mut stack = vec![(0usize, 0usize, everything)];
    while let Some((i, d, within)) = stack.pop() {
        if d > MAX_DEPTH {
            return Err(format!("wide node {i} lies deeper than {MAX_DEPTH}"));
        }
        let n = node(i);
        let mut used = 0;
        for k in 0..W {
            let c = n.child[k];
            if c == EMPTY {
                // All six rows empty, as the builder leaves them: a NaN in one row of an
                // unused slot (a stored instance BVH of `f32` boxes with one flipped bit) lost
                // hits. (A quantised node's unused slots decode empty whatever their bytes;
                // `QuantBvh::validate` checks those are zero.)
                if (0..6).any(|r| n.b[r][k].to_bits() != WideNode::<W>::BLANK.b[r][k].to_bits()) {
                    return Err(format!("wide node {i} slot {k} is unused but has a box"));
                }
                continue;
            }
            used += 1;
            let cb = n.child_bounds(k);
            let max_ok = |x: f32| x.is_finite() || (infinite_max && x == f32::INFINITY);
            if !(cb.min.is_finite() && (0..3).all(|a| max_ok(cb.max[a]))) {
                return Err(format!("wide node {i} slot {k} has a non-finite box"));
            }
            let bounds = Aabb::new(within.min.max(cb.min), within.max.min(cb.max));
            if c & LEAF_BIT != 0 {
                leaf(TreeLeaf { leaf: c & !LEAF_BIT, bounds });
            } else {
                let c = c as usize;
                if c <= i || c >= len || std::mem::replace(&mut reached[c], true) {
                    return Err(format!("wide node {i} slot {k} refers to node {c}: out of order or twice"));
                }
                stack.push((c, d + 1, bounds));
            }
        }
        if used < 2 {
            return Err(format!("wide node {i} has {used} children"));
        }
    }
    if let Some(k) = reached.iter().position(|r| !r) {
        return Err(format!("wide node {k} is not reached from the root"));
    }
    Ok(())
}

/// A ray prepared for box tests: reciprocal directions (zero components replaced by a tiny
/// value of the same sign, so no slab computation gives NaN) and, per axis, which of a child's
/// two planes the ray meets first.
#[derive(Clone, Copy, Debug)]
pub struct BoxRay {
    pub o: [f32; 3],
    pub inv: [f32; 3],
    /// Per axis: index into `WideNode::b` of the near plane, then of the far plane.
    pub near: [usize; 3],
    pub far: [usize; 3],
    pub tmin: f32,
}

/// Exit distances are scaled up by this before the comparison: the slab distances carry three
/// roundings (a subtraction, a reciprocal and a product), so a ray that touches a box in exact
/// arithmetic is never culled after rounding (PBRT's `1 + 2 gamma(3)`, with room to spare).
pub const FAR_SCALE: f32 = 1.0 + 1e-6;

/// How far beyond the closest hit so far a box may begin and still be entered. A hit's `t`
/// from Moller-Trumbore carries a relative error of several ulps (more for grazing rays), so a
/// neighbouring triangle that hits at the same computed `t` (a shared edge) can have a box
/// whose computed entry lies just beyond it; culling at `t` exactly would lose that triangle,
/// and with it the tie-break that makes the closest hit a total order. Found on a scaled
/// instance seen from far away, where `t` is large and each ulp spans far more than any
/// spatial padding of the boxes.
#[inline(always)]
pub fn cull_limit(tmax: f32) -> f32 {
    tmax + tmax.abs() * 1e-5
}

impl BoxRay {
    pub fn new(r: &Ray) -> BoxRay {
        let mut inv = [0.0; 3];
        let mut near = [0; 3];
        let mut far = [0; 3];
        for a in 0..3 {
            let d = r.dir[a];
            let d = if d.abs() < 1e-30 { 1e-30f32.copysign(d) } else { d };
            inv[a] = 1.0 / d;
            let neg = (inv[a] < 0.0) as usize;
            near[a] = 2 * a + neg;
            far[a] = 2 * a + 1 - neg;
        }
        BoxRay { o: r.origin.to_array(), inv, near, far, tmin: r.tmin }
    }

    /// The children of `n` the ray enters within `[tmin, tmax]`: a bit mask and the entry
    /// distances. Portable; [`BoxRay::test8_avx2`] and [`BoxRay::test4_sse`] give the same
    /// answer.
    #[inline(always)]
    pub fn test<const W: usize>(&self, n: &WideNode<W>, tmax: f32, tn: &mut [f32; W]) -> u32 {
        let mut mask = 0;
        #[allow(clippy::needless_range_loop)]
        for k in 0..W {
            let t = |a: usize, plane: usize| (n.b[plane][k] - self.o[a]) * self.inv[a];
            let tnear = t(0, self.near[0]).max(t(1, self.near[1])).max(t(2, self.near[2]).max(self.tmin));
            let tfar = t(0, self.far[0]).min(t(1, self.far[1])).min(t(2, self.far[2])) * FAR_SCALE;
            tn[k] = tnear;
            mask |= ((tnear <= tfar.min(tmax)) as u32) << k;
        }
        mask
    }

    /// [`BoxRay::test`] for 8-wide nodes with AVX2 (the body is the `box8_avx2!` macro, which AVX2
    /// traversal loops expand in place: a `target_feature` function is not inlined reliably).
    ///
    /// # Safety
    /// The processor must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
    pub unsafe fn test8_avx2(&self, n: &WideNode<8>, tmax: f32, tn: &mut [f32; 8]) -> u32 {
        box8_avx2!(self, n, tmax, tn)
    }

    /// [`BoxRay::test`] for 4-wide nodes with SSE (every x86-64 has it).
    #[cfg(target_arch = "x86_64")]
    #[inline]
    pub fn test4_sse(&self, n: &WideNode<4>, tmax: f32, tn: &mut [f32; 4]) -> u32 {
        use std::arch::x86_64::*;
        // SAFETY: SSE is part of x86-64; the node is 32-byte aligned, so every row is 16-byte
        // aligned.
        unsafe {
            let t = |a: usize, plane: usize| {
                let b = _mm_load_ps(n.b[plane].as_ptr());
                _mm_mul_ps(_mm_sub_ps(b, _mm_set1_ps(self.o[a])), _mm_set1_ps(self.inv[a]))
            };
            let tnear = _mm_max_ps(
                _mm_max_ps(t(0, self.near[0]), t(1, self.near[1])),
                _mm_max_ps(t(2, self.near[2]), _mm_set1_ps(self.tmin)),
            );
            let tfar = _mm_mul_ps(
                _mm_min_ps(_mm_min_ps(t(0, self.far[0]), t(1, self.far[1])), t(2, self.far[2])),
                _mm_set1_ps(FAR_SCALE),
            );
            let tfar = _mm_min_ps(tfar, _mm_set1_ps(tmax));
            _mm_storeu_ps(tn.as_mut_ptr(), tnear);
            _mm_movemask_ps(_mm_cmple_ps(tnear, tfar)) as u32
        }
    }
}

/// A traversal stack, never deeper than [`STACK`], of (child reference, entry distance) or,
/// for packets, of what else a child carries (`(u32, u32)`: its reference and the rays that
/// entered it); uninitialised until pushed (a zeroed 10 KB array per ray cost more than the
/// traversal).
pub struct Stack<T: Copy = (u32, f32)> {
    items: [std::mem::MaybeUninit<T>; STACK],
    len: usize,
}

impl<T: Copy> Stack<T> {
    #[inline(always)]
    pub fn new() -> Stack<T> {
        Stack { items: [const { std::mem::MaybeUninit::uninit() }; STACK], len: 0 }
    }

    #[inline(always)]
    pub fn push(&mut self, item: T) {
        // Bounded by construction ([`STACK`]): at most 7 pushes per level (trees at most eight
        // wide) and MAX_DEPTH + 1 levels.
        self.items[self.len] = std::mem::MaybeUninit::new(item);
        self.len += 1;
    }

    #[inline(always)]
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        self.len -= 1;
        // SAFETY: items below `len` were written by `push`.
        Some(unsafe { self.items[self.len].assume_init() })
    }
}

impl<T: Copy> Default for Stack<T> {
    fn default() -> Stack<T> {
        Stack::new()
    }
}

/// The walk of a wide BVH for one ray, written once for the mesh tree (`mesh.rs`) and the
/// instance tree (`instances.rs`), and inlined into each caller so that each
/// `#[target_feature]` caller gets its own copy of the loop with its own box test.
///
/// From the root: `boxes(node, cull, &mut dist)` gives the children of `node` the ray enters
/// before `cull`, as a bit mask, and their entry distances; the walk goes to the nearest and
/// stacks the others (with `any`, in slot order: an any-hit query takes whichever it meets).
/// `leaf(payload, entry, &mut cull)` meets a leaf (its payload without `LEAF_BIT`) whose box
/// the ray enters at `entry` (`-inf` for a tree that is one leaf; see [`counts`]), may lower
/// `cull` (a closer hit), and returns `true` to end the walk. A popped node beyond `cull` is
/// skipped. `prefetch_leaf(payload)` may ask for a leaf's data ahead of its visit (a hint).
#[inline(always)]
pub fn walk<const W: usize>(
    tree: &WideBvh<W>,
    any: bool,
    cull: f32,
    boxes: impl FnMut(&WideNode<W>, f32, &mut [f32; W]) -> u32,
    leaf: impl FnMut(u32, f32, &mut f32) -> bool,
    prefetch_leaf: impl Fn(u32),
) {
    let nodes: &[WideNode<W>] = &tree.nodes;
    let prefetch_node = |c: u32| {
        if let Some(n) = nodes.get(c as usize) {
            prefetch_bytes(n as *const WideNode<W> as *const u8, size_of::<WideNode<W>>());
        }
    };
    walk_nodes(
        nodes.len(),
        tree.root_leaf,
        |i| &nodes[i as usize],
        prefetch_node,
        any,
        cull,
        boxes,
        leaf,
        prefetch_leaf,
    )
}

/// [`walk`] of a tree of `len` nodes that `node(i)` gives (a reference, or a node decoded from
/// another layout: the instance BVH's [`super::quant::QNode8`]), its root `root_leaf` where it
/// has none; `prefetch_node(i)` may ask for node `i` ahead of its visit.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn walk_nodes<const W: usize, T: Children, N: std::ops::Deref<Target = T>>(
    len: usize,
    root_leaf: u32,
    node: impl Fn(u32) -> N,
    prefetch_node: impl Fn(u32),
    any: bool,
    mut cull: f32,
    mut boxes: impl FnMut(&T, f32, &mut [f32; W]) -> u32,
    mut leaf: impl FnMut(u32, f32, &mut f32) -> bool,
    prefetch_leaf: impl Fn(u32),
) {
    const { assert!(W <= 8, "STACK is sized for trees at most eight wide") };
    let mut stack = Stack::new();
    let (mut cur, mut entry) = if len == 0 { (root_leaf, f32::NEG_INFINITY) } else { (0, 0.0) };
    let mut tn = [0f32; W];
    if cur == EMPTY {
        return;
    }
    loop {
        let at_leaf = loop {
            if cur & LEAF_BIT != 0 {
                break true;
            }
            let node = node(cur);
            let node = &*node;
            let mask = boxes(node, cull, &mut tn);
            if mask == 0 {
                break false;
            }
            if mask & (mask - 1) == 0 {
                let k = mask.trailing_zeros() as usize;
                cur = node.child(k);
                if cur & LEAF_BIT != 0 {
                    entry = tn[k];
                    break true;
                }
            } else {
                // Every child entered starts on its way from memory now, those stacked too, so
                // that a later pop finds it near (three dragons' 1-spp rays, ray by ray: 1.02 to
                // 1.05 times; one dragon within 2% either way).
                let mut m = mask;
                while m != 0 {
                    let k = m.trailing_zeros() as usize;
                    m &= m - 1;
                    let c = node.child(k);
                    if c & LEAF_BIT != 0 {
                        prefetch_leaf(c & !LEAF_BIT);
                    } else {
                        prefetch_node(c);
                    }
                }
                (cur, entry) = if any {
                    push_unsorted(node, mask, &tn, &mut stack)
                } else {
                    push_sorted(node, mask, &tn, &mut stack)
                };
            }
        };
        if at_leaf {
            // An unused slot's empty box is entered only by a ray whose slab distances are NaN
            // (a direction that overflowed in an instance's space): the walk ends there, as it
            // always has.
            if cur == EMPTY || leaf(cur & !LEAF_BIT, entry, &mut cull) {
                return;
            }
        }
        loop {
            let Some((c, t)) = stack.pop() else { return };
            if t <= cull {
                (cur, entry) = (c, t);
                break;
            }
        }
    }
}

/// Asks the processor to fetch `len` bytes from `p` into its caches: a hint, which reads
/// nothing and cannot fault.
#[inline(always)]
pub fn prefetch_bytes(p: *const u8, len: usize) {
    #[cfg(target_arch = "x86_64")]
    for line in (0..len).step_by(64) {
        // SAFETY: a prefetch reads nothing and cannot fault, whatever the address.
        #[allow(unused_unsafe)]
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                p.wrapping_add(line) as *const i8
            )
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (p, len);
}

/// Whether a hit at `t` counts, given the entry distance `entry` of a box the ray met it in:
/// unless the box begins beyond the hit's cull limit ([`cull_limit`]).
///
/// Every hit is first placed where it counts from its own triangle's box ([`own_t`]), which
/// lies inside the leaf's; the BVH tracers then judge it by the box of the instance it lies in
/// too (or, in a compact instance BVH, of the instance's leaf), whose entry is in the world's
/// space. No traversal's order matters then: a box that holds a hit that counts begins within
/// the hit's cull limit, so every traversal (each ray alone, in a packet, from any node down)
/// enters it before its own cull limit falls below that, and so finds the same closest hit
/// among those that count.
#[inline(always)]
pub fn counts(t: f32, entry: f32) -> bool {
    cull_limit(t) >= entry
}

/// The lane operations of [`triangle_slab`]: Moller-Trumbore's ([`SimdF32`]) and `minps` and
/// `maxps`, so that one ray (`f32`) and a packet's lanes compute the same bits.
pub trait Slab: SimdF32 {
    /// `minps(self, o)`: `self < o ? self : o`.
    ///
    /// # Safety
    /// The processor features of the lane type.
    unsafe fn least(self, o: Self) -> Self;
    /// `maxps(self, o)`: `self > o ? self : o`.
    ///
    /// # Safety
    /// The processor features of the lane type.
    unsafe fn most(self, o: Self) -> Self;
}

impl Slab for f32 {
    #[inline(always)]
    unsafe fn least(self, o: f32) -> f32 {
        if self < o {
            self
        } else {
            o
        }
    }
    #[inline(always)]
    unsafe fn most(self, o: f32) -> f32 {
        if self > o {
            self
        } else {
            o
        }
    }
}

/// Where rays (per lane: origin `o`, reciprocal direction `inv` as [`BoxRay::new`] makes it,
/// interval start `tmin`) enter and leave the box a hit on the triangle with corner `a` and
/// edges `e1`, `e2` (as Moller-Trumbore computes them) is judged by ([`own_t`]), as the BVH
/// nodes' box test computes them (the exit scaled by [`FAR_SCALE`]): the box of `a`, `a + e1`
/// and `a + e2`, grown by three [`EDGE_EPS`] of its extent (the hits Moller-Trumbore accepts
/// outside the edges) and by 0.7e-7 of its largest coordinate (the rounding of `a + e1`). One
/// ray, a packet's rays against one triangle, or one ray against a block's triangles: the same
/// operations in the same order, so the same bits in each lane.
///
/// The box lies inside the box a BVH files the triangle under ([`super::mesh::triangle_box`],
/// grown by four `EDGE_EPS` and 4e-7: the corners `a + e1` and `b` part by at most 1.8e-7 of
/// the largest coordinate, the additions round by 0.6e-7 more), and so inside the boxes made
/// of those: BVH leaves and nodes (quantised ones round outwards), treelets, and instances'
/// world boxes (`Instance::world_bounds` grows the mesh's box as `triangle_box` grows a
/// triangle's). A ray that meets it meets all of those, and enters them no later.
///
/// # Safety
/// The processor features of the lane type.
#[inline(always)]
pub unsafe fn triangle_slab<L: Slab>(
    o: &[L; 3],
    inv: &[L; 3],
    tmin: L,
    a: &[L; 3],
    e1: &[L; 3],
    e2: &[L; 3],
) -> (L, L) {
    slab_of(o, inv, tmin, &triangle_planes(a, e1, e2))
}

/// The planes of [`triangle_slab`]'s box: per axis its low, then its high plane.
///
/// # Safety
/// The processor features of the lane type.
#[inline(always)]
pub unsafe fn triangle_planes<L: Slab>(a: &[L; 3], e1: &[L; 3], e2: &[L; 3]) -> [[L; 2]; 3] {
    let (mut lo, mut hi) = ([a[0]; 3], [a[0]; 3]);
    for k in 0..3 {
        let (b, c) = (a[k].add(e1[k]), a[k].add(e2[k]));
        lo[k] = a[k].least(b).least(c);
        hi[k] = a[k].most(b).most(c);
    }
    let ext = hi[0].sub(lo[0]).most(hi[1].sub(lo[1])).most(hi[2].sub(lo[2]));
    // Written out rather than through closures, which would not be compiled with the
    // caller's processor features.
    let big =
        lo[0].abs().most(hi[0].abs()).most(lo[1].abs().most(hi[1].abs())).most(lo[2].abs().most(hi[2].abs()));
    let pad = ext.mul(L::splat(3.0 * EDGE_EPS)).add(big.mul(L::splat(0.7e-7)));
    let mut planes = [[pad; 2]; 3];
    for k in 0..3 {
        planes[k] = [lo[k].sub(pad), hi[k].add(pad)];
    }
    planes
}

/// [`triangle_slab`]'s box test of the planes [`triangle_planes`] gives.
///
/// # Safety
/// The processor features of the lane type.
#[inline(always)]
pub unsafe fn slab_of<L: Slab>(o: &[L; 3], inv: &[L; 3], tmin: L, planes: &[[L; 2]; 3]) -> (L, L) {
    let (mut tnear, mut tfar) = (tmin, L::splat(f32::INFINITY));
    for k in 0..3 {
        let t0 = planes[k][0].sub(o[k]).mul(inv[k]);
        let t1 = planes[k][1].sub(o[k]).mul(inv[k]);
        tnear = t0.least(t1).most(tnear);
        tfar = t0.most(t1).least(tfar);
    }
    (tnear, tfar.mul(L::splat(FAR_SCALE)))
}

/// [`triangle_slab`] for one ray: where it enters the triangle's box, if it meets it.
#[inline]
pub fn triangle_entry(br: &BoxRay, a: [f32; 3], e1: [f32; 3], e2: [f32; 3]) -> Option<f32> {
    // SAFETY: `f32` lanes need no processor features.
    let (tnear, tfar) = unsafe { triangle_slab::<f32>(&br.o, &br.inv, br.tmin, &a, &e1, &e2) };
    (tnear <= tfar).then_some(tnear)
}

/// The distance a hit that Moller-Trumbore puts at `t` on the triangle `(a, e1, e2)` counts
/// at for `br`, if at all: none where the ray misses the triangle's own box
/// ([`triangle_entry`]), else `t` itself where that counts ([`counts`]) from the box's
/// entry, else that entry.
///
/// Moller-Trumbore's `t`, `u` and `v` are ill-conditioned on slivers, on grazing rays and
/// from far away, where it accepts some rays that pass beside the triangle, and puts some
/// hits before the triangle's box. A BVH never meets the first (its boxes hold the
/// triangle's), so no structure keeps them. The second are neither dropped (the ray does
/// pass through the triangle's box, and dropping them opened holes in slivers) nor kept where
/// they were computed (where no box holds them, so structures that meet the triangle in other
/// boxes would judge them apart): they move to where the ray enters the triangle's box. Every
/// structure (a mesh BVH's leaves, a grid's voxels, treelets, a co-processor's batch, single
/// rays and packets) so gives a hit the same distance, whatever box it met the triangle in,
/// never more than the cull limit's margin before a box that holds the triangle: every BVH
/// traversal enters the leaf of the hit that comes first, and the treelets' walk its treelet.
///
/// A grid finds a hit only in the voxels its triangle overlaps. A moved hit lies where the ray
/// enters the triangle's box, which on a sliver or a long diagonal triangle can be far from
/// the triangle, in voxels that do not list it: a grid meets the triangle on its way there
/// only if the ray goes on that far. So a ray whose interval ends between the box's entry and
/// the triangle, or that meets another triangle there, can get another answer from a grid (the
/// scene tier aside) than from the BVHs and brute force; on the island and the dragons none
/// does (docs/benchmarks.md).
#[inline]
pub fn own_t(br: &BoxRay, t: f32, a: [f32; 3], e1: [f32; 3], e2: [f32; 3]) -> Option<f32> {
    let entry = triangle_entry(br, a, e1, e2)?;
    Some(if counts(t, entry) { t } else { entry })
}

/// Pushes the children in `mask` onto `stack` in slot order with their entry distances, except
/// the first, which it returns with its entry distance: for any-hit queries, where the order
/// does not matter. `mask` has at least two bits set.
#[inline(always)]
pub fn push_unsorted<const W: usize>(
    node: &impl Children,
    mut mask: u32,
    tn: &[f32; W],
    stack: &mut Stack,
) -> (u32, f32) {
    let k0 = mask.trailing_zeros() as usize;
    let first = (node.child(k0), tn[k0]);
    mask &= mask - 1;
    while mask != 0 {
        let k = mask.trailing_zeros() as usize;
        stack.push((node.child(k), tn[k]));
        mask &= mask - 1;
    }
    first
}

/// Orders the children in `mask` by entry distance onto `stack`, farthest deepest, except the
/// nearest, which it returns with its entry distance. `mask` has at least two bits set.
#[inline(always)]
pub fn push_sorted<const W: usize>(
    node: &impl Children,
    mut mask: u32,
    tn: &[f32; W],
    stack: &mut Stack,
) -> (u32, f32) {
    let rest = mask & (mask - 1);
    if rest & (rest - 1) == 0 {
        // Two children, the commonest case: one comparison, the order the sort below gives
        // (the nearer returned; on a tie the later slot).
        let (k0, k1) = (mask.trailing_zeros() as usize, rest.trailing_zeros() as usize);
        let (a, b) = ((node.child(k0), tn[k0]), (node.child(k1), tn[k1]));
        let (near, far) = if a.1 < b.1 { (a, b) } else { (b, a) };
        stack.push(far);
        return near;
    }
    let mut items = [(0u32, 0f32); 16];
    let mut n = 0;
    while mask != 0 {
        let k = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        let item = (node.child(k), tn[k]);
        // Insertion sort, farthest first.
        let mut j = n;
        while j > 0 && items[j - 1].1 < item.1 {
            items[j] = items[j - 1];
            j -= 1;
        }
        items[j] = item;
        n += 1;
    }
    for &it in &items[..n - 1] {
        stack.push(it);
    }
    items[n - 1]
}

/// A node held by value where a walk takes nodes by reference ([`walk_nodes`]): one decoded
/// from another layout.
pub struct Owned<T>(pub T);

impl<T> std::ops::Deref for Owned<T> {
    type Target = T;

    #[inline(always)]
    fn deref(&self) -> &T {
        &self.0
    }
}
