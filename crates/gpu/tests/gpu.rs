//! The GPU backend against the CPU backend on random and degenerate tasks. Without an adapter
//! (no Vulkan driver) the tests say so and skip; CI installs Mesa's software driver (llvmpipe)
//! so that they run there for real.
//!
//! Tolerance: WGSL does not promise a correctly rounded division, so a ray must hit the same
//! triangle as on the CPU unless another triangle's hit lies within 1e-5 relative in t, and t
//! must agree within 1e-5 relative; any-hit must agree on hit or miss except for hits within
//! 1e-5 of the interval's ends or of a triangle's edge.

use coray_coproc::cpu::CpuCoprocessor;
use coray_coproc::protocol::{Bundles, Program, TaskBuilder, WireHit, WireRay};
use coray_coproc::Coprocessor;
use coray_gpu::GpuCoprocessor;

fn gpu() -> Option<GpuCoprocessor> {
    match GpuCoprocessor::new() {
        Ok(g) => {
            eprintln!("gpu tests run on {}", g.adapter());
            Some(g)
        }
        Err(e) => {
            eprintln!("skipped: {e}");
            None
        }
    }
}

struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
    fn r(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.f()
    }
}

fn task(rng: &mut Rng, program: Program, batches: usize) -> TaskBuilder {
    let mut t = TaskBuilder::new(program, Bundles { rays: 8, tris: 1 });
    for b in 0..batches {
        let nr = [1, 9, 64, 200, 3][b % 5];
        let nt = [1, 7, 30, 0, 80][b % 5];
        let rays = (0..nr)
            .map(|i| {
                let mut r = WireRay {
                    origin: [rng.r(-2.0, 2.0), rng.r(-2.0, 2.0), 3.0],
                    dir: [rng.r(-0.3, 0.3), rng.r(-0.3, 0.3), -1.0],
                    tmin: 0.0,
                    tmax: if i % 4 == 0 { rng.r(2.0, 4.0) } else { f32::INFINITY },
                };
                if i % 17 == 0 {
                    r.dir = [0.0, 0.0, 0.0];
                }
                r
            })
            .collect();
        let tris = (0..nt)
            .map(|j| {
                let c = [rng.r(-1.5, 1.5), rng.r(-1.5, 1.5), rng.r(-1.0, 1.0)];
                let mut t = [
                    c[0],
                    c[1],
                    c[2],
                    c[0] + rng.r(0.1, 0.8),
                    c[1],
                    c[2] + rng.r(-0.2, 0.2),
                    c[0],
                    c[1] + rng.r(0.1, 0.8),
                    c[2],
                ];
                if j % 13 == 5 {
                    t.copy_within(0..3, 3);
                }
                t
            })
            .collect();
        t.push(rays, tris);
    }
    t
}

fn run(co: &mut dyn Coprocessor, words: Vec<u32>) -> Vec<WireHit> {
    co.start(1, words).unwrap();
    co.wait().unwrap().results
}

#[test]
fn gpu_agrees_with_cpu() {
    let Some(mut g) = gpu() else { return };
    let mut cpu = CpuCoprocessor::new(None);
    let mut rng = Rng(5);
    let mut hits = 0;
    for round in 0..12 {
        for program in [Program::ClosestHit, Program::AnyHit] {
            let t = task(&mut rng, program, 12 + round);
            let w = t.encode();
            let a = run(&mut cpu, w.clone());
            let b = run(&mut g, w.clone());
            assert_eq!(a.len(), b.len());
            // The same task with its triangles held in device memory (version 2): the same
            // shader on the same values, so the same bits as the task that carried them.
            let (held, hw) = t.encode_held(round as u32 % 3);
            assert!(g.hold(held));
            let bh = run(&mut g, hw);
            let bits = |v: &[WireHit]| {
                v.iter().map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.index)).collect::<Vec<_>>()
            };
            assert_eq!(bits(&bh), bits(&b), "round {round}: held triangles give other answers");
            let view = coray_coproc::protocol::TaskView::parse(&w).unwrap();
            for bi in 0..view.batch_count {
                let h = view.batch(bi);
                for k in 0..h.ray_count as usize {
                    let (x, y) = (a[h.result_offset as usize + k], b[h.result_offset as usize + k]);
                    if program == Program::AnyHit {
                        if x.is_hit() != y.is_hit() {
                            panic!("round {round} batch {bi} ray {k}: any-hit differs: cpu {x:?} gpu {y:?}");
                        }
                        continue;
                    }
                    assert_eq!(
                        x.is_hit(),
                        y.is_hit(),
                        "round {round} batch {bi} ray {k}: cpu {x:?} gpu {y:?}"
                    );
                    if x.is_hit() {
                        hits += 1;
                        assert!(
                            (x.t - y.t).abs() <= 1e-5 * x.t.abs().max(1.0),
                            "t differs: cpu {x:?} gpu {y:?}"
                        );
                        if x.index != y.index {
                            // Allowed only for a near tie.
                            let tris = view.tris(&h);
                            let ray = view.ray(&h, k);
                            let rr = coray_geom::Ray::with_interval(
                                ray.origin.into(),
                                ray.dir.into(),
                                ray.tmin,
                                ray.tmax,
                            );
                            let t = &tris[9 * y.index as usize..9 * y.index as usize + 9];
                            let v = |i: usize| coray_geom::Vec3::new(t[3 * i], t[3 * i + 1], t[3 * i + 2]);
                            let other = coray_geom::intersect_triangle(&rr, v(0), v(1), v(2));
                            assert!(
                                other.is_some_and(|o| (o.t - x.t).abs() <= 1e-5 * x.t.abs().max(1.0)),
                                "different triangle without a tie: cpu {x:?} gpu {y:?}"
                            );
                        }
                    }
                }
            }
        }
    }
    assert!(hits > 250, "only {hits} hits");
}

