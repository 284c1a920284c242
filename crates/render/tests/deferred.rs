//! The deferred tracer against the direct one: the same image, bit for bit, on the generated
//! scenes at 1 and 16 samples per pixel, with several task buffer sizes, including buffers
//! smaller than one batch (which must then be split) and every CPU kernel level.

use coray_coproc::cpu::CpuCoprocessor;
use coray_coproc::kernel::Level;
use coray_coproc::protocol::Program;
use coray_render::deferred::{self, DeferredOptions, DeferredStats};
use coray_render::direct::{render, RenderOptions};
use coray_testkit::{generated, Rng};

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn check(name: &str, detail: f32, size: (u32, u32), ms: u32, configs: &[(usize, usize, Option<Level>)]) {
    check_units(name, detail, size, ms, configs, &[None]);
}

/// [`check`] batching by voxel (`None`) and by treelets of each given size.
fn check_units(
    name: &str,
    detail: f32,
    size: (u32, u32),
    ms: u32,
    configs: &[(usize, usize, Option<Level>)],
    units: &[Option<u32>],
) {
    let dir = tempfile::tempdir().unwrap();
    let (mut scene, cam) = generated::load(name, dir.path(), detail, (size.0, size.1, ms));
    let opts = RenderOptions::default();
    let direct = render(&scene, &cam, &opts, &|_| {});
    assert!(direct.image.data.iter().any(|&v| v > 0.0));
    for &unit in units {
        scene.prepare_treelets(unit);
        assert!(scene.meshes.iter().all(|m| m.treelets.is_some() == unit.is_some()));
        // Small passes make several bands: one lane after another, and three lanes at once.
        let runs = configs.iter().flat_map(|&(t, p, l)| {
            let lanes: &[usize] = if p < 1 << 20 { &[1, 3] } else { &[2] };
            lanes.iter().map(move |&n| (t, p, l, n))
        });
        // Triangles held by the co-processor (tasks of rays only; the default) and in every
        // task; by treelet they are never held.
        let runs = runs.flat_map(|r| [true, false].map(move |hold| (r, hold)));
        for ((task_bytes, pass_rays, level, lanes), hold) in runs {
            let mut co = CpuCoprocessor::new(level);
            let dopts = DeferredOptions { task_bytes, pass_rays, lanes, hold };
            let (img, stats) = deferred::render(&scene, &cam, &opts, &dopts, &mut co, &|_| {}).unwrap();
            let (a, b) = (bits(&direct.image.data), bits(&img.data));
            let differing = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert_eq!(
            differing, 0,
            "{name} ms={ms} task_bytes={task_bytes} pass={pass_rays} lanes={lanes} {level:?} hold={hold}: {differing} values differ"
        );
            assert_eq!(stats.held_bytes > 0, hold && unit.is_none(), "hold={hold} {unit:?}");
            assert!(
                stats.tasks.len() > 1
                    && stats.waves[0] > (unit == Some(u32::MAX)) as u32
                    && stats.waves[1] >= 1,
                "{unit:?}: {:?}",
                (stats.tasks.len(), stats.waves)
            );
            // Every task fits its buffer.
            assert!(stats.tasks.iter().all(|t| t.bytes_in as usize <= task_bytes));
            // The walk is the direct tracer's, voxel for voxel (by treelet the mesh tier is
            // walked otherwise, but the scene grid the same).
            let walked = |f: fn(&coray_accel::TraceStats) -> u64| f(&direct.stats[0]) + f(&direct.stats[1]);
            assert_eq!(stats.scene_voxels, walked(|s| s.scene_voxels), "{name}: scene voxels walked");
            if unit.is_none() {
                assert_eq!(stats.mesh_voxels, walked(|s| s.mesh_voxels), "{name}: mesh voxels walked");
            }
            let rays: u64 = stats
                .batches
                .iter()
                .filter(|b| b.program == Program::ClosestHit && b.wave == 1)
                .map(|b| b.rays as u64)
                .sum();
            assert!(rays > 0);
        }
    }
}

