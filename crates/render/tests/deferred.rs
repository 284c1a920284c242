//! The deferred tracer against the direct one: the same image, bit for bit, on the generated
//! scenes at 1 and 16 samples per pixel, with several task buffer sizes, including buffers
//! smaller than one batch (which must then be split) and every CPU kernel level.

use coray_accel::Scene;
use coray_coproc::cpu::CpuCoprocessor;
use coray_coproc::kernel::Level;
use coray_coproc::protocol::Program;
use coray_formats::view::read_view;
use coray_render::camera::Camera;
use coray_render::deferred::{self, DeferredOptions, DeferredStats};
use coray_render::direct::{render, RenderOptions};

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn check(name: &str, detail: f32, size: (u32, u32), ms: u32, configs: &[(usize, usize, Option<Level>)]) {
    let dir = tempfile::tempdir().unwrap();
    let g = coray_gen::generate(name, dir.path(), detail, Some((size.0, size.1, ms))).unwrap();
    let scene = Scene::load(&g.scene).unwrap();
    let cam = Camera::from_view(&read_view(&g.view).unwrap());
    let opts = RenderOptions::default();
    let direct = render(&scene, &cam, &opts, &|_| {});
    assert!(direct.image.data.iter().any(|&v| v > 0.0));
    for &(task_bytes, pass_rays, level) in configs {
        let mut co = CpuCoprocessor::new(level);
        let dopts = DeferredOptions { task_bytes, pass_rays };
        let (img, stats) = deferred::render(&scene, &cam, &opts, &dopts, &mut co, &|_| {}).unwrap();
        let (a, b) = (bits(&direct.image.data), bits(&img.data));
        let differing = a.iter().zip(&b).filter(|(x, y)| x != y).count();
        assert_eq!(
            differing, 0,
            "{name} ms={ms} task_bytes={task_bytes} pass={pass_rays} {level:?}: {differing} values differ"
        );
        assert!(
            stats.tasks.len() > 1 && stats.waves[0] > 1 && stats.waves[1] >= 1,
            "{:?}",
            (stats.tasks.len(), stats.waves)
        );
        // Every task fits its buffer.
        assert!(stats.tasks.iter().all(|t| t.bytes_in as usize <= task_bytes));
        let rays: u64 = stats
            .batches
            .iter()
            .filter(|b| b.program == Program::ClosestHit && b.wave == 1)
            .map(|b| b.rays as u64)
            .sum();
        assert!(rays > 0);
    }
}

#[test]
fn deferred_equals_direct_dragons_1spp() {
    check(
        "dragons",
        0.05,
        (48, 36),
        0,
        &[
            (8 << 20, 1 << 20, None),
            // Smaller than many batches: batches are split by rays and by triangles.
            (2048, 1 << 20, Some(Level::Scalar)),
            (1200, 700, Some(Level::Avx2)),
            (64 << 10, 333, None),
        ],
    );
}

#[test]
fn deferred_equals_direct_dragons_16spp() {
    check("dragons", 0.05, (24, 18), 2, &[(8 << 20, 1 << 20, None), (4096, 2000, Some(Level::Scalar))]);
}

#[test]
fn deferred_equals_direct_colony() {
    check("colony", 0.04, (40, 30), 1, &[(1 << 20, 1 << 20, None), (3000, 1500, None)]);
}

#[test]
fn deferred_ray_queries_match_direct_ones() {
    let dir = tempfile::tempdir().unwrap();
    let g = coray_gen::generate("dragons", dir.path(), 0.05, Some((32, 24, 0))).unwrap();
    let scene = Scene::load(&g.scene).unwrap();
    let cam = Camera::from_view(&read_view(&g.view).unwrap());
    let rays: Vec<_> =
        (0..24).flat_map(|y| (0..32).map(move |x| (x, y))).map(|(x, y)| cam.ray(x, y, 0, 0)).collect();
    let mut co = CpuCoprocessor::new(None);
    let mut stats = DeferredStats::default();
    let hits =
        deferred::trace(&scene, &rays, Program::ClosestHit, &mut co, &DeferredOptions::default(), &mut stats)
            .unwrap();
    let mut ctx = coray_accel::TraceCtx::new(&scene);
    let mut n = 0;
    for (r, h) in rays.iter().zip(&hits) {
        let d = scene.intersect(r, &mut ctx);
        assert_eq!(d, *h);
        n += d.is_some() as u32;
    }
    assert!(n > 50);
    // Occlusion of the same rays, shortened to stop just before their hits: none occluded.
    let short: Vec<_> = rays
        .iter()
        .zip(&hits)
        .map(|(r, h)| coray_geom::Ray { tmax: h.map_or(f32::INFINITY, |h| h.t * 0.999), ..*r })
        .collect();
    let occ =
        deferred::trace(&scene, &short, Program::AnyHit, &mut co, &DeferredOptions::default(), &mut stats)
            .unwrap();
    for (r, o) in short.iter().zip(&occ) {
        assert_eq!(scene.occluded(r, &mut ctx), o.is_some());
    }
}