#[test]
fn gpu_keeps_two_tasks_in_flight_and_refuses_bad_ones() {
    let Some(mut g) = gpu() else { return };
    let mut rng = Rng(9);
    let a = task(&mut rng, Program::ClosestHit, 5).encode();
    let b = task(&mut rng, Program::AnyHit, 5).encode();
    g.start(10, a.clone()).unwrap();
    g.start(11, b).unwrap();
    assert!(g.start(12, a.clone()).is_err(), "a third task must wait for a slot");
    assert_eq!(g.wait().unwrap().id, 10);
    assert_eq!(g.wait().unwrap().id, 11);
    let mut bad = a;
    bad[1] = 7;
    let e = g.start(13, bad).unwrap_err().to_string();
    assert!(e.contains("task 13") && e.contains("version 7"), "{e}");
    assert!(g.wait().is_err());
}

#[test]
fn deferred_render_on_the_gpu_matches_the_cpu() {
    let Some(mut g) = gpu() else { return };
    let dir = std::env::temp_dir().join(format!("coray-gpu-test-{}", std::process::id()));
    let gen = coray_gen::generate("dragons", &dir, 0.03, Some((40, 30, 1))).unwrap();
    let scene = coray_accel::Scene::load(&gen.scene).unwrap();
    let cam = coray_render::camera::Camera::from_view(&coray_formats::view::read_view(&gen.view).unwrap());
    let opts = coray_render::direct::RenderOptions::default();
    let mut cpu = CpuCoprocessor::new(None);
    let d = coray_render::deferred::DeferredOptions {
        task_bytes: 256 << 10,
        pass_rays: 1 << 20,
        lanes: 2,
        hold: true,
    };
    let (a, _) = coray_render::deferred::render(&scene, &cam, &opts, &d, &mut cpu, &|_| {}).unwrap();
    let (b, st) = coray_render::deferred::render(&scene, &cam, &opts, &d, &mut g, &|_| {}).unwrap();
    assert!(st.tasks.len() > 2);
    // The GPU held the scene's triangles: its tasks carried only rays.
    assert!(st.held_bytes > 0);
    let px = a.data.len() / 3;
    let differing =
        (0..px).filter(|&i| (0..3).any(|k| (a.data[3 * i + k] - b.data[3 * i + k]).abs() > 1e-3)).count();
    // Near-ties may pick another triangle (and shadow rays grazing an edge may differ): a few
    // pixels, never a silently wrong image.
    assert!(differing * 200 <= px, "{differing} of {px} pixels differ");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn device_mode_matches_the_direct_tracer() {
    let dev_check = coray_gpu::GpuCoprocessor::new();
    if let Err(e) = dev_check {
        eprintln!("skipped: {e}");
        return;
    }
    for (name, ms) in [("dragons", 1), ("colony", 0)] {
        let dir = std::env::temp_dir().join(format!("coray-gpu-dev-{}-{name}", std::process::id()));
        let gen = coray_gen::generate(name, &dir, 0.03, Some((48, 36, ms))).unwrap();
        let scene = coray_accel::Scene::load(&gen.scene).unwrap();
        let cam =
            coray_render::camera::Camera::from_view(&coray_formats::view::read_view(&gen.view).unwrap());
        let opts = coray_render::direct::RenderOptions::default();
        let a = coray_render::direct::render(&scene, &cam, &opts, &|_| {}).image;
        let dev = coray_gpu::device::DeviceScene::new(&scene).unwrap();
        let b = coray_gpu::device::render(&dev, &scene, &cam, &opts, &|_| {}).unwrap();
        let px = a.data.len() / 3;
        let lit = (0..px).filter(|&i| a.data[3 * i] + a.data[3 * i + 1] + a.data[3 * i + 2] > 0.0).count();
        assert!(lit * 10 > px, "{name}: the image is mostly black");
        let differing =
            (0..px).filter(|&i| (0..3).any(|k| (a.data[3 * i + k] - b.data[3 * i + k]).abs() > 1e-3)).count();
        eprintln!("{name}: {differing} of {px} pixels differ by more than 1e-3 ({lit} lit)");
        assert!(differing * 200 <= px, "{name}: {differing} of {px} pixels differ");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