/// Batches of rays waiting on BVH treelets (of one triangle, a few, many, and whole meshes)
/// give the direct tracer's image too.
#[test]
fn deferred_by_treelet_equals_direct() {
    check_units(
        "dragons",
        0.05,
        (40, 30),
        0,
        &[(8 << 20, 1 << 20, None), (3000, 900, Some(Level::Scalar))],
        &[Some(1), Some(7), Some(512), Some(u32::MAX)],
    );
    check_units("colony", 0.04, (32, 24), 1, &[(1 << 20, 1 << 20, None)], &[Some(64)]);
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

/// The opt-in fast kernel (fused multiply-adds, not bit-identical) renders within rounding of
/// the direct tracer: a value differs by more than 1e-3 (relative) only where a ray grazes a
/// triangle edge or a shadow boundary, under 1% of them, and the image's mean is within 1e-3.
#[test]
fn deferred_with_the_fast_kernel_is_within_rounding_of_direct() {
    let level = Level::best_fast().unwrap_or(Level::FastScalar);
    for (name, detail, ms) in [("dragons", 0.05, 1), ("colony", 0.04, 0)] {
        let dir = tempfile::tempdir().unwrap();
        let (scene, cam) = generated::load(name, dir.path(), detail, (64, 48, ms));
        let opts = RenderOptions::default();
        let direct = render(&scene, &cam, &opts, &|_| {}).image.data;
        let mut co = CpuCoprocessor::new(Some(level));
        let (img, _) =
            deferred::render(&scene, &cam, &opts, &DeferredOptions::default(), &mut co, &|_| {}).unwrap();
        let lit = direct.iter().filter(|&&v| v > 0.0).count();
        let far =
            direct.iter().zip(&img.data).filter(|(a, b)| (*a - *b).abs() > 1e-3 * a.abs().max(1.0)).count();
        let mean = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        let (ma, mb) = (mean(&direct), mean(&img.data));
        eprintln!("{name} {level:?}: {far} of {} values differ ({lit} lit), means {ma} {mb}", direct.len());
        assert!(lit * 10 > direct.len(), "{name}: only {lit} lit values: the test would mean little");
        assert!(far * 100 < direct.len(), "{name}: {far} of {} values differ", direct.len());
        assert!((ma - mb).abs() <= 1e-3 * ma.abs(), "{name}: means {ma} and {mb}");
    }
}

#[test]
fn deferred_ray_queries_match_direct_ones() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, cam) = generated::load("dragons", dir.path(), 0.05, (32, 24, 0));
    let rays: Vec<_> =
        (0..24).flat_map(|y| (0..32).map(move |x| (x, y))).map(|(x, y)| cam.ray(x, y, 0, 0)).collect();
    let mut co = CpuCoprocessor::new(None);
    // Closest hits of `rays` and the statistics of tracing them.
    let closest = |co: &mut CpuCoprocessor| {
        let mut st = DeferredStats::default();
        let h = deferred::trace(&scene, &rays, Program::ClosestHit, co, &DeferredOptions::default(), &mut st);
        (h.unwrap(), st)
    };
    let (hits, stats) = closest(&mut co);
    // Not held yet: the tasks carried the triangles. Held: the same answers from rays alone.
    assert_eq!(stats.held_bytes, 0);
    assert!(deferred::hold_scene(&scene, &mut co));
    let (held, held_stats) = closest(&mut co);
    assert_eq!(held, hits);
    assert!(held_stats.held_bytes > 0);
    let sent = |s: &DeferredStats| s.tasks.iter().map(|t| t.bytes_in).sum::<u64>();
    assert!(sent(&held_stats) * 4 < sent(&stats), "{} {}", sent(&held_stats), sent(&stats));
    // A co-processor holding another scene's triangles is sent this scene's in the tasks.
    let (other, _) = generated::load("colony", &dir.path().join("other"), 0.04, (16, 12, 0));
    assert!(deferred::hold_scene(&other, &mut co));
    let (again, other_stats) = closest(&mut co);
    assert_eq!(again, hits);
    assert_eq!(other_stats.held_bytes, 0);
    assert!(deferred::hold_scene(&scene, &mut co));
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
    let mut stats = DeferredStats::default();
    let occ =
        deferred::trace(&scene, &short, Program::AnyHit, &mut co, &DeferredOptions::default(), &mut stats)
            .unwrap();
    for (r, o) in short.iter().zip(&occ) {
        assert_eq!(scene.occluded(r, &mut ctx), o.is_some());
    }
}

