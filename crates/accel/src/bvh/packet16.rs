//! Packets of sixteen rays, one per AVX-512 lane: the traversal of [`super::packet`] at twice
//! the width. Where eight rays share a node's eight box tests, sixteen halve the work per ray
//! again, and one pixel's 4 x 4 samples (16 samples per pixel) travel as one packet. As there,
//! every ray gets the hit it gets alone, bit for bit: the same box test, the same total order
//! of hits, Moller-Trumbore's exact sequence of IEEE operations (no fused multiply-add).

#![cfg(target_arch = "x86_64")]

use super::packet::{frustum_then_rays, make_packet, trace, Lanes, Rays};
use super::soa::{PacketHits, PacketRays};
use super::wide::WideNode;
use crate::scene::Scene;
use std::arch::x86_64::*;

/// Rays per packet.
pub const PACKET16: usize = 16;

/// Whether this processor runs the 16-ray packets.
pub fn available() -> bool {
    static LEVEL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| super::wide::avx2_level() && std::arch::is_x86_feature_detected!("avx512f"))
}

/// Sixteen rays, one per AVX-512 lane.
struct Avx512x16;

/// Sixteen rays' packet.
type Packet = super::packet::Packet<__m512>;

impl Lanes for Avx512x16 {
    const N: usize = PACKET16;
    const FEW_NODE: u32 = 4;
    const FEW_LEAF: u32 = 3;
    const BEAM_LEAF_ANY: f32 = super::packet::BEAM_LEAF;
    // Packets whose rays are not narrow together (a row of pixels at 1 spp) walk wider
    // beams as one (`BEAM_WIDE`): sixteen lanes tested on the frustum's candidates gain more
    // from a shared node than eight. Side by side with beams of 4 and 4 leaves (AMD EPYC
    // Zen 5, AVX-512, `coray trace --threads 2`, five alternating runs, medians): the Stanford
    // dragon's 1-spp camera rays 1.24 and 1.11 times as fast on two and three dragons, their
    // shadow rays 1.27, 1.21 and 1.13 on one, two and three; 16 spp 0.98 to 1.06. (One
    // dragon's camera rays do not depend on it: its one instance has no box to enter.) Narrow
    // packets keep `BEAM_LEAF`: with 16 for them the island at scale 0.1 rendered 0.74 times
    // as fast.
    const BEAM_WIDE: f32 = 16.0;
    const BEAM_WIDE_ANY: f32 = 32.0;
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
