//! Rendering on the GPU (with the `gpu` feature): the deferred tracer through the GPU
//! co-processor against the CPU one, and device mode's band loop against the direct tracer.
//! Without an adapter the tests say so and skip, except under `CI=true`, where they fail
//! ([`coray_gpu::opened_or_skip`]).
//!
//! Tolerance: WGSL does not promise a correctly rounded division, so near-ties may pick another
//! triangle and shadow rays grazing an edge may differ: at most 1 pixel in 200 may differ by
//! more than 1e-3, never a silently wrong image.
#![cfg(feature = "gpu")]

use coray_coproc::cpu::CpuCoprocessor;
use coray_formats::hdfb::FloatImage;
use coray_formats::view::read_view;
use coray_render::camera::Camera;
use coray_render::direct::RenderOptions;
use coray_render::{bands, deferred};

/// Pixels of `b` that differ from `a` by more than 1e-3 in a channel.
fn differing(a: &FloatImage, b: &FloatImage) -> usize {
    a.data
        .chunks(3)
        .zip(b.data.chunks(3))
        .filter(|(p, q)| p.iter().zip(*q).any(|(x, y)| (x - y).abs() > 1e-3))
        .count()
}

#[test]
fn deferred_render_on_the_gpu_matches_the_cpu() {
    let Some(mut g) = coray_gpu::opened_or_skip(coray_gpu::GpuCoprocessor::new()) else { return };
    let dir = tempfile::tempdir().unwrap();
    let gen = coray_gen::generate("dragons", dir.path(), 0.03, Some((40, 30, 1))).unwrap();
    let scene = coray_accel::Scene::load(&gen.scene).unwrap();
    let cam = Camera::from_view(&read_view(&gen.view).unwrap());
    let opts = RenderOptions::default();
    let mut cpu = CpuCoprocessor::new(None);
    let d = deferred::DeferredOptions { task_bytes: 256 << 10, pass_rays: 1 << 20, lanes: 2, hold: true };
    let (a, _) = deferred::render(&scene, &cam, &opts, &d, &mut cpu, &|_| {}).unwrap();
    let (b, st) = deferred::render(&scene, &cam, &opts, &d, &mut g, &|_| {}).unwrap();
    assert!(st.tasks.len() > 2);
    // The GPU held the scene's triangles: its tasks carried only rays.
    assert!(st.held_bytes > 0);
    let (n, px) = (differing(&a, &b), a.data.len() / 3);
    assert!(n * 200 <= px, "{n} of {px} pixels differ");
}

/// The direct tracer's image of `scene` through the view at `view`, and device mode's; `None`
/// where no adapter opens (outside CI).
fn direct_and_device(scene: &coray_accel::Scene, view: &std::path::Path) -> Option<(FloatImage, FloatImage)> {
    let mut dev = coray_gpu::opened_or_skip(coray_gpu::device::DeviceScene::new(scene))?;
    let cam = Camera::from_view(&read_view(view).unwrap());
    let opts = RenderOptions::default();
    let a = coray_render::direct::render(scene, &cam, &opts, &|_| {}).image;
    let b = bands::render_bands(scene, &cam, &opts, &mut dev, &|_| {}).unwrap();
    Some((a, b))
}

#[test]
fn device_mode_matches_the_direct_tracer() {
    for (name, ms) in [("dragons", 1), ("colony", 0)] {
        let dir = tempfile::tempdir().unwrap();
        let gen = coray_gen::generate(name, dir.path(), 0.03, Some((48, 36, ms))).unwrap();
        let scene = coray_accel::Scene::load(&gen.scene).unwrap();
        let Some((a, b)) = direct_and_device(&scene, &gen.view) else { return };
        let px = a.data.len() / 3;
        let lit = a.data.chunks(3).filter(|p| p.iter().sum::<f32>() > 0.0).count();
        assert!(lit * 10 > px, "{name}: the image is mostly black");
        let n = differing(&a, &b);
        eprintln!("{name}: {n} of {px} pixels differ by more than 1e-3 ({lit} lit)");
        assert!(n * 200 <= px, "{name}: {n} of {px} pixels differ");
    }
}

/// Device mode with the scene format's other lights (a spot, a directional light and an
/// environment, whose colour the missing rays show): the host shades what the GPU traced, so
/// the image is the direct tracer's, within the division tolerance above.
#[test]
fn device_mode_matches_the_direct_tracer_with_spot_directional_and_environment_lights() {
    use coray_formats::scene::{LightDef, LightKind};
    use coray_geom::Vec3;
    let dir = tempfile::tempdir().unwrap();
    let gen = coray_gen::generate("dragons", dir.path(), 0.03, Some((48, 36, 1))).unwrap();
    let mut scene = coray_accel::Scene::load(&gen.scene).unwrap();
    let (c, r) = (scene.bounds.center(), scene.bounds.extent().length());
    let colour = Vec3::new(0.8, 0.7, 0.6);
    scene.lights = vec![
        LightDef {
            kind: LightKind::Spot {
                position: c + Vec3::new(0.0, r, 0.5 * r),
                direction: Vec3::new(0.0, -1.0, -0.5),
                inner_degrees: 10.0,
                outer_degrees: 30.0,
            },
            ambient: Vec3::splat(0.02),
            diffuse: colour,
            specular: colour,
        },
        LightDef {
            kind: LightKind::Directional { direction: Vec3::new(-0.3, -1.0, -0.4) },
            ambient: Vec3::ZERO,
            diffuse: colour * 0.5,
            specular: Vec3::ZERO,
        },
        LightDef {
            kind: LightKind::Environment,
            ambient: Vec3::ZERO,
            diffuse: Vec3::splat(0.1),
            specular: Vec3::ZERO,
        },
    ];
    let Some((a, b)) = direct_and_device(&scene, &gen.view) else { return };
    let px = a.data.len() / 3;
    // Some pixels see only the environment; some are lit beyond it.
    let sky = a.data.chunks(3).filter(|p| p.iter().all(|&v| v == 0.1)).count();
    let lit = a.data.chunks(3).filter(|p| p.iter().sum::<f32>() > 0.5).count();
    assert!(sky > 0 && lit * 20 > px, "{sky} sky and {lit} lit pixels of {px}");
    let n = differing(&a, &b);
    assert!(n * 200 <= px, "{n} of {px} pixels differ");
}
