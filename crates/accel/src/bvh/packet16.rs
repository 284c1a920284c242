//! Packets of sixteen rays, one per AVX-512 lane: the traversal of [`super::packet`] at twice
//! the width. Where eight rays share a node's eight box tests, sixteen halve the work per ray
//! again, and one pixel's 4 x 4 samples (16 samples per pixel) travel as one packet. As there,
//! every ray gets the hit it gets alone, bit for bit: the same box test, the same total order
//! of hits, Moller-Trumbore's exact sequence of IEEE operations (no fused multiply-add).

#![cfg(target_arch = "x86_64")]

use super::mesh::{TriBlock, LANES};
use super::packet::{frustum_node, trace, Frustum, Lanes};
use super::soa::{PacketHits, PacketRays};
use super::wide::{WideNode, EMPTY, FAR_SCALE};
use crate::scene::Scene;
use std::arch::x86_64::*;

/// Rays per packet.
pub const PACKET16: usize = 16;

/// Whether this processor runs the 16-ray packets.
pub fn available() -> bool {
    static LEVEL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| super::wide::avx2_level() && std::arch::is_x86_feature_detected!("avx512f"))
}

#[derive(Clone, Copy)]
struct Packet {
    o: [__m512; 3],
    d: [__m512; 3],
    inv: [__m512; 3],
    tmin: __m512,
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

#[derive(Clone, Copy)]
struct Best {
    t: __m512,
    u: __m512,
    v: __m512,
    inst: __m512i,
    prim: __m512i,
    stored: __m512i,
    found: __mmask16,
}

/// The rays with what the box tests need. Inlined into the traversal (no closures here: a
/// closure would be compiled without the caller's processor features and call the intrinsics
/// instead of inlining them).
#[inline(always)]
unsafe fn make_packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Packet {
    let tiny = _mm512_set1_ps(1e-30);
    let mut inv = [_mm512_setzero_ps(); 3];
    let mut dv = [_mm512_setzero_ps(); 3];
    let mut ov = [_mm512_setzero_ps(); 3];
    for a in 0..3 {
        // As in `BoxRay::new`: components below 1e-30 become 1e-30 with their sign.
        let v = _mm512_loadu_ps(d[a].as_ptr());
        let small = _mm512_cmp_ps_mask(_mm512_abs_ps(v), tiny, _CMP_LT_OQ);
        let signed_tiny = _mm512_castsi512_ps(_mm512_or_si512(
            _mm512_castps_si512(tiny),
            _mm512_and_si512(_mm512_castps_si512(v), _mm512_set1_epi32(i32::MIN)),
        ));
        let v2 = _mm512_mask_blend_ps(small, v, signed_tiny);
        inv[a] = _mm512_div_ps(_mm512_set1_ps(1.0), v2);
        dv[a] = v;
        ov[a] = _mm512_loadu_ps(o[a].as_ptr());
    }
    let tmin = _mm512_loadu_ps(tmin.as_ptr());
    let frustum = frustum_of(&ov, &inv, tmin, active);
    let narrow = frustum.is_some() && narrow(&dv, active);
    let (mut oa, mut da, mut inva, mut tmina) =
        ([[0f32; 16]; 3], [[0f32; 16]; 3], [[0f32; 16]; 3], [0f32; 16]);
    for a in 0..3 {
        _mm512_storeu_ps(oa[a].as_mut_ptr(), ov[a]);
        _mm512_storeu_ps(da[a].as_mut_ptr(), dv[a]);
        _mm512_storeu_ps(inva[a].as_mut_ptr(), inv[a]);
    }
    _mm512_storeu_ps(tmina.as_mut_ptr(), tmin);
    Packet { o: ov, d: dv, inv, tmin, frustum, oa, da, inva, tmina, narrow }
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

/// Child `k` of `n` (not `EMPTY`) against every lane: each ray's entry distance, and the rays
/// of `active` that enter it before their cull limit.
#[inline(always)]
unsafe fn child_test(pk: &Packet, n: &WideNode<8>, k: usize, cull: __m512, active: u32) -> (__m512, u32) {
    let s = |row: usize| _mm512_set1_ps(n.b[row][k]);
    let mut tnear = pk.tmin;
    let mut tfar = _mm512_set1_ps(f32::INFINITY);
    for a in 0..3 {
        let t0 = _mm512_mul_ps(_mm512_sub_ps(s(2 * a), pk.o[a]), pk.inv[a]);
        let t1 = _mm512_mul_ps(_mm512_sub_ps(s(2 * a + 1), pk.o[a]), pk.inv[a]);
        tnear = _mm512_max_ps(_mm512_min_ps(t0, t1), tnear);
        tfar = _mm512_min_ps(_mm512_max_ps(t0, t1), tfar);
    }
    let tfar = _mm512_min_ps(_mm512_mul_ps(tfar, _mm512_set1_ps(FAR_SCALE)), cull);
    (tnear, _mm512_mask_cmp_ps_mask(active as __mmask16, tnear, tfar, _CMP_LE_OQ) as u32)
}

/// Which of the eight children of `cand` some active ray enters before its cull limit, and per
/// child entered either the nearest entry distance of those rays (`dist[k]`, unless `ANY`: the
/// stack orders by it, and a popped child is skipped only when it lies beyond every active
/// ray's cull limit) or, with `LANES` (occlusion), the rays that enter it (`lanes[k]`).
#[inline(always)]
unsafe fn packet_node<const ANY: bool, const LANES: bool>(
    pk: &Packet,
    n: &WideNode<8>,
    cull: __m512,
    active: u32,
    mut cand: u32,
    dist: &mut [f32; 8],
    lanes: &mut [u32; 8],
) -> u32 {
    let mut mask = 0u32;
    while cand != 0 {
        let k = cand.trailing_zeros() as usize;
        cand &= cand - 1;
        if n.child[k] == EMPTY {
            continue;
        }
        let (tnear, m) = child_test(pk, n, k, cull, active);
        if m != 0 {
            mask |= 1 << k;
            if LANES {
                lanes[k] = m;
            } else if !ANY {
                dist[k] = _mm512_mask_reduce_min_ps(m as __mmask16, tnear);
            }
        }
    }
    mask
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

/// The largest cull limit over the active lanes (`-inf` when none is).
#[inline(always)]
unsafe fn max_cull(cull: __m512, active: u32) -> f32 {
    _mm512_mask_reduce_max_ps(active as __mmask16, cull)
}

#[inline(always)]
unsafe fn cull_of(t: __m512) -> __m512 {
    // cull_limit, lane by lane: t + |t| 1e-5.
    _mm512_add_ps(t, _mm512_mul_ps(_mm512_abs_ps(t), _mm512_set1_ps(1e-5)))
}

/// Moller-Trumbore of the sixteen rays against one triangle: the operations of the AVX2 leaf
/// test (`mt8_avx2`), lane for lane. Returns the lanes of `active` that hit, and u, v, t.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn mt16(
    pk: &Packet,
    a: [f32; 3],
    e1: [f32; 3],
    e2: [f32; 3],
    tmax: __m512,
    active: u32,
) -> (u32, __m512, __m512, __m512) {
    use super::mesh::{MAY_HI, MAY_LO, MAY_TINY};
    let s = _mm512_set1_ps;
    let zero = _mm512_setzero_ps();
    let [ox, oy, oz] = pk.o;
    let [dx, dy, dz] = pk.d;
    let (ax, ay, az) = (s(a[0]), s(a[1]), s(a[2]));
    let (e1x, e1y, e1z) = (s(e1[0]), s(e1[1]), s(e1[2]));
    let (e2x, e2y, e2z) = (s(e2[0]), s(e2[1]), s(e2[2]));
    let px = _mm512_sub_ps(_mm512_mul_ps(dy, e2z), _mm512_mul_ps(dz, e2y));
    let py = _mm512_sub_ps(_mm512_mul_ps(dz, e2x), _mm512_mul_ps(dx, e2z));
    let pz = _mm512_sub_ps(_mm512_mul_ps(dx, e2y), _mm512_mul_ps(dy, e2x));
    let det =
        _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(e1x, px), _mm512_mul_ps(e1y, py)), _mm512_mul_ps(e1z, pz));
    let adet = _mm512_abs_ps(det);
    let valid =
        _mm512_cmp_ps_mask(adet, zero, _CMP_GT_OQ) & _mm512_cmp_ps_mask(adet, s(f32::INFINITY), _CMP_LT_OQ);
    let sx = _mm512_sub_ps(ox, ax);
    let sy = _mm512_sub_ps(oy, ay);
    let sz = _mm512_sub_ps(oz, az);
    let unum =
        _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(sx, px), _mm512_mul_ps(sy, py)), _mm512_mul_ps(sz, pz));
    let qx = _mm512_sub_ps(_mm512_mul_ps(sy, e1z), _mm512_mul_ps(sz, e1y));
    let qy = _mm512_sub_ps(_mm512_mul_ps(sz, e1x), _mm512_mul_ps(sx, e1z));
    let qz = _mm512_sub_ps(_mm512_mul_ps(sx, e1y), _mm512_mul_ps(sy, e1x));
    let vnum =
        _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(dx, qx), _mm512_mul_ps(dy, qy)), _mm512_mul_ps(dz, qz));
    // Before dividing: the conservative test on the unscaled u and v (see `MAY_LO`).
    let dsign = _mm512_and_si512(_mm512_castps_si512(det), _mm512_set1_epi32(i32::MIN));
    let flip = |x: __m512| _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(x), dsign));
    let (us, vs) = (flip(unum), flip(vnum));
    let lo = _mm512_mul_ps(adet, s(MAY_LO));
    let hi = _mm512_mul_ps(adet, s(MAY_HI));
    let may = (_mm512_cmp_ps_mask(us, lo, _CMP_GE_OQ)
        & _mm512_cmp_ps_mask(vs, lo, _CMP_GE_OQ)
        & _mm512_cmp_ps_mask(us, hi, _CMP_LE_OQ)
        & _mm512_cmp_ps_mask(_mm512_add_ps(us, vs), hi, _CMP_LE_OQ))
        | _mm512_cmp_ps_mask(adet, s(MAY_TINY), _CMP_LT_OQ);
    let ok = valid & may;
    if ok as u32 & active == 0 {
        return (0, zero, zero, zero);
    }
    let inv = _mm512_div_ps(s(1.0), det);
    let u = _mm512_mul_ps(unum, inv);
    let v = _mm512_mul_ps(vnum, inv);
    let (neps, one_eps) = (s(-coray_geom::EDGE_EPS), s(1.0 + coray_geom::EDGE_EPS));
    let inside = _mm512_cmp_ps_mask(u, neps, _CMP_GE_OQ)
        & _mm512_cmp_ps_mask(u, one_eps, _CMP_LE_OQ)
        & _mm512_cmp_ps_mask(v, neps, _CMP_GE_OQ)
        & _mm512_cmp_ps_mask(_mm512_add_ps(u, v), one_eps, _CMP_LE_OQ);
    let t = _mm512_mul_ps(
        _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(e2x, qx), _mm512_mul_ps(e2y, qy)), _mm512_mul_ps(e2z, qz)),
        inv,
    );
    let within = _mm512_cmp_ps_mask(t, pk.tmin, _CMP_GE_OQ) & _mm512_cmp_ps_mask(t, tmax, _CMP_LE_OQ);
    ((ok & inside & within) as u32 & active, u, v, t)
}

