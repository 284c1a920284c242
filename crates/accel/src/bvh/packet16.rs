//! Packets of sixteen rays, one per AVX-512 lane: the traversal of [`super::packet`] at twice
//! the width. Where eight rays share a node's eight box tests, sixteen halve the work per ray
//! again, and one pixel's 4 x 4 samples (16 samples per pixel) travel as one packet. As there,
//! every ray gets the hit it gets alone, bit for bit: the same box test, the same total order
//! of hits, Moller-Trumbore's exact sequence of IEEE operations (no fused multiply-add).

#![cfg(target_arch = "x86_64")]

use super::lane::PacketLane;
use super::mesh::{TriBlock, LANES};
use super::packet::{frustum_node, packet_node, trace, Best, Frustum, Lanes, Rays};
use super::soa::{PacketHits, PacketRays};
use super::wide::{WideNode, FAR_SCALE};
use crate::scene::Scene;
use coray_geom::mt::{moller_trumbore_in, PretestUv, SimdF32};
use std::arch::x86_64::*;

/// Rays per packet.
pub const PACKET16: usize = 16;

/// Whether this processor runs the 16-ray packets.
pub fn available() -> bool {
    static LEVEL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| super::wide::avx2_level() && std::arch::is_x86_feature_detected!("avx512f"))
}

/// The rays, and what the frustum test and the tests one ray at a time need.
#[derive(Clone, Copy)]
struct Packet {
    rays: Rays<__m512>,
    /// The packet as one frustum, where its rays allow it (see `frustum_of`).
    frustum: Option<Frustum>,
    /// The origins, directions, reciprocal directions and `tmin`, lane by lane, for tests one
    /// ray at a time (`few_lanes_node`, `block_few`).
    oa: [[f32; 16]; 3],
    da: [[f32; 16]; 3],
    inva: [[f32; 16]; 3],
    tmina: [f32; 16],
    /// Whether the frustum is narrow enough ([`NARROW`]) for its test alone to decide which
    /// children to enter, without each ray's test after it.
    narrow: bool,
}

/// The rays with what the box tests need. Inlined into the traversal (no closures here: a
/// closure would be compiled without the caller's processor features and call the intrinsics
/// instead of inlining them).
#[inline(always)]
unsafe fn make_packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Packet {
    let rays = Rays::<__m512>::new(o, d, tmin);
    let frustum = frustum_of(&rays.o, &rays.inv, rays.tmin, active);
    let narrow = frustum.is_some() && narrow(&rays.d, active);
    let (mut oa, mut da, mut inva, mut tmina) =
        ([[0f32; 16]; 3], [[0f32; 16]; 3], [[0f32; 16]; 3], [0f32; 16]);
    for a in 0..3 {
        rays.o[a].store(&mut oa[a]);
        rays.d[a].store(&mut da[a]);
        rays.inv[a].store(&mut inva[a]);
    }
    rays.tmin.store(&mut tmina);
    Packet { rays, frustum, oa, da, inva, tmina, narrow }
}

/// How far apart a packet's directions may lie, relative to their size, for the frustum test
/// to stand alone (`Packet::narrow`): about a tenth of a degree, which a pixel's samples at
/// common resolutions are within (800 pixels across 50 degrees: 0.06 degrees a pixel) and a
/// row of sixteen pixels is not.
pub const NARROW: f32 = 2e-3;

/// Whether every active ray's direction lies within [`NARROW`] of the first one's, on every
/// axis, relative to the first one's largest component.
#[inline(always)]
unsafe fn narrow(d: &[__m512; 3], active: u32) -> bool {
    let act = active as __mmask16;
    let first = _mm512_set1_epi32(active.trailing_zeros() as i32);
    let (mut spread, mut size) = (0f32, 0f32);
    for &da in d {
        let f = _mm512_permutexvar_ps(first, da);
        spread = spread.max(_mm512_mask_reduce_max_ps(act, _mm512_abs_ps(_mm512_sub_ps(da, f))));
        size = size.max(_mm512_cvtss_f32(_mm512_abs_ps(f)));
    }
    spread <= NARROW * size
}

