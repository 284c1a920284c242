//! Packet traversal: up to sixteen coherent rays (neighbouring camera samples, or the shadow
//! rays of neighbouring samples towards one light) walk the instance BVH and the mesh BVHs
//! together, one ray per lane: eight in one AVX2 register or sixteen in two (`Avx2`), or
//! sixteen in one AVX-512 register (`packet16`). A node is entered when any active ray
//! enters it, so the rays share the node fetches, the decisions and the stack; each ray keeps
//! its own interval and its own closest hit under the same total order as single-ray traversal
//! ((t, instance, triangle)), and the leaf test is Moller-Trumbore's exact sequence of IEEE
//! operations. An instance's mesh and a leaf's triangles meet only the rays that enter its box,
//! each by the single ray's own box test, and a hit is placed by its own triangle's box
//! (`wide::own_t`, in the packet's lanes) and counts only from its instance's box
//! (`wide::counts`), as for a single ray: so every ray gets the hit it gets alone, bit for bit,
//! whichever boxes its neighbours bring the packet through.
//!
//! A packet whose rays share their direction signs first tests each node as one frustum, eight
//! children at once (`Frustum`, exact by monotonicity, over their origins' spread where they
//! do not share one), and runs the per-ray test only on the children the frustum may enter, or
//! not at all when the rays lie within about a tenth of a degree of each other ([`NARROW`]: a
//! pixel's samples).
//!
//! Occlusion packets carry with every stacked node the rays that entered its box
//! (`mesh_packet_any`), and below a node that few rays entered, each of them tests the eight
//! children at once (`few_lanes_node`) and a leaf's eight triangles at once (`block_few`), as a
//! single ray does, instead of every child and triangle being tested for all lanes (1-spp
//! shadow rays on two and three dragons: 1.2 to 1.5 times faster on AVX-512; on one dragon 1.2
//! to 1.3 times with AVX2).

#![cfg(target_arch = "x86_64")]

use super::lane::{M256x2, PacketLane};
use super::mesh::{place, MeshBvh, TriBlock, Width, LANES};
use super::soa::{PacketHits, PacketRays};
use super::wide::{slab_of, triangle_planes, triangle_slab, Stack, WideNode, EMPTY, FAR_SCALE, LEAF_BIT};
use crate::scene::Scene;
use coray_geom::mt::{moller_trumbore_in, PretestUv, SimdF32};
use std::arch::x86_64::*;

/// Rays per packet.
pub const PACKET: usize = 8;

/// A packet's rays in `L`'s lanes (one ray per lane), with the reciprocal directions of the
/// box test.
#[derive(Clone, Copy)]
pub(super) struct Rays<L> {
    pub o: [L; 3],
    pub d: [L; 3],
    pub inv: [L; 3],
    pub tmin: L,
}

impl<L: PacketLane> Rays<L> {
    /// The first `L`'s lanes of the rays.
    #[inline(always)]
    pub unsafe fn new(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16]) -> Self {
        let tiny = L::splat(1e-30);
        let mut r = Rays { o: [tiny; 3], d: [tiny; 3], inv: [tiny; 3], tmin: L::load(tmin) };
        for a in 0..3 {
            // As in `BoxRay::new`: components below 1e-30 become 1e-30 with their sign.
            let v = L::load(&d[a]);
            let small = v.abs().lt(tiny);
            r.inv[a] = L::blend(small, v, tiny.flip_sign(v)).recip();
            r.d[a] = v;
            r.o[a] = L::load(&o[a]);
        }
        r
    }
}

/// Per ray: the closest hit so far (`inst == u32::MAX`: none yet), and `tmax`, its `t`.
#[derive(Clone, Copy)]
pub(super) struct Best<L: PacketLane> {
    pub t: L,
    pub u: L,
    pub v: L,
    pub inst: L::Int,
    pub prim: L::Int,
    pub stored: L::Int,
    /// The rays that have a hit.
    pub found: L::Mask,
}

impl<L: PacketLane> Best<L> {
    /// No hit yet, each ray's interval ending at `tmax`.
    #[inline(always)]
    pub unsafe fn new(tmax: &[f32; 16]) -> Self {
        let none = L::splat_i(-1);
        let zero = L::splat(0.0);
        Best { t: L::load(tmax), u: zero, v: zero, inst: none, prim: none, stored: none, found: L::mask(0) }
    }

    /// The hit `(t, u, v, inst, prim, stored)` for the rays of `m`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn set(&mut self, m: L::Mask, t: L, u: L, v: L, inst: L::Int, prim: L::Int, stored: L::Int) {
        self.t = L::blend(m, self.t, t);
        self.u = L::blend(m, self.u, u);
        self.v = L::blend(m, self.v, v);
        self.inst = L::blend_i(m, self.inst, inst);
        self.prim = L::blend_i(m, self.prim, prim);
        self.stored = L::blend_i(m, self.stored, stored);
        self.found = L::or(self.found, m);
    }

    /// The hit `(t, u, v)` on triangle `prim` (`stored`) of instance `inst` for ray `r` alone.
    #[inline(always)]
    pub unsafe fn set_lane(
        &mut self,
        r: usize,
        (t, u, v): (f32, f32, f32),
        inst: u32,
        prim: u32,
        stored: u32,
    ) {
        let si = L::splat_i;
        let (t, u, v) = (L::splat(t), L::splat(u), L::splat(v));
        self.set(L::mask(1 << r), t, u, v, si(inst as i32), si(prim as i32), si(stored as i32));
    }

    /// The hits so far lane by lane, for the tests that take the packet's rays one at a time.
    #[inline(always)]
    pub unsafe fn lanes(&self) -> BestLanes {
        let mut b = BestLanes { t: [0.0; 16], inst: [0; 16], prim: [0; 16], found: L::bits(self.found) };
        self.t.store(&mut b.t);
        L::store_i(self.inst, &mut b.inst);
        L::store_i(self.prim, &mut b.prim);
        b
    }

    /// Per ray, the distance beyond which a box is culled (`wide::cull_limit` of its `t`,
    /// lane by lane: t + |t| 1e-5).
    #[inline(always)]
    pub unsafe fn cull(&self) -> L {
        self.t.add(self.t.abs().mul(L::splat(1e-5)))
    }

    /// Writes the hits, lane by lane (a miss has `inst == u32::MAX`).
    #[inline(always)]
    pub unsafe fn write(&self, out: &mut PacketHits) {
        self.t.store(&mut out.t);
        self.u.store(&mut out.u);
        self.v.store(&mut out.v);
        L::store_i(self.inst, &mut out.inst);
        L::store_i(self.prim, &mut out.prim);
        L::store_i(self.stored, &mut out.stored);
    }
}

/// [`Best`] lane by lane ([`Best::lanes`]).
pub(super) struct BestLanes {
    pub t: [f32; 16],
    inst: [u32; 16],
    prim: [u32; 16],
    found: u32,
}

impl BestLanes {
    /// Whether a hit at `t` on triangle `prim` of instance `inst` comes before ray `r`'s best
    /// under (t, instance, triangle), `Hit::precedes`; if so it becomes the best here.
    #[inline(always)]
    pub fn offer(&mut self, r: usize, t: f32, inst: u32, prim: u32) -> bool {
        let wins = self.found >> r & 1 == 0 || (t, inst, prim) < (self.t[r], self.inst[r], self.prim[r]);
        if wins {
            (self.t[r], self.inst[r], self.prim[r]) = (t, inst, prim);
            self.found |= 1 << r;
        }
        wins
    }
}

/// Child `k` of `n` (not `EMPTY`) against every lane: each ray's entry distance, and the rays
/// of `active` that enter it before their cull limit.
#[inline(always)]
unsafe fn child_test<L: PacketLane>(
    r: &Rays<L>,
    n: &WideNode<8>,
    k: usize,
    cull: L,
    active: u32,
) -> (L, u32) {
    box_test(r, n.slot(k), cull, active)
}

/// [`child_test`] of the box with planes `b` (min x, max x, min y, ...).
#[inline(always)]
unsafe fn box_test<L: PacketLane>(r: &Rays<L>, b: [f32; 6], cull: L, active: u32) -> (L, u32) {
    let mut tnear = r.tmin;
    let mut tfar = L::splat(f32::INFINITY);
    for a in 0..3 {
        let t0 = L::splat(b[2 * a]).sub(r.o[a]).mul(r.inv[a]);
        let t1 = L::splat(b[2 * a + 1]).sub(r.o[a]).mul(r.inv[a]);
        tnear = t0.min(t1).max(tnear);
        tfar = t0.max(t1).min(tfar);
    }
    let tfar = tfar.mul(L::splat(FAR_SCALE)).min(cull);
    (tnear, tnear.le_bits(tfar, active))
}