/// One triangle (lane `l` of block `b`) against the packet: updates the lanes whose hit comes
/// first under (t, instance, triangle). Returns the lanes that hit at all (for any-hit).
#[inline(always)]
unsafe fn tri_vs_packet(pk: &Packet, b: &TriBlock, l: usize, inst: u32, best: &mut Best, active: u32) -> u32 {
    let lane = |x: &[[f32; LANES]; 3]| [x[0][l], x[1][l], x[2][l]];
    let (hit, u, v, t) = mt16(pk, lane(&b.a), lane(&b.e1), lane(&b.e2), best.t, active);
    if hit == 0 {
        return 0;
    }
    let (iv, pv) = (_mm512_set1_epi32(inst as i32), _mm512_set1_epi32(b.prim[l] as i32));
    // Ids are below 2^31, so signed comparisons order them.
    let lower = _mm512_cmpgt_epi32_mask(best.inst, iv)
        | (_mm512_cmpeq_epi32_mask(best.inst, iv) & _mm512_cmpgt_epi32_mask(best.prim, pv));
    // Among the hits (t <= best t): strictly closer, the first, or a tie won by the ids.
    let replace = _mm512_cmp_ps_mask(t, best.t, _CMP_LT_OQ) | !best.found | lower;
    let r = replace & hit as __mmask16;
    if r != 0 {
        best.t = _mm512_mask_blend_ps(r, best.t, t);
        best.u = _mm512_mask_blend_ps(r, best.u, u);
        best.v = _mm512_mask_blend_ps(r, best.v, v);
        best.inst = _mm512_mask_blend_epi32(r, best.inst, iv);
        best.prim = _mm512_mask_blend_epi32(r, best.prim, pv);
        best.stored = _mm512_mask_blend_epi32(r, best.stored, _mm512_set1_epi32(b.stored[l] as i32));
        best.found |= r;
    }
    hit
}