/// The rays of `active` as one [`Frustum`], if they share their origin (bit for bit, up to the
/// sign of zero, which no subtraction from it tells apart) and on each axis the sign of their
/// reciprocal direction (never zero or NaN). Lanes outside `active` do not count, and a
/// frustum of more rays than those still active later (any-hit) stays conservative.
#[inline(always)]
unsafe fn frustum_of(o: &[__m512; 3], inv: &[__m512; 3], tmin: __m512, active: u32) -> Option<Frustum> {
    let act = active as __mmask16;
    if act == 0 {
        return None;
    }
    let first = _mm512_set1_epi32(active.trailing_zeros() as i32);
    let (mut near, mut far) = ([0usize; 3], [0usize; 3]);
    let mut f = Frustum {
        o: [_mm256_setzero_ps(); 3],
        inv_lo: [_mm256_setzero_ps(); 3],
        inv_hi: [_mm256_setzero_ps(); 3],
        tmin: _mm256_set1_ps(_mm512_mask_reduce_min_ps(act, tmin)),
        near,
        far,
    };
    for a in 0..3 {
        let oa = _mm512_permutexvar_ps(first, o[a]);
        if _mm512_mask_cmp_ps_mask(act, o[a], oa, _CMP_EQ_OQ) != act {
            return None;
        }
        let neg = _mm512_mask_cmp_ps_mask(act, inv[a], _mm512_setzero_ps(), _CMP_LT_OQ);
        if neg != 0 && neg != act {
            return None;
        }
        near[a] = 2 * a + (neg != 0) as usize;
        far[a] = 2 * a + (neg == 0) as usize;
        f.o[a] = _mm512_castps512_ps256(oa);
        f.inv_lo[a] = _mm256_set1_ps(_mm512_mask_reduce_min_ps(act, inv[a]));
        f.inv_hi[a] = _mm256_set1_ps(_mm512_mask_reduce_max_ps(act, inv[a]));
    }
    f.near = near;
    f.far = far;
    Some(f)
}

/// Rays at or below this many take [`few_lanes_node`] instead of `packet_node`.
const FEW: u32 = 4;

