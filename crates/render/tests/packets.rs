//! The direct tracer traces in packets where the scene has a packet path (both BVH tiers on an
//! AVX2 or AVX-512 processor), its camera rays a pixel's samples or neighbouring pixels at a
//! time and its shadow rays light by light: the image is the one-ray image bit for bit, and so
//! are the ray and hit counts.

use coray_accel::Accel;
use coray_render::direct::{render, RenderOptions};
use coray_testkit::generated;

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn packets_give_the_one_ray_image() {
    // Every multisample setting (1, 4 and 16 samples per pixel); tiles of the default side and
    // of an odd one, so that packets straddle pixels and rows and the last packet is short.
    for (name, ms, tile) in [("dragons", 0, 16), ("dragons", 1, 7), ("colony", 2, 16), ("dragons", 2, 5)] {
        let dir = tempfile::tempdir().unwrap();
        let (mut scene, cam) = generated::load(name, dir.path(), 0.03, (41, 29, ms));
        scene.set_accel(Accel::BVHS);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            assert!(scene.packet_size() >= 8, "{name}: no packet path ({})", scene.packet_size());
        }
        let one =
            render(&scene, &cam, &RenderOptions { tile, packets: false, ..Default::default() }, &|_| {});
        let lit = one.image.data.chunks(3).filter(|p| p.iter().any(|&c| c > 0.0)).count();
        assert!(
            lit * 5 > one.image.data.len() / 3,
            "{name}: {lit} lit pixels: the comparison would mean little"
        );
        let packed = render(&scene, &cam, &RenderOptions { tile, ..Default::default() }, &|_| {});
        let differing =
            bits(&one.image.data).iter().zip(bits(&packed.image.data)).filter(|(a, b)| **a != *b).count();
        assert_eq!(differing, 0, "{name} multisample {ms} tile {tile}: {differing} values differ");
        for k in 0..2 {
            assert_eq!(
                (one.stats[k].rays, one.stats[k].hits),
                (packed.stats[k].rays, packed.stats[k].hits),
                "{name}: rays and hits of class {k}"
            );
        }
        assert!(
            one.stats[1].hits > 0 && one.stats[1].hits < one.stats[1].rays,
            "{name}: shadows {:?}",
            one.stats[1]
        );
    }
}