/// Which of the children `cand` of `n` some active ray enters before its cull limit, as a bit
/// mask, and per child entered either the nearest entry distance of those rays (`dist[k]`,
/// unless `ANY`: the stack orders by it, and a popped child is skipped only when it lies
/// beyond every active ray's cull limit: the distance of the first such ray instead could
/// skip a child that another ray enters nearer) or, with `LANES` (occlusion), the rays that
/// enter it (`lanes[k]`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn packet_node<L: PacketLane, const ANY: bool, const LANES: bool>(
    r: &Rays<L>,
    n: &WideNode<8>,
    cull: L,
    active: u32,
    cand: u32,
    dist: &mut [f32; 8],
    lanes: &mut [u32; 8],
) -> u32 {
    let mut mask = 0u32;
    for k in 0..8 {
        if cand >> k & 1 == 0 || n.child[k] == EMPTY {
            continue;
        }
        let (tnear, m) = child_test(r, n, k, cull, active);
        if m != 0 {
            mask |= 1 << k;
            if LANES {
                lanes[k] = m;
            } else if !ANY {
                dist[k] = tnear.min_in(m);
            }
        }
    }
    mask
}

/// Lane `l` of each of the three rows of `x`, in every lane.
#[inline(always)]
pub(super) unsafe fn splat3<L: PacketLane>(x: &[[f32; LANES]; 3], l: usize) -> [L; 3] {
    [L::splat(x[0][l]), L::splat(x[1][l]), L::splat(x[2][l])]
}

/// Per lane, whether a hit at `t` counts from boxes entered at `entry` (`wide::counts`, the
/// same operations).
#[inline(always)]
unsafe fn counts_in<L: PacketLane>(t: L, entry: L) -> L::Mask {
    t.add(t.abs().mul(L::splat(1e-5))).ge(entry)
}

/// Per lane, where a hit that Moller-Trumbore puts at `t` counts (`wide::own_t`: the single
/// ray's operations, [`triangle_slab`]), and whether the ray meets its triangle's box at all.
#[inline(always)]
pub(super) unsafe fn own_t_in<L: PacketLane>(
    o: &[L; 3],
    inv: &[L; 3],
    tmin: L,
    tri: [&[L; 3]; 3],
    t: L,
) -> (L, L::Mask) {
    own_t_of(triangle_slab(o, inv, tmin, tri[0], tri[1], tri[2]), t)
}

/// [`own_t_in`] from where the rays enter and leave the triangle's box.
#[inline(always)]
unsafe fn own_t_of<L: PacketLane>((tnear, tfar): (L, L), t: L) -> (L, L::Mask) {
    (L::blend(counts_in(t, tnear), tnear, t), tnear.le(tfar))
}

/// One triangle (lane `l` of block `b`, whose first lane's place is `at`: `mesh::place`) against the packet: updates the lanes whose hit counts
/// from boxes entered at `entry` (`wide::counts`) and comes first under (t, instance,
/// triangle). Returns the lanes whose hit counts at all (for any-hit).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn tri_vs_packet<L: PacketLane>(
    r: &Rays<L>,
    b: &TriBlock,
    at: u32,
    l: usize,
    inst: u32,
    best: &mut Best<L>,
    active: u32,
    entry: L,
) -> u32 {
    // Moller-Trumbore (`coray_geom::mt`) in the packet's lanes: the operations of the
    // single-ray leaf, lane for lane.
    let (a, e1, e2) = (splat3(&b.a, l), splat3(&b.e1, l), splat3(&b.e2, l));
    let Some(c) = moller_trumbore_in::<L, PretestUv>(&r.o, &r.d, &a, &e1, &e2, r.tmin, best.t, active) else {
        return 0;
    };
    let hit = L::bits(c.ok) & active;
    if hit == 0 {
        return 0;
    }
    // The triangle's box once (the single ray's operations, in one lane), then each ray's test.
    let p = triangle_planes::<f32>(&b.corner(l), &b.edge1(l), &b.edge2(l));
    let mut planes = [[r.tmin; 2]; 3];
    for k in 0..3 {
        planes[k] = [L::splat(p[k][0]), L::splat(p[k][1])];
    }
    let (t, met) = own_t_of(slab_of(&r.o, &r.inv, r.tmin, &planes), c.t);
    let hit = hit & L::bits(L::and(L::and(met, t.le(best.t)), counts_in(t, entry)));
    if hit == 0 {
        return 0;
    }
    let (iv, pv) = (L::splat_i(inst as i32), L::splat_i(b.prim[l] as i32));
    // Ids are below 2^31, so signed comparisons order them.
    let lower = L::or(L::gt_i(best.inst, iv), L::and(L::eq_i(best.inst, iv), L::gt_i(best.prim, pv)));
    // Among the hits (t <= best t): strictly closer, the first, or a tie won by the ids.
    let replace = L::or(L::or(t.lt(best.t), L::not(best.found)), lower);
    let rm = L::bits(replace) & hit;
    if rm != 0 {
        best.set(L::mask(rm), t, c.u, c.v, iv, pv, L::splat_i((at + l as u32) as i32));
    }
    hit
}

/// A block's corners and edges in AVX2 registers, for [`ray_vs_block`].
type BlockRegs = [[__m256; 3]; 3];

/// The corners and edges of block `b`'s eight triangles.
#[inline(always)]
unsafe fn block_regs(b: &TriBlock) -> BlockRegs {
    let ld = |x: &[[f32; LANES]; 3]| {
        [_mm256_loadu_ps(x[0].as_ptr()), _mm256_loadu_ps(x[1].as_ptr()), _mm256_loadu_ps(x[2].as_ptr())]
    };
    [ld(&b.a), ld(&b.e1), ld(&b.e2)]
}

/// Ray `r` of the packet alone against the triangles `tris` (a lane mask) of a block at once, as
/// a single ray's leaf (the same operations, so the same values as [`tri_vs_packet`]'s), within
/// its interval ending at `tmax`: the triangles whose hit counts from `entry`
/// (`wide::counts`), with every lane's t, u and v.
#[inline(always)]
unsafe fn ray_vs_block<L: PacketLane>(
    pk: &Packet<L>,
    r: usize,
    tri: &BlockRegs,
    tris: u32,
    tmax: f32,
    entry: f32,
) -> (u32, [[f32; 8]; 3]) {
    let s = _mm256_set1_ps;
    let (ro, rd) = (&pk.rays.o, &pk.rays.d);
    let o = [s(ro[0].lane(r)), s(ro[1].lane(r)), s(ro[2].lane(r))];
    let d = [s(rd[0].lane(r)), s(rd[1].lane(r)), s(rd[2].lane(r))];
    let mut tuv = [[0f32; 8]; 3];
    let [a, e1, e2] = tri;
    let tmin = s(pk.rays.tmin.lane(r));
    let Some(c) = moller_trumbore_in::<__m256, PretestUv>(&o, &d, a, e1, e2, tmin, s(tmax), tris) else {
        return (0, tuv);
    };
    let h = __m256::bits(c.ok) & tris;
    if h == 0 {
        return (0, tuv);
    }
    let ri = &pk.rays.inv;
    let inv = [s(ri[0].lane(r)), s(ri[1].lane(r)), s(ri[2].lane(r))];
    let (t, met) = own_t_in(&o, &inv, tmin, [a, e1, e2], c.t);
    let ok = __m256::and(__m256::and(met, t.le(s(tmax))), counts_in(t, s(entry)));
    for (x, v) in tuv.iter_mut().zip([t, c.u, c.v]) {
        _mm256_storeu_ps(x.as_mut_ptr(), v);
    }
    (h & __m256::bits(ok), tuv)
}

/// A packet whose rays share, on each axis, the sign of their direction, bounded as one frustum
/// for the node test: per axis the smallest and largest origin and reciprocal direction over
/// the rays, the near and far plane rows that sign selects, and the smallest `tmin`. Camera
/// rays share their origin (`spread` false: `o_lo == o_hi`); shadow rays from neighbouring
/// samples towards one light start a little apart.
#[derive(Clone, Copy)]
pub(super) struct Frustum {
    pub o_lo: [__m256; 3],
    pub o_hi: [__m256; 3],
    pub inv_lo: [__m256; 3],
    pub inv_hi: [__m256; 3],
    pub tmin: __m256,
    pub near: [usize; 3],
    pub far: [usize; 3],
    /// Whether the origins differ (bit for bit, up to the sign of zero).
    pub spread: bool,
}

