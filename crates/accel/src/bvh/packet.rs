//! Packet traversal: eight coherent rays (neighbouring camera samples) walk the instance BVH and
//! the mesh BVHs together, one ray per AVX2 lane. A node is entered when any active ray enters
//! it, so the rays share the node fetches, the decisions and the stack; each ray keeps its own
//! interval and its own closest hit under the same total order as single-ray traversal
//! ((t, instance, triangle)), and the leaf test is Moller-Trumbore's exact sequence of IEEE
//! operations, so every ray gets the hit it gets alone, bit for bit.
//!
//! A packet of sixteen whose rays share their origin and direction signs (camera rays) first
//! tests each node as one frustum, eight children at once (`Frustum`, exact by
//! monotonicity), and runs the per-ray test only on the children the frustum may enter, or
//! not at all when the rays lie within about a pixel of each other (`packet16::NARROW`).
//!
//! Occlusion packets (shadow rays, whose rays part ways soon after their origins) carry with
//! every stacked node the rays that entered its box (`mesh_packet_any`), and below a node that
//! few rays entered, each of them tests the eight children at once (`packet16`'s
//! `few_lanes_node`) and a leaf's eight triangles at once (`Lanes::block_few`), as a single ray
//! does, instead of every child and triangle being tested for all lanes (1-spp shadow rays on
//! two and three dragons: 1.2 to 1.5 times faster).

#![cfg(target_arch = "x86_64")]

use super::mesh::{MeshBvh, TriBlock, Width, LANES};
use super::soa::{PacketHits, PacketRays};
use super::wide::{push_sorted, push_unsorted, Stack, WideNode, EMPTY, FAR_SCALE, LEAF_BIT};
use crate::scene::Scene;
use std::arch::x86_64::*;

/// Rays per packet.
pub const PACKET: usize = 8;

/// Eight rays as structures of arrays, with the reciprocal directions of the box test.
#[derive(Clone, Copy)]
struct Packet {
    o: [__m256; 3],
    d: [__m256; 3],
    inv: [__m256; 3],
    tmin: __m256,
}

/// Per ray: the closest hit so far (`inst == u32::MAX`: none yet), and `tmax`, its `t`.
#[derive(Clone, Copy)]
struct Best {
    t: __m256,
    u: __m256,
    v: __m256,
    inst: __m256i,
    prim: __m256i,
    stored: __m256i,
    /// Lanes that have a hit (all ones) or not (zero).
    found: __m256,
}

#[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
unsafe fn make_packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16]) -> Packet {
    let ld = |x: &[f32; 16]| _mm256_loadu_ps(x.as_ptr());
    let tiny = _mm256_set1_ps(1e-30);
    let sign = _mm256_set1_ps(-0.0);
    let mut inv = [_mm256_setzero_ps(); 3];
    for a in 0..3 {
        // As in `BoxRay::new`: components below 1e-30 become 1e-30 with their sign.
        let v = ld(&d[a]);
        let small = _mm256_cmp_ps(_mm256_andnot_ps(sign, v), tiny, _CMP_LT_OQ);
        let v2 = _mm256_blendv_ps(v, _mm256_or_ps(tiny, _mm256_and_ps(v, sign)), small);
        inv[a] = _mm256_div_ps(_mm256_set1_ps(1.0), v2);
    }
    Packet { o: [ld(&o[0]), ld(&o[1]), ld(&o[2])], d: [ld(&d[0]), ld(&d[1]), ld(&d[2])], inv, tmin: ld(tmin) }
}

/// The smallest lane of `v` among those set in `mask` (not empty; those lanes are not NaN).
#[inline(always)]
unsafe fn min_lane(v: __m256, mask: u32) -> f32 {
    let bits: [i32; 8] = std::array::from_fn(|k| if mask >> k & 1 != 0 { -1 } else { 0 });
    let keep = _mm256_loadu_ps(bits.as_ptr() as *const f32);
    let x = _mm256_blendv_ps(_mm256_set1_ps(f32::INFINITY), v, keep);
    let x = _mm256_min_ps(x, _mm256_permute2f128_ps(x, x, 1));
    let x = _mm256_min_ps(x, _mm256_shuffle_ps(x, x, 0b01_00_11_10));
    let x = _mm256_min_ps(x, _mm256_shuffle_ps(x, x, 0b10_11_00_01));
    _mm256_cvtss_f32(x)
}

