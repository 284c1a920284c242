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
    // Wider beams than on AVX2 walk the mesh as one packet: sixteen lanes gain more from a
    // shared node than eight. With the closest-hit walk's per-node rays (`mesh_packet`), side
    // by side with the build before (AMD EPYC Zen 5, AVX-512, `coray trace --threads 2`, five
    // alternating runs, medians; beams of 4 and 4 leaves there): the Stanford dragon's 1-spp
    // camera rays 1.02, 1.37 and 1.09 times as fast on one, two and three dragons, their
    // shadow rays 1.29, 1.30 and 0.98 to 1.04; 16 spp within noise (0.98 to 1.10). One
    // dragon's camera rays do not depend on the beam (its one instance has no box to enter).
    const BEAM_LEAF: f32 = 16.0;
    const BEAM_LEAF_ANY: f32 = 32.0;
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