/// The children of `n` that some ray of the frustum may enter before `limit` (the largest
/// cull limit of its rays), with eight lanes for eight children at once instead of one test
/// per child; the distances are the frustum's entry distances.
///
/// Conservative by monotonicity, with no extra margin: each ray's own test (`packet_node`)
/// computes `(b - o) * inv` per plane, and rounding is monotonic, so `b - o` over the rays lies
/// between its values at the largest and the smallest origin, and a product over the rays
/// between the products of those bounds with the smallest and the largest `inv` (the four
/// corners; two where the origins are one). Per axis the frustum's entry is the least of the
/// rays' entries on the plane their sign makes near, its exit the greatest of their exits, so
/// whenever one ray's interval is not empty, neither is the frustum's. Unused slots (`EMPTY`)
/// are masked out.
#[inline(always)]
pub(super) unsafe fn frustum_node(f: &Frustum, n: &WideNode<8>, limit: f32, dist: &mut [f32; 8]) -> u32 {
    let row = |r: usize| _mm256_loadu_ps(n.b[r].as_ptr());
    let mut tnear = f.tmin;
    let mut tfar = _mm256_set1_ps(f32::INFINITY);
    for a in 0..3 {
        let (lo, hi) = (f.inv_lo[a], f.inv_hi[a]);
        let (bn, bf) = (row(f.near[a]), row(f.far[a]));
        // The plane's distances over the rays: at the largest origin (`_hi`) `b - o` is least.
        let (dn, df) = (_mm256_sub_ps(bn, f.o_hi[a]), _mm256_sub_ps(bf, f.o_hi[a]));
        let mut near = _mm256_min_ps(_mm256_mul_ps(dn, lo), _mm256_mul_ps(dn, hi));
        let mut far = _mm256_max_ps(_mm256_mul_ps(df, lo), _mm256_mul_ps(df, hi));
        if f.spread {
            let (dn, df) = (_mm256_sub_ps(bn, f.o_lo[a]), _mm256_sub_ps(bf, f.o_lo[a]));
            near = _mm256_min_ps(near, _mm256_min_ps(_mm256_mul_ps(dn, lo), _mm256_mul_ps(dn, hi)));
            far = _mm256_max_ps(far, _mm256_max_ps(_mm256_mul_ps(df, lo), _mm256_mul_ps(df, hi)));
        }
        tnear = _mm256_max_ps(near, tnear);
        tfar = _mm256_min_ps(far, tfar);
    }
    let tfar = _mm256_min_ps(_mm256_mul_ps(tfar, _mm256_set1_ps(FAR_SCALE)), _mm256_set1_ps(limit));
    let hit = _mm256_movemask_ps(_mm256_cmp_ps(tnear, tfar, _CMP_LE_OQ)) as u32;
    let child = _mm256_loadu_si256(n.child.as_ptr() as *const __m256i);
    let unused =
        _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(child, _mm256_set1_epi32(-1)))) as u32;
    _mm256_storeu_ps(dist.as_mut_ptr(), tnear);
    hit & !unused & 0xff
}

/// A packet's rays with what the node tests need: the rays in the lanes (which the tests one
/// ray at a time, [`few_lanes_node`] and [`block_few`], read lane by lane where they lie) and
/// the packet as one [`Frustum`] where its rays allow it ([`frustum_of`]).
#[derive(Clone, Copy)]
pub(super) struct Packet<L> {
    pub rays: Rays<L>,
    pub frustum: Option<Frustum>,
    /// Whether the frustum is narrow enough ([`NARROW`]) for its test alone to decide which
    /// children to enter, without each ray's test after it.
    pub narrow: bool,
}

/// The packet of the rays `active` of `o, d, tmin`. Inlined into the traversal (no closures
/// here: a closure would be compiled without the caller's processor features and call the
/// intrinsics instead of inlining them).
#[inline(always)]
pub(super) unsafe fn make_packet<L: PacketLane>(
    o: &[[f32; 16]; 3],
    d: &[[f32; 16]; 3],
    tmin: &[f32; 16],
    active: u32,
) -> Packet<L> {
    let rays = Rays::<L>::new(o, d, tmin);
    let frustum = frustum_of(&rays, active);
    let k = (active.trailing_zeros() as usize).min(L::N - 1);
    let first = [[o[0][k], o[1][k], o[2][k]], [d[0][k], d[1][k], d[2][k]]];
    let narrow = frustum.is_some() && narrow(&rays, first, active);
    Packet { rays, frustum, narrow }
}

/// How far apart a packet's directions may lie, relative to their size, for the frustum test
/// to stand alone (`Packet::narrow`): about a tenth of a degree, which a pixel's samples at
/// common resolutions are within (800 pixels across 50 degrees: 0.06 degrees a pixel) and a
/// row of eight or sixteen pixels is not.
pub const NARROW: f32 = 2e-3;

/// Whether every active ray's direction, and its origin, lies within [`NARROW`] of the first
/// one's on every axis, relative to the first direction's largest component (for shadow rays,
/// whose direction is the way to the light, the origins within that share of the distance).
/// `first` is the first active ray's origin and direction.
#[inline(always)]
unsafe fn narrow<L: PacketLane>(r: &Rays<L>, first: [[f32; 3]; 2], active: u32) -> bool {
    let mut spread = L::splat(0.0);
    for (a, (&o, &d)) in first[0].iter().zip(&first[1]).enumerate() {
        spread = spread.max(r.o[a].sub(L::splat(o)).abs());
        spread = spread.max(r.d[a].sub(L::splat(d)).abs());
    }
    within_narrow(spread.max_in(active), first[1])
}

/// Whether rays whose directions and origins lie within `spread` of the first ray's (its
/// direction `d`) on every axis are [`NARROW`] together: the one test of [`narrow`] and of a
/// packet's beam at an instance (`wider_than`).
#[inline(always)]
fn within_narrow(spread: f32, d: [f32; 3]) -> bool {
    spread <= NARROW * d.iter().fold(0f32, |m, x| m.max(x.abs()))
}

/// The rays of `active` as one [`Frustum`], if on each axis they share the sign of their
/// reciprocal direction (never zero or NaN). Lanes outside `active` do not count, and a
/// frustum of more rays than those still active later (any-hit) stays conservative.
#[inline(always)]
unsafe fn frustum_of<L: PacketLane>(r: &Rays<L>, active: u32) -> Option<Frustum> {
    if active == 0 {
        return None;
    }
    let s = _mm256_set1_ps;
    let zero = _mm256_setzero_ps();
    let mut f = Frustum {
        o_lo: [zero; 3],
        o_hi: [zero; 3],
        inv_lo: [zero; 3],
        inv_hi: [zero; 3],
        tmin: s(r.tmin.min_in(active)),
        near: [0; 3],
        far: [0; 3],
        spread: false,
    };
    for a in 0..3 {
        let neg = L::bits(r.inv[a].lt(L::splat(0.0))) & active;
        if neg != 0 && neg != active {
            return None;
        }
        f.near[a] = 2 * a + (neg != 0) as usize;
        f.far[a] = 2 * a + (neg == 0) as usize;
        let (olo, ohi) = (r.o[a].min_in(active), r.o[a].max_in(active));
        f.spread |= olo != ohi;
        (f.o_lo[a], f.o_hi[a]) = (s(olo), s(ohi));
        (f.inv_lo[a], f.inv_hi[a]) = (s(r.inv[a].min_in(active)), s(r.inv[a].max_in(active)));
    }
    Some(f)
}

/// The children of `n` that the frustum of the packet may enter (all eight without a frustum),
/// with its entry distances in `dist`.
#[inline(always)]
unsafe fn candidates<L>(pk: &Packet<L>, n: &WideNode<8>, limit: f32, dist: &mut [f32; 8]) -> u32 {
    match &pk.frustum {
        Some(f) => frustum_node(f, n, limit, dist),
        None => 0xff,
    }
}

/// The children of `n` that the packet's rays of `active` may enter: the frustum's
/// [`candidates`], then, unless the frustum is narrow and decides alone, each ray's own test of
/// those (`packet_node`). Alone, a frustum as wide as eight or sixteen pixels would enter every
/// small node between its rays (1 spp on the dragon: up to twice the time); followed by the
/// rays' tests, a narrow one (a pixel's samples) would mostly test again what it already knows.
#[inline(always)]
pub(super) unsafe fn frustum_then_rays<L: PacketLane, const ANY: bool>(
    pk: &Packet<L>,
    n: &WideNode<8>,
    cull: L,
    limit: f32,
    active: u32,
    dist: &mut [f32; 8],
) -> u32 {
    let cand = candidates(pk, n, limit, dist);
    if pk.narrow {
        return cand;
    }
    packet_node::<L, ANY, false>(&pk.rays, n, cull, active, cand, dist, &mut [0; 8])
}

