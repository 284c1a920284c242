//! Packets of sixteen rays, one per AVX-512 lane: the traversal of [`super::packet`] at twice
//! the width. Where eight rays share a node's eight box tests, sixteen halve the work per ray
//! again, and one pixel's 4 x 4 samples (16 samples per pixel) travel as one packet. As there,
//! every ray gets the hit it gets alone, bit for bit: the same box test, the same total order
//! of hits, Moller-Trumbore's exact sequence of IEEE operations (no fused multiply-add).

#![cfg(target_arch = "x86_64")]

use super::mesh::TriBlock;
use super::packet::{
    block_regs, candidates, frustum_then_rays, frustum_then_rays_lanes, make_packet, ray_vs_block, trace,
    Best, Lanes, Rays,
};
use super::soa::{PacketHits, PacketRays};
use super::wide::{WideNode, FAR_SCALE};
use crate::scene::Scene;
use std::arch::x86_64::*;

/// Rays per packet.
pub const PACKET16: usize = 16;

/// Whether this processor runs the 16-ray packets.
pub fn available() -> bool {
    static LEVEL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| super::wide::avx2_level() && std::arch::is_x86_feature_detected!("avx512f"))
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

/// Sixteen rays' packet.
type Packet = super::packet::Packet<__m512>;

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
    fn full(pk: &Packet) -> &Packet {
        pk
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
        frustum_then_rays::<__m512, ANY>(pk, n, cull, limit, active, dist)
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
        if !pk.narrow && active.count_ones() <= FEW {
            let cand = candidates(pk, n, limit, &mut [0f32; 8]);
            return few_lanes_node(pk, n, cull, active, cand, lanes);
        }
        frustum_then_rays_lanes(pk, n, cull, limit, active, lanes)
    }

    #[inline(always)]
    unsafe fn block_few(
        pk: &Packet,
        b: &TriBlock,
        at: u32,
        tris: u32,
        inst: u32,
        best: &mut Best<__m512>,
        active: u32,
        entry: __m512,
    ) -> u32 {
        let tri = block_regs(b);
        let (mut bt, mut en) = ([0f32; 16], [0f32; 16]);
        _mm512_storeu_ps(bt.as_mut_ptr(), best.t);
        _mm512_storeu_ps(en.as_mut_ptr(), entry);
        let mut hit = 0u32;
        let mut rays = active;
        while rays != 0 {
            let r = rays.trailing_zeros() as usize;
            rays &= rays - 1;
            let (h, [t, u, v]) = ray_vs_block(pk, r, &tri, tris, bt[r], en[r]);
            if h != 0 {
                let k = h.trailing_zeros() as usize;
                best.set_lane(r, (t[k], u[k], v[k]), inst, b.prim[k], at + k as u32);
                hit |= 1 << r;
            }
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