/// `packet_node` (occlusion) for a few rays: each ray tests all eight children at once (eight
/// lanes, as a single ray does) instead of each child being tested for all sixteen lanes.
/// Every ray gets the same values as there (the same operations on the same operands, lane
/// for lane), so the same children.
#[inline(always)]
unsafe fn few_lanes_node(
    pk: &Packet,
    n: &WideNode<8>,
    cull: __m512,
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
    _mm512_storeu_ps(ca.as_mut_ptr(), cull);
    *lanes = [0; 8];
    let mut mask = 0u32;
    let mut rays = active;
    while rays != 0 {
        let l = rays.trailing_zeros() as usize;
        rays &= rays - 1;
        let s = _mm256_set1_ps;
        let mut tnear = s(pk.tmina[l]);
        let mut tfar = s(f32::INFINITY);
        for a in 0..3 {
            let (o, inv) = (s(pk.oa[a][l]), s(pk.inva[a][l]));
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

/// Sixteen rays, one per AVX-512 lane.
struct Avx512x16;

impl Lanes for Avx512x16 {
    const N: usize = PACKET16;
    type Packet = Packet;
    type Lane = __m512;

    #[inline(always)]
    unsafe fn packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Packet {
        make_packet(o, d, tmin, active)
    }

    #[inline(always)]
    fn rays(pk: &Packet) -> &Rays<__m512> {
        &pk.rays
    }

    #[inline(always)]
    unsafe fn node<const ANY: bool>(
        pk: &Packet,
        n: &WideNode<8>,
        cull: __m512,
        limit: f32,
        active: u32,
        dist: &mut [f32; 8],
    ) -> u32 {
        // The frustum's test of all eight children at once first; each ray's own test then
        // only for the children the frustum may enter, unless the frustum is narrow (a
        // pixel's samples), when it decides alone. Alone, a frustum as wide as sixteen pixels
        // would enter every small node between its rays (1 spp on the dragon: up to twice the
        // time); followed by the rays' tests, a narrow one would mostly test again what it
        // already knows.
        let cand = match &pk.frustum {
            Some(f) => frustum_node(f, n, limit, dist),
            None => 0xff,
        };
        if pk.narrow {
            return cand;
        }
        packet_node::<__m512, ANY, false>(&pk.rays, n, cull, active, cand, dist, &mut [0; 8])
    }

    #[inline(always)]
    unsafe fn node_lanes(
        pk: &Packet,
        n: &WideNode<8>,
        cull: __m512,
        limit: f32,
        active: u32,
        lanes: &mut [u32; 8],
    ) -> u32 {
        let mut dist = [0f32; 8];
        let cand = match &pk.frustum {
            Some(f) => frustum_node(f, n, limit, &mut dist),
            None => 0xff,
        };
        if pk.narrow {
            let mut m = cand;
            while m != 0 {
                lanes[m.trailing_zeros() as usize] = active;
                m &= m - 1;
            }
            return cand;
        }
        if active.count_ones() <= FEW {
            return few_lanes_node(pk, n, cull, active, cand, lanes);
        }
        packet_node::<__m512, true, true>(&pk.rays, n, cull, active, cand, &mut dist, lanes)
    }

    #[inline(always)]
    unsafe fn block_few(
        pk: &Packet,
        b: &TriBlock,
        tris: u32,
        inst: u32,
        best: &mut Best<__m512>,
        active: u32,
    ) -> u32 {
        let s = _mm256_set1_ps;
        let ld = |x: &[[f32; LANES]; 3]| {
            [_mm256_loadu_ps(x[0].as_ptr()), _mm256_loadu_ps(x[1].as_ptr()), _mm256_loadu_ps(x[2].as_ptr())]
        };
        let (a, e1, e2) = (ld(&b.a), ld(&b.e1), ld(&b.e2));
        let mut bt = [0f32; 16];
        _mm512_storeu_ps(bt.as_mut_ptr(), best.t);
        let mut hit = 0u32;
        let mut rays = active;
        while rays != 0 {
            let r = rays.trailing_zeros() as usize;
            rays &= rays - 1;
            let o = [s(pk.oa[0][r]), s(pk.oa[1][r]), s(pk.oa[2][r])];
            let d = [s(pk.da[0][r]), s(pk.da[1][r]), s(pk.da[2][r])];
            let (tmin, tmax) = (s(pk.tmina[r]), s(bt[r]));
            let Some(c) = moller_trumbore_in::<__m256, PretestUv>(&o, &d, &a, &e1, &e2, tmin, tmax, tris)
            else {
                continue;
            };
            let (h, u, v, t) = (__m256::bits(c.ok) & tris, c.u, c.v, c.t);
            if h == 0 {
                continue;
            }
            let k = h.trailing_zeros() as usize;
            let (mut tu, mut uu, mut vu) = ([0f32; 8], [0f32; 8], [0f32; 8]);
            _mm256_storeu_ps(tu.as_mut_ptr(), t);
            _mm256_storeu_ps(uu.as_mut_ptr(), u);
            _mm256_storeu_ps(vu.as_mut_ptr(), v);
            let sp = _mm512_set1_ps;
            let si = _mm512_set1_epi32;
            let (ids, stored) = ((si(inst as i32), si(b.prim[k] as i32)), si(b.stored[k] as i32));
            best.set(1u16 << r, sp(tu[k]), sp(uu[k]), sp(vu[k]), ids.0, ids.1, stored);
            hit |= 1 << r;
        }
        hit
    }
}

/// Closest hits (or with `ANY`, whether anything is hit) for up to sixteen rays at once, by the
/// traversal the packet widths share (`packet::trace`). The caller has checked [`available`],
/// that the scene has an instance BVH and 8-wide mesh BVHs, and that `rays.len() <= 16`.
#[target_feature(enable = "avx512f,avx2,bmi1,bmi2,popcnt,lzcnt")]
pub(super) unsafe fn trace_packet16<const ANY: bool>(
    scene: &Scene,
    ib: &super::InstanceBvh,
    rays: &PacketRays,
    out: &mut PacketHits,
    tests: &mut u64,
) {
    trace::<Avx512x16, ANY>(scene, ib, rays, out, tests)
}
