//! The one walk at every pair of structures: the deferred tracer walks the instance BVH as well
//! as the scene grid, by voxel and by treelet, and gets the direct tracer's image bit for bit;
//! the walk driven at once (the direct tracer) gets the brute-force hits.

use coray_accel::{Accel, Scene, Tier, TraceCtx};
use coray_coproc::cpu::CpuCoprocessor;
use coray_geom::{Ray, Vec3};
use coray_render::deferred::{self, DeferredOptions};
use coray_render::direct::{render, RenderOptions};
use coray_testkit::{generated, Rng};

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn deferred_walks_the_instance_bvh_and_matches_the_direct_tracer() {
    let dir = tempfile::tempdir().unwrap();
    let load = |accel| {
        let (mut s, cam) = generated::load("colony", dir.path(), 0.05, (64, 48, 1));
        s.set_accel(accel);
        (s, cam)
    };
    let (bvhs, cam) = load(Accel::BVHS);
    let opts = RenderOptions::default();
    let direct = render(&bvhs, &cam, &opts, &|_| {});
    let lit = direct.image.data.iter().filter(|&&v| v > 0.0).count();
    assert!(lit > 1000, "only {lit} lit values: the comparison would mean little");
    for (scene_tier, treelets) in [(Tier::Bvh, None), (Tier::Bvh, Some(64)), (Tier::Grid, Some(64))] {
        let (mut scene, _) = load(Accel { scene: scene_tier, mesh: Tier::Grid });
        assert_eq!(scene.instance_bvh.is_some(), scene_tier == Tier::Bvh);
        scene.prepare_treelets(treelets);
        let mut co = CpuCoprocessor::new(None);
        let dopts = DeferredOptions { pass_rays: 1000, ..DeferredOptions::default() };
        let (img, stats) = deferred::render(&scene, &cam, &opts, &dopts, &mut co, &|_| {}).unwrap();
        let differing =
            bits(&direct.image.data).iter().zip(bits(&img.data)).filter(|(a, b)| **a != *b).count();
        assert_eq!(differing, 0, "{scene_tier:?} {treelets:?}: {differing} values differ");
        assert!(stats.tasks.len() > 1, "{scene_tier:?}: {} tasks", stats.tasks.len());
        // By instance BVH no scene voxel is walked.
        assert_eq!(
            stats.scene_voxels == 0,
            scene_tier == Tier::Bvh,
            "{scene_tier:?}: {}",
            stats.scene_voxels
        );
    }
}

#[test]
fn the_walk_driven_at_once_finds_the_brute_force_hits() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = [Tier::Grid, Tier::Bvh].into_iter().flat_map(|a| [Tier::Grid, Tier::Bvh].map(|b| (a, b)));
    let _ = generated::load("dragons", dir.path(), 0.03, (32, 24, 0));
    // A crowd: instances of two of its meshes, turned and overlapping one another, so that a box
    // entered later often holds a closer hit.
    let mut rng = Rng::lcg(11);
    let mut xml = String::from("<scene>\n");
    xml += "  <resource rel=\"object\" id=\"knot\" source=\"knot.object\" />\n";
    xml += "  <resource rel=\"object\" id=\"lump\" source=\"lump.object\" />\n";
    for k in 0..14 {
        let (a, p) = (rng.range(0.0, 360.0), rng.vec(-60.0, 60.0));
        xml += &format!(
            "  <instance rsrc=\"{}\"><transform type=\"rotate\" x=\"0.3\" y=\"1\" z=\"0.2\" degrees=\"{a}\" />\
             <transform type=\"translate\" x=\"{}\" y=\"{}\" z=\"{}\" /></instance>\n",
            ["knot", "lump"][k % 2],
            p.x,
            p.y,
            p.z
        );
    }
    xml += "  <light><position x=\"0\" y=\"0\" z=\"-500\" /><color name=\"diffuse\" r=\"1\" g=\"1\" b=\"1\" /></light>\n</scene>\n";
    let crowd = dir.path().join("crowd.scene");
    std::fs::write(&crowd, xml).unwrap();
    let scenes: Vec<Scene> =
        pairs.map(|(scene, mesh)| Scene::load_with(&crowd, Accel { scene, mesh }).unwrap()).collect();
    let mut direct: Vec<(&Scene, TraceCtx)> = scenes.iter().map(|s| (s, TraceCtx::new(s))).collect();
    let mut rng = Rng::lcg(7);
    assert_eq!(scenes[0].instances.len(), 14);
    let b = scenes[0].bounds;
    let (mut hits, mut requests) = (0, 0);
    for k in 0..3000 {
        let at = |t: f32, a: usize| b.min[a] + (b.max[a] - b.min[a]) * t;
        // From inside the scene, or from far outside it (where the order in which instance
        // boxes are entered matters most).
        let p = Vec3::new(at(rng.f(), 0), at(rng.f(), 1), at(rng.f(), 2));
        let o = if k % 2 == 0 {
            Vec3::new(at(rng.range(-0.2, 1.2), 0), at(rng.range(-0.2, 1.2), 1), at(rng.range(-0.2, 1.2), 2))
        } else {
            let d = rng.vec(-1.0, 1.0);
            b.center() + d * (b.extent().length() / d.length().max(1e-3))
        };
        let ray = Ray { origin: o, dir: p - o, tmin: 0.0, tmax: f32::INFINITY };
        let want = scenes[0].intersect_brute_force(&ray);
        // A triangle stored in several voxels may be found in any of them: its stored copy may
        // differ, nothing else.
        let key = |h: Option<coray_accel::Hit>| h.map(|h| (h.t, h.u, h.v, h.instance, h.prim));
        // The walk through either scene tier, answered here by brute force over each requested
        // voxel's triangles.
        for s in &scenes {
            let (got, units) = coray_testkit::objects::deferred_walk(s, &ray, false);
            requests += units;
            assert_eq!(key(got), key(want), "{:?} ray {ray:?}", s.accel);
        }
        hits += want.is_some() as u32;
        // The direct tracer's walks, at every pair of structures.
        for (s, ctx) in direct.iter_mut() {
            assert_eq!(key(s.intersect(&ray, ctx)), key(want), "{:?} ray {ray:?}", s.accel);
            assert_eq!(s.occluded(&ray, ctx), want.is_some(), "{:?} ray {ray:?}", s.accel);
        }
    }
    assert!(hits > 300 && requests > 1000, "{hits} hits, {requests} requests: too few to mean much");
}