/// As [`frustum_then_rays`], for occlusion: per child in the mask the rays of `active` that may
/// enter it (`lanes[k]`; all of them where the narrow frustum decides alone). Where `few` or
/// fewer rays are active (and the frustum does not decide alone), each of them tests the
/// children at once ([`few_lanes_node`]) instead of each child being tested for all lanes.
#[inline(always)]
unsafe fn frustum_then_rays_lanes<L: PacketLane>(
    pk: &Packet<L>,
    n: &WideNode<8>,
    cull: L,
    limit: f32,
    active: u32,
    few: u32,
    lanes: &mut [u32; 8],
) -> u32 {
    let mut dist = [0f32; 8];
    let cand = candidates(pk, n, limit, &mut dist);
    if pk.narrow {
        let mut m = cand;
        while m != 0 {
            lanes[m.trailing_zeros() as usize] = active;
            m &= m - 1;
        }
        return cand;
    }
    if active.count_ones() <= few {
        return few_lanes_node(pk, n, cull, active, cand, lanes);
    }
    packet_node::<L, true, true>(&pk.rays, n, cull, active, cand, &mut dist, lanes)
}

/// [`packet_node`] (occlusion) for a few rays: each ray of `active` tests the children `cand`
/// of `n` at once (eight lanes, as a single ray does) instead of each child being tested for
/// every lane. Every ray gets the same values as there (the same operations on the same
/// operands, lane for lane), so the same children.
#[inline(always)]
unsafe fn few_lanes_node<L: PacketLane>(
    pk: &Packet<L>,
    n: &WideNode<8>,
    cull: L,
    active: u32,
    cand: u32,
    lanes: &mut [u32; 8],
) -> u32 {
    let row = |r: usize| _mm256_loadu_ps(n.b[r].as_ptr());
    let rows = [row(0), row(1), row(2), row(3), row(4), row(5)];
    let child = _mm256_loadu_si256(n.child.as_ptr() as *const __m256i);
    let unused =
        _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(child, _mm256_set1_epi32(-1)))) as u32;
    let allowed = cand & !unused & 0xff;
    let mut ca = [0f32; 16];
    cull.store(&mut ca);
    *lanes = [0; 8];
    let mut mask = 0u32;
    let mut rays = active;
    while rays != 0 {
        let l = rays.trailing_zeros() as usize;
        rays &= rays - 1;
        let s = _mm256_set1_ps;
        let mut tnear = s(pk.rays.tmin.lane(l));
        let mut tfar = s(f32::INFINITY);
        for a in 0..3 {
            let (o, inv) = (s(pk.rays.o[a].lane(l)), s(pk.rays.inv[a].lane(l)));
            let t0 = _mm256_mul_ps(_mm256_sub_ps(rows[2 * a], o), inv);
            let t1 = _mm256_mul_ps(_mm256_sub_ps(rows[2 * a + 1], o), inv);
            tnear = _mm256_max_ps(_mm256_min_ps(t0, t1), tnear);
            tfar = _mm256_min_ps(_mm256_max_ps(t0, t1), tfar);
        }
        let tfar = _mm256_min_ps(_mm256_mul_ps(tfar, s(FAR_SCALE)), s(ca[l]));
        let mut m = _mm256_movemask_ps(_mm256_cmp_ps(tnear, tfar, _CMP_LE_OQ)) as u32 & allowed;
        mask |= m;
        while m != 0 {
            lanes[m.trailing_zeros() as usize] |= 1 << l;
            m &= m - 1;
        }
    }
    mask
}

/// The triangles `tris` (a lane mask) of block `b` (its first lane's place `at`,
/// `mesh::place`) against each ray of `active`, which are few: each ray against the block's
/// triangles at once ([`ray_vs_block`]), as a single ray does. For closest hits it keeps per ray
/// the hit that counts from `entry` (`wide::counts`) and comes first under (t, instance,
/// triangle); with `ANY` (occlusion) it records for every ray a hit that counts (which one does
/// not matter). Returns the rays whose hit it recorded.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn block_few<L: PacketLane, const ANY: bool>(
    pk: &Packet<L>,
    b: &TriBlock,
    at: u32,
    tris: u32,
    inst: u32,
    best: &mut Best<L>,
    active: u32,
    entry: L,
) -> u32 {
    let tri = block_regs(b);
    let mut en = [0f32; 16];
    entry.store(&mut en);
    let mut lanes = best.lanes();
    let mut hit = 0u32;
    let mut rays = active;
    while rays != 0 {
        let r = rays.trailing_zeros() as usize;
        rays &= rays - 1;
        let (mut h, [tt, uu, vv]) = ray_vs_block(pk, r, &tri, tris, lanes.t[r], en[r]);
        let mut won = None;
        if ANY {
            won = (h != 0).then(|| h.trailing_zeros() as usize);
        } else {
            while h != 0 {
                let k = h.trailing_zeros() as usize;
                h &= h - 1;
                if lanes.offer(r, tt[k], inst, b.prim[k]) {
                    won = Some(k);
                }
            }
        }
        if let Some(k) = won {
            best.set_lane(r, (tt[k], uu[k], vv[k]), inst, b.prim[k], at + k as u32);
            hit |= 1 << r;
        }
    }
    hit
}

/// The SIMD parts of one packet width, for the traversal all widths share ([`trace`]): eight
/// or sixteen rays on AVX2 ([`Avx2`]) or sixteen on AVX-512 (`packet16::Avx512x16`). Rays come in and go
/// out as arrays of 16 lanes, of which the first [`Lanes::N`] are used.
///
/// # Safety
///
/// Every method needs the processor features of its width; callers reach them only through a
/// `#[target_feature]` entry point that the caller of that checked.
pub(super) trait Lanes {
    /// Rays per packet (at most 16).
    const N: usize;
    /// Occlusion packets with this many rays or fewer still walking test a node's children one
    /// ray at a time ([`few_lanes_node`]).
    const FEW_NODE: u32;
    /// Rays at or below this many meet a leaf's triangles one ray at a time, each against eight
    /// triangles at once ([`block_few`]), instead of one triangle at a
    /// time for all lanes.
    const FEW_LEAF: u32;
    /// [`BEAM_LEAF`] for narrow occlusion packets, whose rays stop costing each other work
    /// where they part ways ([`mesh_packet_any`]).
    const BEAM_LEAF_ANY: f32;
    /// [`BEAM_LEAF`] for a packet whose rays are not [`NARROW`] together (a row of pixels):
    /// its walk tests each ray on the children its frustum may enter, so a wider beam costs it
    /// less than it costs a narrow packet (a pixel's samples), whose frustum decides alone.
    const BEAM_WIDE: f32;
    /// [`Lanes::BEAM_WIDE`] for occlusion packets.
    const BEAM_WIDE_ANY: f32;
    /// The rays, with what the box test needs.
    type Packet;
    /// One `f32` per ray.
    type Lane: PacketLane;
    /// `active`: the lanes that take part (the packet may prepare for those alone).
    unsafe fn packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Self::Packet;
    /// The rays, for the tests all widths share ([`tri_vs_packet`], [`packet_node`]).
    fn rays(pk: &Self::Packet) -> &Rays<Self::Lane>;
    /// The whole packet (with its frustum: [`few_lanes_node`] and [`block_few`] read its rays
    /// lane by lane).
    fn full(pk: &Self::Packet) -> &Packet<Self::Lane>;
    /// Which children of `n` some active ray may enter before its cull limit (`cull` per ray,
    /// `limit` their largest: the traversal keeps both), and per child a distance no farther
    /// than the nearest entry of those rays (the stack orders by it and skips a popped child
    /// that lies beyond `limit`). The mask may hold children that no ray enters, never miss
    /// one that some ray does.
    /// With `ANY` (occlusion), the order of the children does not matter and no distances are
    /// found: `descend` then stacks them as they come.
    unsafe fn node<const ANY: bool>(
        pk: &Self::Packet,
        n: &WideNode<8>,
        cull: Self::Lane,
        limit: f32,
        active: u32,
        dist: &mut [f32; 8],
    ) -> u32;
}