/// Child `$k` of `$n` (not `EMPTY`) against every lane: each ray's entry distance, and the
/// rays of `$active` that enter it before their cull limit.
macro_rules! child_test8 {
    ($pk:expr, $n:expr, $k:expr, $cull:expr, $active:expr) => {{
        let (pk, n, k): (&Packet, &WideNode<8>, usize) = ($pk, $n, $k);
        let s = |row: usize| _mm256_set1_ps(n.b[row][k]);
        let mut tnear = pk.tmin;
        let mut tfar = _mm256_set1_ps(f32::INFINITY);
        for a in 0..3 {
            let t0 = _mm256_mul_ps(_mm256_sub_ps(s(2 * a), pk.o[a]), pk.inv[a]);
            let t1 = _mm256_mul_ps(_mm256_sub_ps(s(2 * a + 1), pk.o[a]), pk.inv[a]);
            tnear = _mm256_max_ps(_mm256_min_ps(t0, t1), tnear);
            tfar = _mm256_min_ps(_mm256_max_ps(t0, t1), tfar);
        }
        let tfar = _mm256_min_ps(_mm256_mul_ps(tfar, _mm256_set1_ps(FAR_SCALE)), $cull);
        (tnear, (_mm256_movemask_ps(_mm256_cmp_ps(tnear, tfar, _CMP_LE_OQ)) as u32) & $active)
    }};
}

/// Which of the `W = 8` children of `n` some active ray enters before its cull limit, as a bit
/// mask; for each child entered, `|k, tnear, m|` records what the caller keeps: the nearest
/// entry distance of the rays `m` that enter it (the stack orders by it, and a popped child is
/// skipped only when it lies beyond every active ray's cull limit: the distance of the first
/// such ray instead could skip a child that another ray enters nearer), or for occlusion the
/// rays themselves.
macro_rules! packet_node {
    ($pk:expr, $n:expr, $cull:expr, $active:expr, |$k:ident, $tnear:ident, $m:ident| $record:expr) => {{
        let n: &WideNode<8> = $n;
        let mut mask = 0u32;
        for k in 0..8 {
            if n.child[k] == EMPTY {
                continue;
            }
            let (tnear, m) = child_test8!($pk, n, k, $cull, $active);
            if m != 0 {
                mask |= 1 << k;
                let ($k, $tnear, $m) = (k, tnear, m);
                $record;
            }
        }
        mask
    }};
}

/// A packet whose rays share their origin and, on each axis, the sign of their direction (a
/// pixel's samples or a row of pixels from a pinhole camera), bounded as one frustum for the
/// node test: per axis the origin and the smallest and largest reciprocal direction over the
/// rays, the near and far plane rows that sign selects, and the smallest `tmin`.
#[derive(Clone, Copy)]
pub(super) struct Frustum {
    pub o: [__m256; 3],
    pub inv_lo: [__m256; 3],
    pub inv_hi: [__m256; 3],
    pub tmin: __m256,
    pub near: [usize; 3],
    pub far: [usize; 3],
}

