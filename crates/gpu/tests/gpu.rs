//! The GPU backend against the CPU backend on random and degenerate tasks, and device mode
//! against the scene's own traversal. Without an adapter (no Vulkan driver) the tests say so
//! and skip, except under `CI=true`, where they fail ([`coray_gpu::opened_or_skip`]); CI
//! installs Mesa's software driver (llvmpipe) so that they run there for real. (Rendering on
//! the GPU is tested in coray-render, whose band loop drives device mode.)
//!
//! Tolerance: WGSL does not promise a correctly rounded division, so a ray must hit the same
//! triangle as on the CPU unless another triangle's hit lies within 1e-5 relative in t, and t
//! must agree within 1e-5 relative; any-hit must agree on hit or miss except for hits within
//! 1e-5 of the interval's ends or of a triangle's edge.

use coray_coproc::cpu::CpuCoprocessor;
use coray_coproc::protocol::{Bundles, Program, TaskBuilder, WireHit, WireRay};
use coray_coproc::Coprocessor;
use coray_gpu::layout::GpuCamera;
use coray_gpu::GpuCoprocessor;
use coray_testkit::Rng;

fn gpu() -> Option<GpuCoprocessor> {
    let g = coray_gpu::opened_or_skip(GpuCoprocessor::new())?;
    eprintln!("gpu tests run on {}", g.adapter());
    Some(g)
}

fn task(rng: &mut Rng, program: Program, batches: usize) -> TaskBuilder {
    let mut t = TaskBuilder::new(program, Bundles { rays: 8, tris: 1 });
    for b in 0..batches {
        let nr = [1, 9, 64, 200, 3][b % 5];
        let nt = [1, 7, 30, 0, 80][b % 5];
        let rays = (0..nr)
            .map(|i| {
                let mut r = WireRay {
                    origin: [rng.range(-2.0, 2.0), rng.range(-2.0, 2.0), 3.0],
                    dir: [rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), -1.0],
                    tmin: 0.0,
                    tmax: if i % 4 == 0 { rng.range(2.0, 4.0) } else { f32::INFINITY },
                };
                if i % 17 == 0 {
                    r.dir = [0.0, 0.0, 0.0];
                }
                r
            })
            .collect();
        let tris = (0..nt)
            .map(|j| {
                let c = [rng.range(-1.5, 1.5), rng.range(-1.5, 1.5), rng.range(-1.0, 1.0)];
                let mut t = [
                    c[0],
                    c[1],
                    c[2],
                    c[0] + rng.range(0.1, 0.8),
                    c[1],
                    c[2] + rng.range(-0.2, 0.2),
                    c[0],
                    c[1] + rng.range(0.1, 0.8),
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
    let mut rng = Rng::lcg(5);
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
    let mut rng = Rng::lcg(9);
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

/// Device mode's closest hits of the camera rays and its blocked flags of rays towards the
/// lights, against the scene's own traversal on the host ([`Scene::intersect`],
/// [`Scene::occluded`]): the same instance and triangle and `t` within 1e-5 relative, except
/// for at most 1 in 200 rays (near ties, grazed edges).
#[test]
fn device_mode_agrees_with_the_host_traversal() {
    use coray_accel::{Scene, TraceCtx};
    use coray_geom::{Ray, Vec3};
    for (name, ms) in [("dragons", 1), ("colony", 0)] {
        let dir = std::env::temp_dir().join(format!("coray-gpu-dev-{}-{name}", std::process::id()));
        let gen = coray_gen::generate(name, &dir, 0.03, Some((48, 36, ms))).unwrap();
        let scene = Scene::load(&gen.scene).unwrap();
        let Some(dev) = coray_gpu::opened_or_skip(coray_gpu::device::DeviceScene::new(&scene)) else {
            return;
        };
        let view = coray_formats::view::read_view(&gen.view).unwrap();
        let world_from_camera = view.camera_from_world().inverse().unwrap();
        let (w, h, n) = (view.width, view.height, view.samples_per_side());
        let tan_half = (view.fov.to_radians() * 0.5).tan();
        let aspect = w as f32 / h as f32;
        let cam = GpuCamera::new(&world_from_camera, [w, h], n, tan_half, aspect, view.near);
        // The rays as GpuCamera describes them, sample by sample, made here on the host.
        let samples = (w * h * n * n) as usize;
        let rays: Vec<Ray> = (0..samples as u32)
            .map(|i| {
                let (px, py, s) = ((i / (n * n)) % w, i / (n * n * w), i % (n * n));
                let fx = (px as f32 + ((s % n) as f32 + 0.5) / n as f32) / w as f32;
                let fy = (py as f32 + ((s / n) as f32 + 0.5) / n as f32) / h as f32;
                let d = Vec3::new((2.0 * fx - 1.0) * tan_half * aspect, (1.0 - 2.0 * fy) * tan_half, -1.0);
                let o = world_from_camera.apply_point(Vec3::ZERO);
                Ray::with_interval(o, world_from_camera.apply_vector(d), view.near, f32::INFINITY)
            })
            .collect();
        // Two dispatches' worth of samples would take long on a software driver: the image in
        // two calls, the second starting mid-image.
        let half = samples / 2 + 7;
        let mut gpu = dev.primary(&cam, 0, half).unwrap();
        gpu.extend(dev.primary(&cam, half as u64, samples - half).unwrap());
        let mut ctx = TraceCtx::new(&scene);
        let host: Vec<_> = rays.iter().map(|r| scene.intersect(r, &mut ctx)).collect();
        let agree = |a: &Option<coray_accel::Hit>, b: &Option<coray_accel::Hit>| match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => {
                (a.t - b.t).abs() <= 1e-5 * a.t.abs().max(1.0) && (a.instance, a.prim) == (b.instance, b.prim)
            }
            _ => false,
        };
        let differing = host.iter().zip(&gpu).filter(|(a, b)| !agree(a, b)).count();
        let hits = host.iter().flatten().count();
        eprintln!("{name}: {differing} of {samples} primary hits differ ({hits} hits)");
        assert!(
            hits * 8 > samples && hits > 200,
            "{name}: only {hits} of {samples} rays hit, which would mean little"
        );
        assert!(differing * 200 <= samples, "{name}: {differing} of {samples} primary hits differ");
        // Shadow rays: from each hit a little off the surface towards each light.
        let shadow: Vec<Ray> = rays
            .iter()
            .zip(&host)
            .filter_map(|(r, h)| h.map(|h| r.origin + r.dir * (h.t * (1.0 - 1e-4))))
            .flat_map(|p| {
                scene.lights.iter().map(move |l| {
                    let to = l.position().expect("the generated scenes have point lights") - p;
                    Ray::with_interval(p, to, 0.0, 1.0 - 1e-4)
                })
            })
            .collect();
        let blocked = dev.occluded(&shadow).unwrap();
        let want: Vec<bool> = shadow.iter().map(|r| scene.occluded(r, &mut ctx)).collect();
        let differing = blocked.iter().zip(&want).filter(|(a, b)| a != b).count();
        let n_blocked = want.iter().filter(|&&b| b).count();
        eprintln!("{name}: {differing} of {} shadow rays differ ({n_blocked} blocked)", shadow.len());
        assert!(
            n_blocked > 20 && n_blocked + 20 < want.len(),
            "{name}: {n_blocked} of {} blocked would mean little",
            want.len()
        );
        assert!(differing * 200 <= want.len(), "{name}: {differing} of {} shadow rays differ", want.len());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