/// Rays on AVX2, one per lane of `L`: eight in one register (`__m256`) or sixteen in two
/// ([`M256x2`]: a pixel's 4 x 4 samples as one packet, sharing each node's frustum test between
/// sixteen rays instead of eight).
struct Avx2<L>(std::marker::PhantomData<L>);

impl<L: PacketLane> Lanes for Avx2<L> {
    const N: usize = L::N;
    // Eight lanes (AMD EPYC, AVX2, `coray trace --threads 2`, medians of seven alternating
    // runs against the AVX-512 settings 4, 3 and 4, which walked a node's children and a
    // leaf's triangles for all lanes however few rays were left): the Stanford dragon's 1-spp
    // shadow rays 1.2 to 1.3 times as fast on one instance, about 1.1 on two, within noise on
    // three; its camera rays and the island's renders within noise.
    const FEW_NODE: u32 = 4;
    const FEW_LEAF: u32 = 6;
    const BEAM_LEAF_ANY: f32 = 8.0;
    const BEAM_WIDE: f32 = BEAM_LEAF;
    const BEAM_WIDE_ANY: f32 = 8.0;
    type Packet = Packet<L>;
    type Lane = L;

    #[inline(always)]
    unsafe fn packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Packet<L> {
        make_packet(o, d, tmin, active)
    }

    #[inline(always)]
    fn rays(pk: &Packet<L>) -> &Rays<L> {
        &pk.rays
    }

    #[inline(always)]
    fn full(pk: &Packet<L>) -> &Packet<L> {
        pk
    }

    #[inline(always)]
    unsafe fn node<const ANY: bool>(
        pk: &Packet<L>,
        n: &WideNode<8>,
        cull: L,
        limit: f32,
        active: u32,
        dist: &mut [f32; 8],
    ) -> u32 {
        frustum_then_rays::<L, ANY>(pk, n, cull, limit, active, dist)
    }
}

/// A node on a packet walk's stack: the node, its entry distance (the nearest of the rays that
/// may enter it, which orders the stack), and where it hangs (`from`).
type Item = (u32, f32, u32);

/// Where a node hangs: `parent << 3 | slot` in its tree's nodes, or [`ROOT`] for a tree that is
/// one leaf. A leaf's rays test its box again from there, each alone (`leaf_rays`).
const ROOT: u32 = u32::MAX;

/// Where the walk goes from interior node `ni` (`node`) whose children `mask` (not empty) some
/// ray enters: the nearest (with where it hangs), with the others on the stack.
#[inline(always)]
fn descend<const ANY: bool>(
    node: &WideNode<8>,
    ni: u32,
    mut mask: u32,
    dist: &[f32; 8],
    stack: &mut Stack<Item>,
) -> (u32, u32) {
    // Node indices below 2^29 (a tree of 2^29 8-wide nodes would take 120 GB).
    debug_assert!(ni < (1 << 29) - 1);
    let item = |k: usize| (node.child[k], dist[k], ni << 3 | k as u32);
    if mask & (mask - 1) == 0 || ANY {
        // Any occluder will do: no order, and nothing popped is skipped for its distance (the
        // cull limits of the rays still looking do not change), so none was found.
        let k = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        while mask != 0 {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            stack.push((node.child[j], f32::NEG_INFINITY, ni << 3 | j as u32));
        }
        return (node.child[k], ni << 3 | k as u32);
    }
    // Farthest deepest (insertion sort, farthest first), as `wide::push_sorted`.
    let mut items = [(0u32, 0f32, 0u32); 8];
    let mut n = 0;
    while mask != 0 {
        let k = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        let it = item(k);
        let mut j = n;
        while j > 0 && items[j - 1].1 < it.1 {
            items[j] = items[j - 1];
            j -= 1;
        }
        items[j] = it;
        n += 1;
    }
    for &it in &items[..n - 1] {
        stack.push(it);
    }
    (items[n - 1].0, items[n - 1].2)
}

/// The next stacked node that begins within `limit`, with where it hangs; `None` when the
/// stack runs out.
#[inline(always)]
fn pop_within(stack: &mut Stack<Item>, limit: f32) -> Option<(u32, u32)> {
    loop {
        let (c, t, from) = stack.pop()?;
        if t <= limit {
            return Some((c, from));
        }
    }
}

/// The rays of `active` that enter the box of the leaf (or instance) hanging at `from` (slot
/// `k` of node `i`, whose planes `slot(i, k)` gives: a wide node's, or a quantised one's
/// decoded) before their cull limits, each by its own test (the single-ray test's operations,
/// so the same answer), with their entry distances: the boxes a hit must count from
/// (`wide::counts`). A frustum or the packet's other rays may have brought the walk here; only
/// these rays meet what the box holds. A tree that is one leaf ([`ROOT`]) has no box.
#[inline(always)]
unsafe fn leaf_rays<L: PacketLane>(
    r: &Rays<L>,
    slot: impl Fn(usize, usize) -> [f32; 6],
    from: u32,
    cull: L,
    active: u32,
) -> (L, u32) {
    if from == ROOT {
        return (L::splat(f32::NEG_INFINITY), active);
    }
    box_test(r, slot((from >> 3) as usize, (from & 7) as usize), cull, active)
}

/// The 8-wide nodes a packet walks through a mesh: the tree's own, or its quantised ones, each
/// decoded into the [`WideNode`] the packet tests read as the walk reaches it. The walks are
/// generic over it: each form gets its own loop, chosen once per mesh, not per node (the same
/// speed on the dragons within the machine's noise, AVX2).
trait PacketNodes {
    type Node<'a>: std::ops::Deref<Target = WideNode<8>>
    where
        Self: 'a;
    /// Where the walk starts: node 0, or the root leaf (or `EMPTY`) of a tree without nodes.
    fn start(&self) -> u32;
    /// Node `i` (below the node count: the walks reach only children of validated nodes).
    unsafe fn node(&self, i: u32) -> Self::Node<'_>;
    /// Slot `k`'s box of node `i`, as the node's box test reads it.
    fn slot(&self, i: usize, k: usize) -> [f32; 6];
}

impl PacketNodes for super::wide::WideBvh<8> {
    type Node<'a> = &'a WideNode<8>;

    #[inline(always)]
    fn start(&self) -> u32 {
        if self.nodes.is_empty() {
            self.root_leaf
        } else {
            0
        }
    }

    #[inline(always)]
    unsafe fn node(&self, i: u32) -> &WideNode<8> {
        &self.nodes[i as usize]
    }

    #[inline(always)]
    fn slot(&self, i: usize, k: usize) -> [f32; 6] {
        self.nodes[i].slot(k)
    }
}

impl PacketNodes for super::quant::QuantBvh {
    type Node<'a> = super::wide::Owned<WideNode<8>>;

    #[inline(always)]
    fn start(&self) -> u32 {
        if self.nodes.is_empty() {
            self.root_leaf
        } else {
            0
        }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn node(&self, i: u32) -> super::wide::Owned<WideNode<8>> {
        super::wide::Owned(super::quant::qdecode_avx2!(&self.nodes[i as usize]))
    }

    #[inline(always)]
    fn slot(&self, i: usize, k: usize) -> [f32; 6] {
        self.nodes[i].slot(k)
    }
}

/// Closest hits for the rays `active` of the packet through one mesh's 8-wide BVH, in object
/// space (occlusion takes `mesh_packet_any`); `near`: where each ray entered the instance's
/// box. A leaf's triangles meet only the rays that enter its box, and where those are few,
/// each of them meets its eight triangles at once ([`block_few`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn mesh_packet<L: Lanes, T: PacketNodes>(
    bvh: &MeshBvh,
    tree: &T,
    pk: &L::Packet,
    inst: u32,
    best: &mut Best<L::Lane>,
    active: u32,
    near: L::Lane,
    tests: &mut u64,
) {
    let mut stack: Stack<Item> = Stack::new();
    let mut cur = tree.start();
    let mut from = ROOT;
    let mut cull = best.cull();
    // The farthest a popped node may begin: changes only where a leaf changes `best`.
    let mut limit = cull.max_in(active);
    let mut dist = [0f32; 8];
    loop {
        if cur == EMPTY {
            break;
        }
        if cur & LEAF_BIT == 0 {
            let node = tree.node(cur);
            let node = &*node;
            let mask = L::node::<false>(pk, node, cull, limit, active, &mut dist);
            if mask != 0 {
                (cur, from) = descend::<false>(node, cur, mask, &dist, &mut stack);
                continue;
            }
        } else {
            let (entry, here) = leaf_rays(L::rays(pk), |i, k| tree.slot(i, k), from, cull, active);
            if here != 0 {
                let entry = entry.max(near);
                let range = super::mesh::leaf_blocks(cur);
                let first = range.start;
                let mut scratch = std::mem::MaybeUninit::uninit();
                for (j, i) in range.enumerate() {
                    let b = bvh.leaves.get(i, &mut scratch);
                    let at = place(first + j, 0);
                    if here.count_ones() <= L::FEW_LEAF {
                        let tris = block_tris(b);
                        *tests += (tris.count_ones() * here.count_ones()) as u64;
                        block_few::<_, false>(L::full(pk), b, at, tris, inst, best, here, entry);
                        continue;
                    }
                    for l in 0..LANES {
                        if b.prim[l] == u32::MAX {
                            break;
                        }
                        *tests += here.count_ones() as u64;
                        tri_vs_packet(L::rays(pk), b, at, l, inst, best, here, entry);
                    }
                }
                cull = best.cull();
                limit = cull.max_in(active);
            }
        }
        match pop_within(&mut stack, limit) {
            Some(c) => (cur, from) = c,
            None => break,
        }
    }
}