/// The children of `n` that some ray of the frustum may enter before `limit` (the largest
/// cull limit of its rays), with eight lanes for eight children at once instead of one test
/// per child; the distances are the frustum's entry distances.
///
/// Conservative by monotonicity, with no extra margin: the rays share `o`, so `b - o` is the
/// very value each ray's own test (`packet_node`) computes, and rounding is monotonic, so
/// `(b - o) * inv` over the rays ranges exactly between its values at the smallest and the
/// largest `inv`; per axis the frustum's entry is the least of the rays' entries on the plane
/// their sign makes near, its exit the greatest of their exits, so whenever one ray's interval
/// is not empty, neither is the frustum's. Unused slots (`EMPTY`) are masked out.
#[inline(always)]
pub(super) unsafe fn frustum_node(f: &Frustum, n: &WideNode<8>, limit: f32, dist: &mut [f32; 8]) -> u32 {
    let row = |r: usize| _mm256_loadu_ps(n.b[r].as_ptr());
    let mut tnear = f.tmin;
    let mut tfar = _mm256_set1_ps(f32::INFINITY);
    for a in 0..3 {
        let dn = _mm256_sub_ps(row(f.near[a]), f.o[a]);
        let df = _mm256_sub_ps(row(f.far[a]), f.o[a]);
        let (n0, n1) = (_mm256_mul_ps(dn, f.inv_lo[a]), _mm256_mul_ps(dn, f.inv_hi[a]));
        let (f0, f1) = (_mm256_mul_ps(df, f.inv_lo[a]), _mm256_mul_ps(df, f.inv_hi[a]));
        tnear = _mm256_max_ps(_mm256_min_ps(n0, n1), tnear);
        tfar = _mm256_min_ps(_mm256_max_ps(f0, f1), tfar);
    }
    let tfar = _mm256_min_ps(_mm256_mul_ps(tfar, _mm256_set1_ps(FAR_SCALE)), _mm256_set1_ps(limit));
    let hit = _mm256_movemask_ps(_mm256_cmp_ps(tnear, tfar, _CMP_LE_OQ)) as u32;
    let child = _mm256_loadu_si256(n.child.as_ptr() as *const __m256i);
    let unused =
        _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(child, _mm256_set1_epi32(-1)))) as u32;
    _mm256_storeu_ps(dist.as_mut_ptr(), tnear);
    hit & !unused & 0xff
}

/// The largest cull limit over the active lanes (a popped node beyond it is skipped).
#[inline(always)]
unsafe fn max_cull(cull: __m256, active: u32) -> f32 {
    let mut c = [0f32; 8];
    _mm256_storeu_ps(c.as_mut_ptr(), cull);
    let mut m = f32::NEG_INFINITY;
    for (k, &v) in c.iter().enumerate() {
        if active >> k & 1 != 0 && v > m {
            m = v;
        }
    }
    m
}

#[inline(always)]
unsafe fn cull_of(t: __m256) -> __m256 {
    // cull_limit, lane by lane: t + |t| 1e-5.
    _mm256_add_ps(t, _mm256_mul_ps(_mm256_andnot_ps(_mm256_set1_ps(-0.0), t), _mm256_set1_ps(1e-5)))
}

/// One triangle (lane `l` of block `b`) against the packet: updates the lanes whose hit comes
/// first under (t, instance, triangle). Returns the lanes that hit at all (for any-hit).
#[inline(always)]
unsafe fn tri_vs_packet(pk: &Packet, b: &TriBlock, l: usize, inst: u32, best: &mut Best, active: u32) -> u32 {
    let s = _mm256_set1_ps;
    let lane = |x: &[[f32; LANES]; 3]| [s(x[0][l]), s(x[1][l]), s(x[2][l])];
    let (hit, u, v, t) =
        super::mesh::mt8_avx2!(pk.o, pk.d, lane(&b.a), lane(&b.e1), lane(&b.e2), pk.tmin, best.t, active);
    if hit == 0 {
        return 0;
    }
    let (iv, pv) = (_mm256_set1_epi32(inst as i32), _mm256_set1_epi32(b.prim[l] as i32));
    // Ids are below 2^31, so signed comparisons order them.
    let lower = _mm256_or_si256(
        _mm256_cmpgt_epi32(best.inst, iv),
        _mm256_and_si256(_mm256_cmpeq_epi32(best.inst, iv), _mm256_cmpgt_epi32(best.prim, pv)),
    );
    // Among the hits (t <= best t): strictly closer, the first, or a tie won by the ids.
    let replace = _mm256_or_ps(
        _mm256_or_ps(
            _mm256_cmp_ps(t, best.t, _CMP_LT_OQ),
            _mm256_xor_ps(best.found, _mm256_castsi256_ps(_mm256_set1_epi32(-1))),
        ),
        _mm256_castsi256_ps(lower),
    );
    let rm = (_mm256_movemask_ps(replace) as u32) & hit;
    if rm != 0 {
        let bits: [i32; 8] = std::array::from_fn(|k| if rm >> k & 1 != 0 { -1 } else { 0 });
        let r = _mm256_loadu_ps(bits.as_ptr() as *const f32);
        let ri = _mm256_castps_si256(r);
        best.t = _mm256_blendv_ps(best.t, t, r);
        best.u = _mm256_blendv_ps(best.u, u, r);
        best.v = _mm256_blendv_ps(best.v, v, r);
        let bl = |a: __m256i, b: __m256i| {
            _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(a), _mm256_castsi256_ps(b), r))
        };
        best.inst = bl(best.inst, iv);
        best.prim = bl(best.prim, pv);
        best.stored = bl(best.stored, _mm256_set1_epi32(b.stored[l] as i32));
        best.found = _mm256_or_ps(best.found, _mm256_castsi256_ps(ri));
    }
    hit
}