/// Sixteen rays, one per AVX-512 lane.
struct Avx512x16;

impl Lanes for Avx512x16 {
    const N: usize = PACKET16;
    type Packet = Packet;
    type Best = Best;
    type Lane = __m512;

    #[inline(always)]
    unsafe fn packet(o: &[[f32; 16]; 3], d: &[[f32; 16]; 3], tmin: &[f32; 16], active: u32) -> Packet {
        make_packet(o, d, tmin, active)
    }

    #[inline(always)]
    unsafe fn best(tmax: &[f32; 16]) -> Best {
        Best {
            t: _mm512_loadu_ps(tmax.as_ptr()),
            u: _mm512_setzero_ps(),
            v: _mm512_setzero_ps(),
            inst: _mm512_set1_epi32(-1),
            prim: _mm512_set1_epi32(-1),
            stored: _mm512_set1_epi32(-1),
            found: 0,
        }
    }

    #[inline(always)]
    unsafe fn cull(best: &Best) -> __m512 {
        cull_of(best.t)
    }

    #[inline(always)]
    unsafe fn max_cull(cull: __m512, active: u32) -> f32 {
        max_cull(cull, active)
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
        packet_node::<ANY, false>(pk, n, cull, active, cand, dist, &mut [0; 8])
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
        packet_node::<true, true>(pk, n, cull, active, cand, &mut dist, lanes)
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
            let (h, u, v, t) = super::mesh::mt8_avx2!(o, d, a, e1, e2, s(pk.tmina[r]), s(bt[r]), tris);
            if h == 0 {
                continue;
            }
            let k = h.trailing_zeros() as usize;
            let (mut tu, mut uu, mut vu) = ([0f32; 8], [0f32; 8], [0f32; 8]);
            _mm256_storeu_ps(tu.as_mut_ptr(), t);
            _mm256_storeu_ps(uu.as_mut_ptr(), u);
            _mm256_storeu_ps(vu.as_mut_ptr(), v);
            let m = 1u16 << r;
            best.t = _mm512_mask_blend_ps(m, best.t, _mm512_set1_ps(tu[k]));
            best.u = _mm512_mask_blend_ps(m, best.u, _mm512_set1_ps(uu[k]));
            best.v = _mm512_mask_blend_ps(m, best.v, _mm512_set1_ps(vu[k]));
            best.inst = _mm512_mask_blend_epi32(m, best.inst, _mm512_set1_epi32(inst as i32));
            best.prim = _mm512_mask_blend_epi32(m, best.prim, _mm512_set1_epi32(b.prim[k] as i32));
            best.stored = _mm512_mask_blend_epi32(m, best.stored, _mm512_set1_epi32(b.stored[k] as i32));
            best.found |= m;
            hit |= 1 << r;
        }
        hit
    }

    #[inline(always)]
    unsafe fn hits(best: &Best, out: &mut PacketHits) {
        _mm512_storeu_ps(out.t.as_mut_ptr(), best.t);
        _mm512_storeu_ps(out.u.as_mut_ptr(), best.u);
        _mm512_storeu_ps(out.v.as_mut_ptr(), best.v);
        _mm512_storeu_si512(out.inst.as_mut_ptr() as *mut __m512i, best.inst);
        _mm512_storeu_si512(out.prim.as_mut_ptr() as *mut __m512i, best.prim);
        _mm512_storeu_si512(out.stored.as_mut_ptr() as *mut __m512i, best.stored);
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