/// The triangles of block `b` as a lane mask (padding, `u32::MAX`, only at its end).
#[inline(always)]
fn block_tris(b: &TriBlock) -> u32 {
    (0..LANES).take_while(|&l| b.prim[l] != u32::MAX).fold(0u32, |m, l| m | 1 << l)
}

/// Occlusion for the packet through one mesh's 8-wide BVH: as `mesh_packet`, but every node
/// on the stack carries the rays that entered its box, and only those (less the ones found
/// occluded since) test its children and triangles. Rays that part ways stop costing each
/// other work below the node where they did. Returns the rays not occluded.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn mesh_packet_any<L: Lanes, T: PacketNodes>(
    bvh: &MeshBvh,
    tree: &T,
    pk: &L::Packet,
    inst: u32,
    best: &mut Best<L::Lane>,
    mut active: u32,
    near: L::Lane,
    tests: &mut u64,
) -> u32 {
    // (node, the rays that entered it, where it hangs).
    let mut stack: Stack<(u32, u32, u32)> = Stack::new();
    let mut cur = tree.start();
    let mut from = ROOT;
    let mut here = active;
    // No cull limit changes: a ray that finds an occluder leaves the packet.
    let cull = best.cull();
    let limit = cull.max_in(active);
    let mut lanes = [0u32; 8];
    loop {
        if cur != EMPTY && here != 0 {
            if cur & LEAF_BIT == 0 {
                let node = tree.node(cur);
                let node = &*node;
                let mut mask =
                    frustum_then_rays_lanes(L::full(pk), node, cull, limit, here, L::FEW_NODE, &mut lanes);
                if mask != 0 {
                    let k = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    while mask != 0 {
                        let j = mask.trailing_zeros() as usize;
                        mask &= mask - 1;
                        stack.push((node.child[j], lanes[j], cur << 3 | j as u32));
                    }
                    (from, cur, here) = (cur << 3 | k as u32, node.child[k], lanes[k]);
                    continue;
                }
            } else {
                let (entry, entered) = leaf_rays(L::rays(pk), |i, k| tree.slot(i, k), from, cull, here);
                here = entered;
                let entry = entry.max(near);
                let range = super::mesh::leaf_blocks(cur);
                let first = range.start;
                let mut scratch = std::mem::MaybeUninit::uninit();
                'leaf: for (j, i) in range.enumerate() {
                    if here == 0 {
                        break 'leaf;
                    }
                    let b = bvh.leaves.get(i, &mut scratch);
                    let at = place(first + j, 0);
                    if here.count_ones() <= L::FEW_LEAF {
                        let tris = block_tris(b);
                        *tests += (tris.count_ones() * here.count_ones()) as u64;
                        let h = block_few::<_, true>(L::full(pk), b, at, tris, inst, best, here, entry);
                        active &= !h;
                        here &= !h;
                        continue;
                    }
                    for l in 0..LANES {
                        if b.prim[l] == u32::MAX {
                            break;
                        }
                        *tests += here.count_ones() as u64;
                        let h = tri_vs_packet(L::rays(pk), b, at, l, inst, best, here, entry);
                        if h != 0 {
                            active &= !h;
                            here &= !h;
                            if here == 0 {
                                break 'leaf;
                            }
                        }
                    }
                }
                if active == 0 {
                    break;
                }
            }
        }
        match stack.pop() {
            Some((c, m, f)) => {
                (cur, from) = (c, f);
                here = m & active;
            }
            None => break,
        }
    }
    active
}

/// Instances that this many rays of a packet or fewer enter are walked by each of those rays
/// alone (`rays_alone`): a packet's setup and its frustum would cost them more than they
/// share (the island at scale 1, where a pixel's beam crosses many instances that few of its
/// samples enter).
const FEW_INSTANCE: u32 = 2;

/// How much wider than its mesh's leaves (`leaf`, `MeshBvh::leaf_size`) a packet's beam may be
/// where it enters an instance and still walk the mesh as one: beyond it the rays part ways
/// among the leaves, and each walks the mesh alone (`rays_alone`; the island at scale 1,
/// where a pixel's samples reach leaves and grasses smaller than the pixel, was twice as slow
/// in packets as ray by ray). For closest-hit packets whose rays are [`NARROW`] together, and on
/// AVX2 for all of them (`Lanes::BEAM_WIDE`); occlusion packets have `Lanes::BEAM_LEAF_ANY`
/// and `Lanes::BEAM_WIDE_ANY`. Four leaves (AMD EPYC, AVX2, `coray trace --threads 2` against
/// one leaf): the Stanford dragon's 1-spp camera rays on two instances 16.5 -> 22.7 M rays/s,
/// its 1-spp shadow rays on one 7.1 -> 8.2; 16 spp and three instances within noise; the
/// island's renders within 3% (scale 1) or faster (scale 0.1). Images are the same either way.
pub(super) const BEAM_LEAF: f32 = 4.0;

/// Whether the beam of the rays `lanes` (object space: origins `o`, directions `d`) is wider
/// than `narrow` leaves (rays [`NARROW`] together) or `wide` leaves (the others) where they
/// enter the instance's box (`near`): the spread of their directions times the farthest entry
/// distance, plus the spread of their origins.
#[inline(always)]
unsafe fn wider_than<L: PacketLane>(
    o: &[[f32; 16]; 3],
    d: &[[f32; 16]; 3],
    lanes: u32,
    near: L,
    leaf: f32,
    (beam_narrow, beam_wide): (f32, f32),
) -> bool {
    // Lane by lane in the registers, one reduction each at the end (a loop over the rays and
    // axes was a thirteenth of the 16-spp camera rays' packet time). `maxps(new, so_far)`
    // passes over a NaN difference as `f32::max` does (a direction that overflowed in the
    // instance's space), so the choice is the one a loop over the rays makes.
    debug_assert!(lanes != 0, "a beam of no rays");
    let k = lanes.trailing_zeros() as usize;
    let (mut dir, mut orig) = (L::splat(0.0), L::splat(0.0));
    for a in 0..3 {
        dir = L::load(&d[a]).sub(L::splat(d[a][k])).abs().max(dir);
        orig = L::load(&o[a]).sub(L::splat(o[a][k])).abs().max(orig);
    }
    let (dir, orig) = (dir.max_in(lanes), orig.max_in(lanes));
    // `narrow`'s test for these rays' packet (the same first ray), without `Packet::narrow`'s
    // frustum condition: rays that close whose direction signs differ keep the narrow beam.
    // (Only the speed depends on the choice.)
    let first = [d[0][k], d[1][k], d[2][k]];
    let beam = if within_narrow(dir.max(orig), first) { beam_narrow } else { beam_wide };
    dir * near.max_in(lanes).max(0.0) + orig > beam * leaf
}