/// The SIMD parts of one packet width, for the traversal all widths share ([`trace`]): eight
/// rays on AVX2 ([`Avx2x8`]) or sixteen on AVX-512 (`packet16::Avx512x16`). Rays come in and go
/// out as arrays of 16 lanes, of which the first [`Lanes::N`] are used.
///
/// # Safety
///
/// Every method needs the processor features of its width; callers reach them only through a
/// `#[target_feature]` entry point that the caller of that checked.
pub(super) trait Lanes {
    /// Rays per packet (at most 16).
    const N: usize;
    /// The rays, with what the box test needs.
    type Packet;
    /// Per ray, the closest hit so far.
    type Best;
    /// One `f32` per ray.
    type Lane: Copy;
    /// `active`: the lanes that take part (the packet may prepare for those alone).
    unsafe fn packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Self::Packet;
    /// No hit yet, each ray's interval ending at `tmax`.
    unsafe fn best(tmax: &[f32; 16]) -> Self::Best;
    /// Per ray, the distance beyond which a box is culled (`wide::cull_limit` of its best `t`).
    unsafe fn cull(best: &Self::Best) -> Self::Lane;
    /// The largest cull limit over the active rays (a popped node beyond it is skipped).
    unsafe fn max_cull(cull: Self::Lane, active: u32) -> f32;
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
    /// For occlusion: which children of `n` some ray of `active` may enter before its cull
    /// limit, as [`Lanes::node`], and per child in the mask the rays of `active` that may
    /// enter it (`lanes[k]`; never missing one that does), so that the walk below it takes
    /// only those.
    unsafe fn node_lanes(
        pk: &Self::Packet,
        n: &WideNode<8>,
        cull: Self::Lane,
        limit: f32,
        active: u32,
        lanes: &mut [u32; 8],
    ) -> u32;
    /// Triangle `l` of block `b` against the packet: updates the rays whose hit comes first
    /// under (t, instance, triangle); returns the rays that hit it at all (for any-hit).
    unsafe fn triangle(
        pk: &Self::Packet,
        b: &TriBlock,
        l: usize,
        inst: u32,
        best: &mut Self::Best,
        active: u32,
    ) -> u32;
    /// For occlusion: the triangles `tris` (a lane mask) of block `b` against the rays of
    /// `active`, which are few: each ray against the block's triangles at once, as a single ray
    /// does. Records a hit for every ray that hits one (which one does not matter) and returns
    /// those rays.
    unsafe fn block_few(
        pk: &Self::Packet,
        b: &TriBlock,
        tris: u32,
        inst: u32,
        best: &mut Self::Best,
        active: u32,
    ) -> u32;
    /// Writes the hits found, lane by lane (`L::N` lanes; a miss has `inst == u32::MAX`).
    unsafe fn hits(best: &Self::Best, out: &mut PacketHits);
}

/// Eight rays, one per AVX2 lane.
struct Avx2x8;

impl Lanes for Avx2x8 {
    const N: usize = PACKET;
    type Packet = Packet;
    type Best = Best;
    type Lane = __m256;