/// Incoherent rays (random origins inside the scene, random directions and intervals) batched
/// by treelets of several sizes get exactly the direct tracer's closest hits and occlusion.
#[test]
fn treelet_batches_answer_random_rays_as_the_direct_tracer() {
    let dir = tempfile::tempdir().unwrap();
    let (mut scene, _) = generated::load("colony", dir.path(), 0.04, (16, 12, 0));
    let (lo, ext) = (scene.bounds.min, scene.bounds.extent());
    let mut rng = Rng::lcg(0x9e3779b97f4a7c15);
    let mut f = move || rng.f();
    let rays: Vec<coray_geom::Ray> = (0..6000)
        .map(|_| {
            let o = lo + coray_geom::Vec3::new(f() * ext.x, f() * ext.y, f() * ext.z);
            let d = coray_geom::Vec3::new(f() - 0.5, f() - 0.5, f() - 0.5);
            coray_geom::Ray::with_interval(o, d, f() * 10.0, 50.0 + f() * 2000.0)
        })
        .collect();
    // The BVH tracer's answers. It names a hit's triangle by its place in its blocks, a treelet
    // by its first stored copy in the blob: the same triangle, the same face normal.
    scene.set_accel(coray_accel::Accel::BVHS);
    let same =
        |scene: &coray_accel::Scene, a: &Option<coray_accel::Hit>, b: &Option<coray_accel::Hit>| match (a, b)
        {
            (Some(a), Some(b)) => {
                let face = |h: &coray_accel::Hit| {
                    let m = &scene.meshes[scene.instances[h.instance as usize].mesh as usize];
                    m.face_normal(h.stored).to_array().map(f32::to_bits)
                };
                let key =
                    |h: &coray_accel::Hit| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.instance, h.prim);
                key(a) == key(b) && face(a) == face(b)
            }
            (a, b) => a.is_none() && b.is_none(),
        };
    let mut ctx = coray_accel::TraceCtx::new(&scene);
    let want: Vec<_> = rays.iter().map(|r| scene.intersect(r, &mut ctx)).collect();
    let occ: Vec<_> = rays.iter().map(|r| scene.occluded(r, &mut ctx)).collect();
    assert!(want.iter().filter(|h| h.is_some()).count() > 500);
    for unit in [2, 16, 300] {
        scene.prepare_treelets(Some(unit));
        let mut co = CpuCoprocessor::new(None);
        let mut stats = DeferredStats::default();
        let o = DeferredOptions { task_bytes: 1 << 16, pass_rays: 2500, lanes: 1, hold: true };
        let got = deferred::trace(&scene, &rays, Program::ClosestHit, &mut co, &o, &mut stats).unwrap();
        for (k, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!(same(&scene, a, b), "treelets of {unit}: ray {k} {:?}: {a:?} against {b:?}", rays[k]);
        }
        let got = deferred::trace(&scene, &rays, Program::AnyHit, &mut co, &o, &mut stats).unwrap();
        assert_eq!(got.iter().map(|h| h.is_some()).collect::<Vec<_>>(), occ, "occlusion, treelets of {unit}");
    }
}

/// A co-processor that fails its `fail_at`-th task (counting from 1) and works otherwise.
struct Flaky {
    inner: CpuCoprocessor,
    fail_at: u64,
    seen: u64,
}

impl coray_coproc::Coprocessor for Flaky {
    fn name(&self) -> String {
        "flaky".into()
    }
    fn bundles(&self) -> coray_coproc::protocol::Bundles {
        self.inner.bundles()
    }
    fn slots(&self) -> usize {
        self.inner.slots()
    }
    fn max_task_bytes(&self) -> usize {
        self.inner.max_task_bytes()
    }
    fn start(&mut self, id: u64, task: Vec<u32>) -> Result<(), coray_coproc::CoprocError> {
        self.inner.start(id, task)
    }
    fn poll(&mut self) -> Result<Option<coray_coproc::Completed>, coray_coproc::CoprocError> {
        unimplemented!("the deferred tracer waits")
    }
    fn wait(&mut self) -> Result<coray_coproc::Completed, coray_coproc::CoprocError> {
        let d = self.inner.wait()?;
        self.seen += 1;
        if self.seen == self.fail_at {
            return Err(coray_coproc::CoprocError::Failed {
                backend: "flaky".into(),
                task: d.id,
                message: "injected fault".into(),
            });
        }
        Ok(d)
    }
    fn in_flight(&self) -> usize {
        self.inner.in_flight()
    }
}

#[test]
fn a_backend_failing_mid_render_stops_it_with_the_task_named() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, cam) = generated::load("dragons", dir.path(), 0.05, (32, 24, 1));
    let opts = RenderOptions::default();
    for lanes in [1, 3] {
        for fail_at in [1, 5] {
            let mut co = Flaky { inner: CpuCoprocessor::new(None), fail_at, seen: 0 };
            let dopts = DeferredOptions { task_bytes: 1 << 14, pass_rays: 200, lanes, hold: true };
            let e = deferred::render(&scene, &cam, &opts, &dopts, &mut co, &|_| {}).unwrap_err().to_string();
            assert!(
                e.contains("flaky: task") && e.contains("injected fault"),
                "lanes {lanes}, task {fail_at}: {e}"
            );
            assert!(co.seen >= fail_at, "the failing task was waited for");
        }
    }
}