/// The rays `lanes` (object space: `od`, the origins and directions), each alone through the
/// mesh's BVH as a single ray goes (`MeshBvh::intersect_in`, from where it entered the
/// instance's box, `near`), their hits kept in `best` under (t, instance, triangle). Returns
/// the rays whose best hit this is now (with `ANY`: those occluded).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn rays_alone<L: PacketLane, const ANY: bool>(
    bvh: &MeshBvh,
    od: [&[[f32; 16]; 3]; 2],
    tmin: &[f32; 16],
    inst: u32,
    best: &mut Best<L>,
    lanes: u32,
    near: L,
    tests: &mut u64,
) -> u32 {
    let mut ne = [0f32; 16];
    near.store(&mut ne);
    let mut lanes_best = best.lanes();
    let (o, d) = (od[0], od[1]);
    let (mut hit, mut m) = (0u32, lanes);
    while m != 0 {
        let r = m.trailing_zeros() as usize;
        m &= m - 1;
        let ray = coray_geom::Ray {
            origin: coray_geom::Vec3::new(o[0][r], o[1][r], o[2][r]),
            dir: coray_geom::Vec3::new(d[0][r], d[1][r], d[2][r]),
            tmin: tmin[r],
            tmax: lanes_best.t[r],
        };
        let Some((h, stored, prim)) = bvh.intersect_in::<ANY>(&ray, ne[r], tests) else {
            continue;
        };
        if ANY || lanes_best.offer(r, h.t, inst, prim) {
            best.set_lane(r, (h.t, h.u, h.v), inst, prim, stored);
            hit |= 1 << r;
        }
    }
    hit
}

/// Closest hits (or with `ANY`, whether anything is hit) for up to `L::N` rays, through the
/// instance BVH and the 8-wide mesh BVHs: the traversal every packet width shares.
#[inline(always)]
pub(super) unsafe fn trace<L: Lanes, const ANY: bool>(
    scene: &Scene,
    ib: &super::InstanceBvh,
    rays: &PacketRays,
    out: &mut PacketHits,
    tests: &mut u64,
) {
    let mut active = rays.active & ((1u32 << L::N) - 1);
    if active == 0 {
        *out = PacketHits::MISS;
        return;
    }
    let tree = &ib.tree;
    let (o, d, tmin, tmax) = (&rays.o, &rays.d, &rays.tmin, &rays.tmax);
    let mut best = Best::<L::Lane>::new(tmax);
    if tree.nodes.is_empty() {
        // No instance, or one leaf, whose instances every ray meets without a box test (as a
        // single ray does): no packet in world space to make (its frustum and reciprocals were
        // a tenth of one dragon's 1-spp camera rays).
        if tree.root_leaf != EMPTY {
            let near = L::Lane::splat(f32::NEG_INFINITY);
            leaf::<L, ANY>(scene, ib, tree.root_leaf, [o, d], tmin, &mut best, active, near, tests);
        }
        best.write(out);
        return;
    }
    let world = L::packet(o, d, tmin, active);
    let mut stack: Stack<Item> = Stack::new();
    let mut cur = 0;
    let mut from = ROOT;
    let mut dist = [0f32; 8];
    // As in `mesh_packet`: the cull limits change only where an instance's mesh changes `best`.
    let mut cull = best.cull();
    let mut limit = cull.max_in(active);
    loop {
        if cur == EMPTY {
            break;
        }
        if cur & LEAF_BIT == 0 {
            let quantised;
            let node = match &ib.decoded {
                Some(d) => &d[cur as usize],
                None => {
                    quantised = super::quant::qdecode_avx2!(&tree.nodes[cur as usize]);
                    &quantised
                }
            };
            let mask = L::node::<ANY>(&world, node, cull, limit, active, &mut dist);
            if mask != 0 {
                (cur, from) = descend::<ANY>(node, cur, mask, &dist, &mut stack);
                continue;
            }
        } else {
            // The rays that enter the leaf's box (its instance's, or a compact tree's union of
            // its instances'), each by its own test.
            let (near, entered) = match &ib.decoded {
                Some(d) => leaf_rays(L::rays(&world), |i, k| d[i].slot(k), from, cull, active),
                None => leaf_rays(L::rays(&world), |i, k| tree.nodes[i].slot(k), from, cull, active),
            };
            if entered != 0 {
                let open = leaf::<L, ANY>(scene, ib, cur, [o, d], tmin, &mut best, entered, near, tests);
                if ANY {
                    active &= !entered | open;
                    if active == 0 {
                        break;
                    }
                }
                cull = best.cull();
                limit = cull.max_in(active);
            }
        }
        match pop_within(&mut stack, limit) {
            Some(c) => (cur, from) = c,
            None => break,
        }
    }
    best.write(out);
}

/// The rays `entered` through the instances of the leaf `payload` names, in turn ([`instance`]
/// of each, all from the leaf box's entry `near`). Returns (with `ANY`) the rays of `entered`
/// still looking for an occluder.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn leaf<L: Lanes, const ANY: bool>(
    scene: &Scene,
    ib: &super::InstanceBvh,
    payload: u32,
    od: [&[[f32; 16]; 3]; 2],
    tmin: &[f32; 16],
    best: &mut Best<L::Lane>,
    entered: u32,
    near: L::Lane,
    tests: &mut u64,
) -> u32 {
    let mut open = entered;
    for ii in ib.leaf_instances(payload) {
        let left = instance::<L, ANY>(scene, ii, od, tmin, best, open, near, tests);
        if ANY {
            open = left;
            if open == 0 {
                break;
            }
        }
    }
    open
}

/// The rays `entered` (world space: origins and directions `od`, `tmin`) through instance
/// `ii`'s mesh, in a packet or each alone, their hits kept in `best`; `near`: where each
/// entered the instance's box (or its leaf's). Returns (with `ANY`) the rays of `entered` still looking for
/// an occluder.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn instance<L: Lanes, const ANY: bool>(
    scene: &Scene,
    ii: u32,
    od: [&[[f32; 16]; 3]; 2],
    tmin: &[f32; 16],
    best: &mut Best<L::Lane>,
    entered: u32,
    near: L::Lane,
    tests: &mut u64,
) -> u32 {
    let (o, d) = (od[0], od[1]);
    let inst = &scene.instances[ii as usize];
    let mesh = &scene.meshes[inst.mesh as usize];
    // The packet in object space: the same operations as `Transform::apply_ray`.
    let f = inst.object_from_world.rows;
    // Axis by axis over the walk's lanes (eight or sixteen; an eight-lane walk reads no
    // others), so that the loops vectorise.
    let mut oo = [[0f32; 16]; 3];
    let mut dd = [[0f32; 16]; 3];
    for a in 0..3 {
        for k in 0..L::N {
            oo[a][k] = f[a][0] * o[0][k] + f[a][1] * o[1][k] + f[a][2] * o[2][k] + f[a][3];
            dd[a][k] = f[a][0] * d[0][k] + f[a][1] * d[1][k] + f[a][2] * d[2][k];
        }
    }
    // Every mesh has a BVH where a packet path exists (`packet_size`; a context made for the
    // scene as it is, `TraceCtx::new`).
    let bvh = mesh.bvh.as_ref().expect("a mesh BVH (packet_size)");
    // The packet walks read the 8-wide tree; a 4-wide one (not on this path unless the scene
    // changed under its context) goes ray by ray, which reads whichever the mesh has.
    let alone = bvh.width != super::Width::W8
        || entered.count_ones() <= FEW_INSTANCE
        || wider_than(
            &oo,
            &dd,
            entered,
            near,
            bvh.leaf_size,
            if ANY { (L::BEAM_LEAF_ANY, L::BEAM_WIDE_ANY) } else { (BEAM_LEAF, L::BEAM_WIDE) },
        );
    if alone {
        entered & !rays_alone::<L::Lane, ANY>(bvh, [&oo, &dd], tmin, ii, best, entered, near, tests)
    } else {
        let local = L::packet(&oo, &dd, tmin, entered);
        match (&bvh.quant8, ANY) {
            (Some(q), true) => mesh_packet_any::<L, _>(bvh, q, &local, ii, best, entered, near, tests),
            (None, true) => mesh_packet_any::<L, _>(bvh, &bvh.nodes8, &local, ii, best, entered, near, tests),
            (Some(q), false) => {
                mesh_packet::<L, _>(bvh, q, &local, ii, best, entered, near, tests);
                entered
            }
            (None, false) => {
                mesh_packet::<L, _>(bvh, &bvh.nodes8, &local, ii, best, entered, near, tests);
                entered
            }
        }
    }
}

/// The most rays [`trace_packet`] takes at once on this processor for this scene: 16 with
/// AVX2 (in one AVX-512 register where it runs, else in two AVX2 halves), 0 where there is no
/// packet path (a grid tier, or no AVX2). Sixteen in two halves against eight (AMD EPYC, AVX2,
/// the Stanford dragon, `coray trace`, medians of 5 alternating): 1.28 times the camera rays per
/// second at 16 spp (a pixel's samples share each node's frustum test). Sixteen rays that are
/// not [`NARROW`] together go as two packets of eight on AVX2.
pub fn packet_size(scene: &Scene) -> usize {
    if scene.instance_bvh.is_none()
        || !super::wide::avx2_level()
        || scene.meshes.iter().any(|m| m.bvh.as_ref().is_none_or(|b| b.width != Width::W8))
    {
        0
    } else {
        super::packet16::PACKET16
    }
}