    #[inline(always)]
    unsafe fn packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], _: u32) -> Packet {
        make_packet(o, d, tmin)
    }

    #[inline(always)]
    unsafe fn best(tmax: &[f32; 16]) -> Best {
        Best {
            t: _mm256_loadu_ps(tmax.as_ptr()),
            u: _mm256_setzero_ps(),
            v: _mm256_setzero_ps(),
            inst: _mm256_set1_epi32(-1),
            prim: _mm256_set1_epi32(-1),
            stored: _mm256_set1_epi32(-1),
            found: _mm256_setzero_ps(),
        }
    }

    #[inline(always)]
    unsafe fn cull(best: &Best) -> __m256 {
        cull_of(best.t)
    }

    #[inline(always)]
    unsafe fn max_cull(cull: __m256, active: u32) -> f32 {
        max_cull(cull, active)
    }

    #[inline(always)]
    unsafe fn node<const ANY: bool>(
        pk: &Packet,
        n: &WideNode<8>,
        cull: __m256,
        _: f32,
        active: u32,
        dist: &mut [f32; 8],
    ) -> u32 {
        packet_node!(pk, n, cull, active, |k, tnear, m| dist[k] = min_lane(tnear, m))
    }

    #[inline(always)]
    unsafe fn node_lanes(
        pk: &Packet,
        n: &WideNode<8>,
        cull: __m256,
        _: f32,
        active: u32,
        lanes: &mut [u32; 8],
    ) -> u32 {
        packet_node!(pk, n, cull, active, |k, _tnear, m| lanes[k] = m)
    }

    #[inline(always)]
    unsafe fn triangle(pk: &Packet, b: &TriBlock, l: usize, inst: u32, best: &mut Best, active: u32) -> u32 {
        tri_vs_packet(pk, b, l, inst, best, active)
    }

    #[inline(always)]
    unsafe fn block_few(
        pk: &Packet,
        b: &TriBlock,
        tris: u32,
        inst: u32,
        best: &mut Best,
        active: u32,
    ) -> u32 {
        // Eight lanes are few already: triangle by triangle.
        let (mut hit, mut m) = (0, tris);
        while m != 0 {
            hit |= tri_vs_packet(pk, b, m.trailing_zeros() as usize, inst, best, active & !hit);
            m &= m - 1;
        }
        hit
    }

    #[inline(always)]
    unsafe fn hits(best: &Best, out: &mut PacketHits) {
        _mm256_storeu_ps(out.t.as_mut_ptr(), best.t);
        _mm256_storeu_ps(out.u.as_mut_ptr(), best.u);
        _mm256_storeu_ps(out.v.as_mut_ptr(), best.v);
        _mm256_storeu_si256(out.inst.as_mut_ptr() as *mut __m256i, best.inst);
        _mm256_storeu_si256(out.prim.as_mut_ptr() as *mut __m256i, best.prim);
        _mm256_storeu_si256(out.stored.as_mut_ptr() as *mut __m256i, best.stored);
    }
}

/// Where the walk goes from an interior node whose children `mask` (not empty) some ray
/// enters: the nearest, with the others on the stack.
#[inline(always)]
fn descend<const ANY: bool>(node: &WideNode<8>, mask: u32, dist: &[f32; 8], stack: &mut Stack) -> u32 {
    if mask & (mask - 1) == 0 {
        node.child[mask.trailing_zeros() as usize]
    } else if ANY {
        // Any occluder will do: no order, and nothing popped is skipped for its distance (the
        // cull limits of the rays still looking do not change), so none was found.
        push_unsorted(node, mask, &[f32::NEG_INFINITY; 8], stack)
    } else {
        push_sorted(node, mask, dist, stack)
    }
}

/// The next stacked node that begins within `limit`; `None` when the stack runs out.
#[inline(always)]
fn pop_within(stack: &mut Stack, limit: f32) -> Option<u32> {
    loop {
        let (c, t) = stack.pop()?;
        if t <= limit {
            return Some(c);
        }
    }
}