/// Closest hits (or with `ANY`, whether anything is hit) for up to [`packet_size`] rays at
/// once, through the instance BVH and the 8-wide mesh BVHs: eight or fewer as one AVX2 packet,
/// nine to sixteen as one AVX-512 packet or two AVX2 halves. `size` is [`packet_size`] of
/// `scene`, which the caller asked once (`TraceCtx::new`, whose context holds for the scene as
/// it was then). `None` when there is no packet path for that many rays (`size`; always
/// without AVX2, whatever `size` says), or the rays are parallel from spread origins
/// ([`PacketRays::apart_and_parallel`]): then trace them ray by ray.
#[inline]
pub fn trace_packet<const ANY: bool>(
    scene: &Scene,
    size: usize,
    rays: &PacketRays,
    out: &mut PacketHits,
    tests: &mut u64,
) -> Option<()> {
    debug_assert_eq!(size, packet_size(scene));
    let ib = scene.instance_bvh.as_ref()?;
    // The AVX2 level is asked again (once per process, then a load): the paths below need it
    // whatever the caller's `size`.
    if rays.len > size || !super::wide::avx2_level() || rays.apart_and_parallel(NARROW) {
        return None;
    }
    if rays.len > PACKET && super::packet16::available() {
        // SAFETY: AVX-512F, AVX2 and the bit-manipulation set run (`packet16::available`).
        unsafe { super::packet16::trace_packet16::<ANY>(scene, ib, rays, out, tests) };
    } else if rays.len > PACKET {
        // SAFETY: AVX2 and the bit-manipulation set run (`avx2_level`, checked above).
        unsafe {
            if rays.is_narrow_avx2(NARROW) {
                trace_packet_avx2::<M256x2, ANY>(scene, ib, rays, out, tests);
            } else {
                // Sixteen rays that part ways (a row of pixels, shadow rays of different points)
                // as two packets of eight: in sixteen, each would pay for the nodes the other
                // half enters. The first is the packet itself (a walk of eight lanes reads
                // lanes 0 to 7 and `active`'s low eight bits alone).
                let mut upper = PacketHits::MISS;
                trace_packet_avx2::<__m256, ANY>(scene, ib, rays, out, tests);
                trace_packet_avx2::<__m256, ANY>(scene, ib, &rays.upper(), &mut upper, tests);
                out.set_upper(&upper);
            }
        }
    } else {
        // SAFETY: AVX2 and the bit-manipulation set run (`avx2_level`, checked above).
        unsafe { trace_packet_avx2::<__m256, ANY>(scene, ib, rays, out, tests) };
    }
    Some(())
}

/// The AVX2 packets' entry point, eight rays (`L = __m256`) or sixteen (`M256x2`).
#[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
unsafe fn trace_packet_avx2<L: PacketLane, const ANY: bool>(
    scene: &Scene,
    ib: &super::InstanceBvh,
    rays: &PacketRays,
    out: &mut PacketHits,
    tests: &mut u64,
) {
    trace::<Avx2<L>, ANY>(scene, ib, rays, out, tests)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bvh::wide::{own_t, BoxRay};
    use coray_geom::{Ray, Vec3};

    /// The own-box rule in a packet's lanes (eight, sixteen as two halves, sixteen AVX-512)
    /// gives each lane the single ray's bits: the distance a hit counts at and whether it
    /// counts, on slivers, far and grazing rays, directions with zero and tiny components.
    #[test]
    fn own_box_lanes_match_the_single_ray() {
        if !crate::bvh::wide::avx2_level() {
            eprintln!("own_box_lanes_match_the_single_ray: no AVX2 here");
            return;
        }
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut f = |lo: f32, hi: f32| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            lo + (hi - lo) * ((seed >> 40) as f32 / (1u64 << 24) as f32)
        };
        let (mut moved, mut missed) = (0, 0);
        for case in 0..4000 {
            let scale = [1e-3, 1.0, 1e3][case % 3];
            let a = [f(-1.0, 1.0) * scale, f(-1.0, 1.0) * scale, f(-1.0, 1.0) * scale];
            let e1 = [f(-0.1, 0.1) * scale, f(-0.1, 0.1) * scale, f(-0.1, 0.1) * scale];
            // Every fourth a sliver along the first edge.
            let e2 = if case % 4 == 0 {
                e1.map(|x| x * f(-0.5, 1.5) + f(-1e-7, 1e-7) * scale)
            } else {
                [f(-0.1, 0.1) * scale, f(-0.1, 0.1) * scale, f(-0.1, 0.1) * scale]
            };
            let mut rays = [[0f32; 7]; 16];
            let mut ts = [0f32; 16];
            for (k, r) in rays.iter_mut().enumerate() {
                let far = [1.0, 1e2, 1e4][k % 3] * scale;
                let mut d = [f(-1.0, 1.0), f(-1.0, 1.0), f(-1.0, 1.0)];
                match k % 5 {
                    0 => d[k % 3] = 0.0,
                    1 => d[(k + 1) % 3] = 1e-32,
                    _ => {}
                }
                let o = [a[0] - d[0] * far, a[1] - d[1] * far, a[2] - d[2] * far];
                *r = [o[0], o[1], o[2], d[0], d[1], d[2], if k % 7 == 0 { 0.5 } else { 0.0 }];
                // A hit near where the ray passes the corner, a little before or after.
                ts[k] = far * (1.0 + f(-3e-5, 3e-5));
            }
            let want: Vec<Option<f32>> = (0..16)
                .map(|k| {
                    let r = rays[k];
                    let ray = Ray::with_interval(
                        Vec3::new(r[0], r[1], r[2]),
                        Vec3::new(r[3], r[4], r[5]),
                        r[6],
                        f32::INFINITY,
                    );
                    own_t(&BoxRay::new(&ray), ts[k], a, e1, e2)
                })
                .collect();
            moved += want.iter().zip(&ts).filter(|(w, t)| w.is_some_and(|w| w != **t)).count();
            missed += want.iter().filter(|w| w.is_none()).count();
            let cols = |j: usize| {
                let mut x = [0f32; 16];
                for k in 0..16 {
                    x[k] = rays[k][j];
                }
                x
            };
            let (o, d, tmin) = ([cols(0), cols(1), cols(2)], [cols(3), cols(4), cols(5)], cols(6));
            // SAFETY: AVX2 checked above; AVX-512 below.
            unsafe fn lanes<L: PacketLane>(
                o: &[[f32; 16]; 3],
                d: &[[f32; 16]; 3],
                tmin: &[f32; 16],
                tri: [[f32; 3]; 3],
                ts: &[f32; 16],
            ) -> Vec<Option<f32>> {
                let r = Rays::<L>::new(o, d, tmin);
                let s = |v: [f32; 3]| [L::splat(v[0]), L::splat(v[1]), L::splat(v[2])];
                let (a, e1, e2) = (s(tri[0]), s(tri[1]), s(tri[2]));
                let (t, met) = own_t_in(&r.o, &r.inv, r.tmin, [&a, &e1, &e2], L::load(ts));
                let (mut out, bits) = ([0f32; 16], L::bits(met));
                t.store(&mut out);
                (0..L::N).map(|k| (bits >> k & 1 == 1).then_some(out[k])).collect()
            }
            let bits = |v: &[Option<f32>]| v.iter().map(|x| x.map(f32::to_bits)).collect::<Vec<_>>();
            unsafe {
                assert_eq!(
                    bits(&lanes::<__m256>(&o, &d, &tmin, [a, e1, e2], &ts)),
                    bits(&want[..8]),
                    "case {case}: eight lanes"
                );
                assert_eq!(
                    bits(&lanes::<M256x2>(&o, &d, &tmin, [a, e1, e2], &ts)),
                    bits(&want),
                    "case {case}: two halves"
                );
                if std::arch::is_x86_feature_detected!("avx512f") {
                    assert_eq!(
                        bits(&lanes::<__m512>(&o, &d, &tmin, [a, e1, e2], &ts)),
                        bits(&want),
                        "case {case}: AVX-512"
                    );
                }
            }
        }
        // The rule moved some of these hits (to their box's entry), dropped some (rays beside
        // the box) and kept the others.
        assert!(moved > 1000 && missed > 1000 && moved + missed < 48000, "{moved} moved, {missed} dropped");
    }
}