/// Closest hits for the packet through one mesh's 8-wide BVH, in object space (occlusion takes
/// `mesh_packet_any`).
#[inline(always)]
unsafe fn mesh_packet<L: Lanes>(
    bvh: &MeshBvh,
    pk: &L::Packet,
    inst: u32,
    best: &mut L::Best,
    active: u32,
    tests: &mut u64,
) {
    let tree = &bvh.nodes8;
    let mut stack = Stack::new();
    let mut cur = if tree.nodes.is_empty() { tree.root_leaf } else { 0 };
    let mut cull = L::cull(best);
    // The farthest a popped node may begin: changes only where a leaf changes `best`.
    let mut limit = L::max_cull(cull, active);
    let mut dist = [0f32; 8];
    loop {
        if cur == EMPTY {
            break;
        }
        if cur & LEAF_BIT == 0 {
            let node = &tree.nodes[cur as usize];
            let mask = L::node::<false>(pk, node, cull, limit, active, &mut dist);
            if mask != 0 {
                cur = descend::<false>(node, mask, &dist, &mut stack);
                continue;
            }
        } else {
            for b in &bvh.blocks[super::mesh::leaf_blocks(cur)] {
                for l in 0..LANES {
                    if b.prim[l] == u32::MAX {
                        break;
                    }
                    *tests += active.count_ones() as u64;
                    L::triangle(pk, b, l, inst, best, active);
                }
            }
            cull = L::cull(best);
            limit = L::max_cull(cull, active);
        }
        match pop_within(&mut stack, limit) {
            Some(c) => cur = c,
            None => break,
        }
    }
}

/// Occlusion for the packet through one mesh's 8-wide BVH: as `mesh_packet`, but every node
/// on the stack carries the rays that entered its box, and only those (less the ones found
/// occluded since) test its children and triangles. Rays that part ways stop costing each
/// other work below the node where they did. Returns the rays not occluded.
#[inline(always)]
unsafe fn mesh_packet_any<L: Lanes>(
    bvh: &MeshBvh,
    pk: &L::Packet,
    inst: u32,
    best: &mut L::Best,
    mut active: u32,
    tests: &mut u64,
) -> u32 {
    let tree = &bvh.nodes8;
    // (node, the rays that entered it).
    let mut stack: Stack<(u32, u32)> = Stack::new();
    let mut cur = if tree.nodes.is_empty() { tree.root_leaf } else { 0 };
    let mut here = active;
    // No cull limit changes: a ray that finds an occluder leaves the packet.
    let cull = L::cull(best);
    let limit = L::max_cull(cull, active);
    let mut lanes = [0u32; 8];
    loop {
        if cur != EMPTY && here != 0 {
            if cur & LEAF_BIT == 0 {
                let node = &tree.nodes[cur as usize];
                let mut mask = L::node_lanes(pk, node, cull, limit, here, &mut lanes);
                if mask != 0 {
                    let k = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    while mask != 0 {
                        let j = mask.trailing_zeros() as usize;
                        mask &= mask - 1;
                        stack.push((node.child[j], lanes[j]));
                    }
                    cur = node.child[k];
                    here = lanes[k];
                    continue;
                }
            } else {
                'leaf: for b in &bvh.blocks[super::mesh::leaf_blocks(cur)] {
                    if here.count_ones() <= FEW_LEAF {
                        // The block's triangles (padding, `u32::MAX`, only at its end).
                        let tris =
                            (0..LANES).take_while(|&l| b.prim[l] != u32::MAX).fold(0u32, |m, l| m | 1 << l);
                        *tests += (tris.count_ones() * here.count_ones()) as u64;
                        let h = L::block_few(pk, b, tris, inst, best, here);
                        active &= !h;
                        here &= !h;
                        if here == 0 {
                            break 'leaf;
                        }
                        continue;
                    }
                    for l in 0..LANES {
                        if b.prim[l] == u32::MAX {
                            break;
                        }
                        *tests += here.count_ones() as u64;
                        let h = L::triangle(pk, b, l, inst, best, here);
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
            Some((c, m)) => {
                cur = c;
                here = m & active;
            }
            None => break,
        }
    }
    active
}

/// Rays at or below this many meet a leaf's triangles one ray at a time, each against eight
/// triangles at once (`Lanes::block_few`), instead of one triangle at a time for all lanes.
const FEW_LEAF: u32 = 3;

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
    let (o, d, tmin, tmax) = (&rays.o, &rays.d, &rays.tmin, &rays.tmax);
    let world = L::packet(o, d, tmin, active);
    let mut best = L::best(tmax);
    let tree = &ib.tree;
    let mut stack = Stack::new();
    let mut cur = if tree.nodes.is_empty() { tree.root_leaf } else { 0 };
    let mut dist = [0f32; 8];
    // As in `mesh_packet`: the cull limits change only where an instance's mesh changes `best`.
    let mut cull = L::cull(&best);
    let mut limit = L::max_cull(cull, active);
    loop {
        if cur == EMPTY {
            break;
        }
        if cur & LEAF_BIT == 0 {
            let node = &tree.nodes[cur as usize];
            let mask = L::node::<ANY>(&world, node, cull, limit, active, &mut dist);
            if mask != 0 {
                cur = descend::<ANY>(node, mask, &dist, &mut stack);
                continue;
            }
        } else {
            let ii = cur & !LEAF_BIT;
            let inst = &scene.instances[ii as usize];
            let mesh = &scene.meshes[inst.mesh as usize];
            // The packet in object space: the same operations as `Transform::apply_ray`.
            let f = inst.object_from_world.rows_f32();
            // Axis by axis over all lanes, so that the loops vectorise.
            let mut oo = [[0f32; 16]; 3];
            let mut dd = [[0f32; 16]; 3];
            for a in 0..3 {
                for k in 0..16 {
                    oo[a][k] = f[a][0] * o[0][k] + f[a][1] * o[1][k] + f[a][2] * o[2][k] + f[a][3];
                    dd[a][k] = f[a][0] * d[0][k] + f[a][1] * d[1][k] + f[a][2] * d[2][k];
                }
            }
            let local = L::packet(&oo, &dd, tmin, active);
            let bvh = mesh.bvh.as_ref().expect("checked by trace_packet");
            if ANY {
                active = mesh_packet_any::<L>(bvh, &local, ii, &mut best, active, tests);
                if active == 0 {
                    break;
                }
            } else {
                mesh_packet::<L>(bvh, &local, ii, &mut best, active, tests);
            }
            cull = L::cull(&best);
            limit = L::max_cull(cull, active);
        }
        match pop_within(&mut stack, limit) {
            Some(c) => cur = c,
            None => break,
        }
    }
    L::hits(&best, out);
}

/// The most rays [`trace_packet`] takes at once on this processor for this scene: 16 with
/// AVX-512, 8 with AVX2, 0 where there is no packet path (a grid tier, or neither).
pub fn packet_size(scene: &Scene) -> usize {
    if scene.instance_bvh.is_none()
        || !super::wide::avx2_level()
        || scene.meshes.iter().any(|m| m.bvh.as_ref().is_none_or(|b| b.width != Width::W8))
    {
        0
    } else if super::packet16::available() {
        super::packet16::PACKET16
    } else {
        PACKET
    }
}

/// Closest hits (or with `ANY`, whether anything is hit) for up to [`packet_size`] rays at
/// once, through the instance BVH and the 8-wide mesh BVHs: eight or fewer as one AVX2 packet,
/// nine to sixteen as one AVX-512 packet. `None` when this scene or processor has no packet
/// path for that many rays (then trace ray by ray).
pub fn trace_packet<const ANY: bool>(
    scene: &Scene,
    rays: &PacketRays,
    out: &mut PacketHits,
    tests: &mut u64,
) -> Option<()> {
    let ib = scene.instance_bvh.as_ref()?;
    if rays.len > packet_size(scene) {
        return None;
    }
    if rays.len > PACKET {
        // SAFETY: packet_size is 16 only where AVX-512F, AVX2 and the bit-manipulation set run.
        unsafe { super::packet16::trace_packet16::<ANY>(scene, ib, rays, out, tests) };
    } else {
        // SAFETY: packet_size is non-zero only where AVX2 and the bit-manipulation set run.
        unsafe { trace_packet_avx2::<ANY>(scene, ib, rays, out, tests) };
    }
    Some(())
}

#[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
unsafe fn trace_packet_avx2<const ANY: bool>(
    scene: &Scene,
    ib: &super::InstanceBvh,
    rays: &PacketRays,
    out: &mut PacketHits,
    tests: &mut u64,
) {
    trace::<Avx2x8, ANY>(scene, ib, rays, out, tests)
}
