//! The two-tier grid traversal against the brute-force reference on random scenes and rays,
//! including rays along voxel faces, rays starting inside grids, and degenerate input.

use coray_accel::bvh::{MeshBvh, PacketRays, Width};
use coray_accel::meshconv::ConvertOptions;
use coray_accel::{Accel, Scene, TraceCtx};
use coray_formats::import::{ImportedMesh, ImportedModel};
use coray_formats::scene::{LightDef, SceneDef};
use coray_formats::{TransformChain, TransformOp};
use coray_geom::{Ray, Vec3};
use coray_testkit::{objects, Rng};
use std::path::Path;

/// Triangles clustered unevenly: most in a small blob, a few spread out, some big ones.
fn random_mesh(rng: &mut Rng, n: usize, name: &str) -> ImportedMesh {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for i in 0..n {
        let c = if i % 5 == 0 { rng.vec(-10.0, 10.0) } else { rng.vec(2.0, 4.0) };
        let s = if i % 17 == 0 { 6.0 } else { 0.8 };
        let base = positions.len() as u32;
        for _ in 0..3 {
            positions.push(c + rng.vec(-s, s));
        }
        triangles.push([base, base + 1, base + 2]);
    }
    // A few degenerate and axis-aligned triangles lying exactly on likely voxel planes.
    let base = positions.len() as u32;
    positions.extend([
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(4.0, 0.0, 0.0),
        Vec3::new(0.0, 4.0, 0.0),
        Vec3::new(1.0, 1.0, 1.0),
    ]);
    triangles.extend([[base, base + 1, base + 2], [base, base, base + 1], [base + 3, base + 3, base + 3]]);
    ImportedMesh { name: name.into(), positions, normals: None, triangles, texcoords: None, material: None }
}

fn make_scene(dir: &Path, seed: u64, grid: Option<[u32; 3]>) -> Scene {
    make_scene_of(dir, seed, grid, usize::MAX)
}

/// [`make_scene`] with its first `keep` instances only (with one, of an object of one mesh).
fn make_scene_of(dir: &Path, seed: u64, grid: Option<[u32; 3]>, keep: usize) -> Scene {
    let mut rng = Rng::lcg(seed);
    let mut def = SceneDef { grid, ..Default::default() };
    for o in 0..2 {
        let mut meshes = vec![random_mesh(&mut rng, 300, "a"), random_mesh(&mut rng, 50, "b")];
        // One instance is one mesh's (an object of two meshes makes two).
        meshes.truncate(if keep == 1 { 1 } else { 2 });
        let model = ImportedModel { meshes, ..Default::default() };
        let (id, opts) = (format!("o{o}"), ConvertOptions { target: 4.0, grid: None, ..Default::default() });
        def.resources.push(objects::convert(&model, &dir.join(format!("{id}.object")), opts, &id));
        for _ in 0..3 {
            let chain = TransformChain::new(vec![
                TransformOp::Rotate { axis: rng.vec(-1.0, 1.0), degrees: rng.range(0.0, 360.0) },
                TransformOp::Translate(rng.vec(-15.0, 15.0)),
            ]);
            def.instances.push(objects::instance(&format!("o{o}"), chain));
        }
    }
    // One instance without rotation, so that axis-aligned rays run along its voxel faces.
    def.instances.push(objects::instance("o0", TransformChain::default()));
    def.instances.truncate(keep);
    def.lights.push(LightDef::point(Vec3::ZERO, Vec3::ZERO, Vec3::ONE, Vec3::ZERO));
    Scene::from_def(&dir.join("x.scene"), &def).unwrap()
}

fn check(scene: &Scene, ctx: &mut TraceCtx, ray: &Ray) {
    let g = scene.intersect(ray, ctx);
    let b = scene.intersect_brute_force(ray);
    match (g, b) {
        (None, None) => {}
        (Some(g), Some(b)) => {
            // The same hit: closest is a total order (t, instance, triangle), so even ties agree.
            assert_eq!(
                (g.t.to_bits(), g.u.to_bits(), g.v.to_bits(), g.instance, g.prim),
                (b.t.to_bits(), b.u.to_bits(), b.v.to_bits(), b.instance, b.prim),
                "hit differs for {ray:?}: grid {g:?} brute {b:?}"
            );
        }
        _ => panic!("hit/miss differs for {ray:?}: grid {g:?} brute {b:?}"),
    }
    assert_eq!(scene.occluded(ray, ctx), b.is_some(), "occlusion differs for {ray:?}");
}

#[test]
fn grids_agree_with_brute_force() {
    for (seed, grid) in [(1u64, None), (2, Some([7, 3, 5])), (3, Some([1, 1, 1]))] {
        let dir = tempfile::tempdir().unwrap();
        let scene = make_scene(dir.path(), seed, grid);
        random_rays_agree(&scene, seed);
    }
}

/// Every structure at each tier, every node width, SIMD on and off.
#[test]
fn bvhs_agree_with_brute_force() {
    let dir = tempfile::tempdir().unwrap();
    for seed in [1u64, 4] {
        let mut scene = make_scene(dir.path(), seed, None);
        for accel in ["bvh", "grid,bvh", "bvh,grid"] {
            scene.set_accel(Accel::parse(accel).unwrap());
            random_rays_agree(&scene, seed);
        }
        scene.set_accel(Accel::BVHS);
        for m in &scene.meshes {
            // meshconv stored each mesh's tree: the scene mapped it rather than building one.
            assert!(m.bvh_is_stored(), "{}", m.name);
            m.bvh().unwrap().validate().unwrap();
        }
        for (width, simd) in [(Width::W4, true), (Width::W4, false), (Width::W8, false)] {
            for m in &mut scene.meshes {
                let mut b = MeshBvh::build(&m.distinct_triangles(), width);
                b.set_simd(simd);
                b.validate().unwrap();
                m.set_bvh(b);
            }
            random_rays_agree(&scene, seed + 100);
        }
    }
}

/// Packets of eight rays and of sixteen (two AVX2 halves, or AVX-512) get, ray by ray, exactly the
/// single-ray hits: on coherent groups (neighbouring rays of a fan) and on incoherent ones; in
/// a scene of seven instances and in one of a single instance (whose tree is one leaf, met
/// without a box test).
#[test]
fn packets_agree_with_single_rays() {
    for keep in [usize::MAX, 1] {
        let dir = tempfile::tempdir().unwrap();
        let mut scene = make_scene_of(dir.path(), 7, None, keep);
        scene.set_accel(Accel::BVHS);
        let ib = scene.instance_bvh.as_ref().expect("an instance BVH");
        assert_eq!(ib.tree.nodes.is_empty(), scene.instances.len() == 1, "{keep} instances");
        assert_eq!(scene.instances.len() == 1, keep == 1);
        packets_agree_on(&scene);
    }
}

fn packets_agree_on(scene: &Scene) {
    let mut ctx = TraceCtx::new(scene);
    let mut rng = Rng::lcg(71);
    let mut rays = Vec::new();
    for g in 0..600 {
        let o = rng.vec(-40.0, 40.0);
        let aim = rng.vec(-6.0, 6.0);
        for k in 0..8 {
            rays.push(match g % 3 {
                0 => Ray::new(
                    o,
                    (aim + Vec3::new(k as f32 * 0.05, (k / 4) as f32 * 0.05, 0.0) - o).normalized(),
                ),
                1 => Ray::with_interval(
                    rng.vec(-12.0, 12.0),
                    rng.vec(-1.0, 1.0),
                    rng.range(0.0, 1.0),
                    rng.range(5.0, 60.0),
                ),
                _ => Ray::new(Vec3::new((k as f32 - 4.0).round(), 2.0, -30.0), Vec3::new(0.0, 0.0, 1.0)),
            });
        }
    }
    // Sixteen rays from one origin in a narrow cone, as a pixel's samples from a pinhole
    // camera: the packets that take the frustum test (`bvh::packet::frustum_node`), aimed at
    // the clustered triangles so that their edges and the boxes' faces fall inside the cone.
    for g in 0..150 {
        let o = rng.vec(-30.0, 30.0);
        let aim = rng.vec(1.5, 4.5);
        let spread = [1e-4, 1e-3, 2e-2][g % 3];
        for _ in 0..16 {
            let d = (aim - o).normalized() + rng.vec(-spread, spread);
            rays.push(if g % 4 == 3 {
                Ray::with_interval(o, d, rng.range(0.0, 20.0), 45.0)
            } else {
                Ray::new(o, d)
            });
        }
    }
    // Shadow rays of neighbouring samples towards one light: origins a little apart on the
    // clustered triangles, ending just short of the light, so that a packet's frustum spreads
    // over its origins (`Frustum::spread`), narrow or not.
    for g in 0..150 {
        let light = rng.vec(-40.0, 40.0);
        let at = rng.vec(1.5, 4.5);
        let spread = [1e-4, 1e-2, 0.3][g % 3];
        for _ in 0..16 {
            let o = at + rng.vec(-spread, spread);
            rays.push(Ray::with_interval(o, light - o, 0.0, 1.0 - 1e-5));
        }
    }
    // A few rays the single path rejects, and a short final packet.
    rays[5].dir = Vec3::new(f32::NAN, 0.0, 0.0);
    rays[13].tmax = f32::NAN;
    let mut supported = [false; 2];
    let mut hit_lanes = 0;
    let groups = rays.chunks(8).chain(rays[4..].chunks(8)).chain([&rays[..3]]);
    let groups = groups.chain(rays.chunks(16)).chain(rays[4..].chunks(16));
    for group in groups.chain([&rays[..11]]) {
        let mut got = [None; 16];
        let mut occ = [None; 16];
        if !scene.intersect_packet(group, &mut got, &mut ctx) {
            // Refused: too many rays, or parallel rays from spread origins (ray by ray).
            #[cfg(target_arch = "x86_64")]
            let apart = PacketRays::from_rays(group).apart_and_parallel(coray_accel::bvh::packet::NARROW);
            #[cfg(not(target_arch = "x86_64"))]
            let apart = false;
            assert!(group.len() > scene.packet_size() || apart);
            continue;
        }
        supported[(group.len() > 8) as usize] = true;
        // The same rays as rows of the query layout fill the same lanes.
        let rows: Vec<f32> = group
            .iter()
            .flat_map(|r| {
                let (o, d) = (r.origin, r.dir);
                [o.x, o.y, o.z, r.tmin, d.x, d.y, d.z, r.tmax]
            })
            .collect();
        let (a, b) = (PacketRays::from_rays(group), PacketRays::from_rows(&rows));
        // The lanes the packet is traced in: eight for up to eight rays, else sixteen.
        let width = if group.len() > 8 { 16 } else { 8 };
        let lanes = |p: &PacketRays| {
            let f = |x: &[f32]| x[..width].iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            let axes = |x: &[[f32; 16]; 3]| x.iter().flat_map(|a| f(a)).collect::<Vec<_>>();
            (axes(&p.o), axes(&p.d), f(&p.tmin), f(&p.tmax), p.len, p.active)
        };
        assert_eq!(lanes(&a), lanes(&b));
        assert_eq!(
            a.active.count_ones() as usize,
            group.iter().filter(|r| r.dir.x.is_finite() && !r.tmax.is_nan()).count()
        );
        assert!(scene.occluded_packet(group, &mut occ, &mut ctx));
        for (k, r) in group.iter().enumerate() {
            let want = scene.intersect(r, &mut ctx);
            let key = |h: Option<coray_accel::Hit>| {
                h.map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.instance, h.prim, h.stored))
            };
            assert_eq!(
                key(got[k]),
                key(want),
                "packet lane {k} of {}: {r:?} got {:?} want {:?}",
                group.len(),
                got[k],
                want
            );
            assert_eq!(occ[k].is_some(), scene.occluded(r, &mut ctx), "packet occlusion lane {k}: {r:?}");
            hit_lanes += got[k].is_some() as usize;
        }
    }
    for (k, what) in [(0, "AVX2 packets of 8"), (1, "packets of 16")] {
        if !supported[k] {
            eprintln!("packets_agree_with_single_rays: {what} skipped, not on this processor");
        }
    }
    // The packets met the geometry (the rays aim at it), not only empty space.
    assert!(hit_lanes > 300 || !supported[0], "{hit_lanes} lanes hit");
}

fn random_rays_agree(scene: &Scene, seed: u64) {
    {
        let mut ctx = TraceCtx::new(scene);
        let mut rng = Rng::lcg(seed * 977);
        let mut hits = 0;
        for i in 0..3000 {
            let ray = match i % 4 {
                // From outside towards the middle.
                0 => {
                    let o = rng.vec(-40.0, 40.0);
                    Ray::new(o, (rng.vec(-5.0, 5.0) - o).normalized())
                }
                // Starting inside, any direction, with an interval.
                1 => Ray::with_interval(
                    rng.vec(-12.0, 12.0),
                    rng.vec(-1.0, 1.0),
                    rng.range(0.0, 2.0),
                    rng.range(5.0, 60.0),
                ),
                // Axis-aligned along integer planes (voxel faces of the unrotated instance's
                // grid pass through such planes often), unnormalised.
                2 => {
                    let o = Vec3::new((rng.range(-6.0, 6.0)).round(), (rng.range(-6.0, 6.0)).round(), -30.0);
                    Ray::new(o, Vec3::new(0.0, 0.0, 3.0))
                }
                _ => {
                    let o = Vec3::new(-30.0, rng.range(1.0, 5.0), 2.0);
                    Ray::new(o, Vec3::new(1.0, 0.0, 0.0))
                }
            };
            check(scene, &mut ctx, &ray);
            if scene.intersect_brute_force(&ray).is_some() {
                hits += 1;
            }
        }
        assert!(hits > 300, "too few hits ({hits}) for the test to mean much");
        // No triangle tested twice: tests never exceed distinct triangles per instance visit.
        assert!(ctx.stats[0].tests > 0);
    }
}

#[test]
fn degenerate_rays_and_empty_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let mut scene = make_scene(dir.path(), 5, None);
    for accel in [Accel::GRIDS, Accel::BVHS] {
        scene.set_accel(accel);
        let mut ctx = TraceCtx::new(&scene);
        for ray in [
            Ray::new(Vec3::ZERO, Vec3::ZERO),
            Ray::new(Vec3::new(f32::NAN, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0)),
            Ray::new(Vec3::ZERO, Vec3::new(f32::INFINITY, 0.0, 0.0)),
            Ray::with_interval(Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), 5.0, 1.0),
        ] {
            let _ = scene.intersect(&ray, &mut ctx);
            let _ = scene.occluded(&ray, &mut ctx);
        }
    }
    let empty = Scene::from_def(Path::new("e.scene"), &SceneDef::default()).unwrap();
    let mut ctx = TraceCtx::new(&empty);
    assert!(empty.intersect(&Ray::new(Vec3::ZERO, Vec3::ONE), &mut ctx).is_none());
}

#[test]
fn mailboxing_tests_each_triangle_once_per_ray() {
    // One big triangle spanning many voxels of a fine grid: a ray along it tests it once.
    let dir = tempfile::tempdir().unwrap();
    let mut mesh = ImportedMesh {
        name: "m".into(),
        positions: vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(10.0, 0.0, 0.0),
            Vec3::new(0.0, 10.0, 0.0),
            Vec3::new(0.0, 0.0, 10.0),
        ],
        normals: None,
        triangles: vec![[0, 1, 2], [0, 1, 3]],
        texcoords: None,
        material: None,
    };
    mesh.positions.push(Vec3::new(10.0, 10.0, 10.0));
    let model = ImportedModel { meshes: vec![mesh], ..Default::default() };
    let opts = ConvertOptions { target: 1.0, grid: Some([8, 8, 8]), ..Default::default() };
    let def = SceneDef {
        grid: Some([4, 4, 4]),
        resources: vec![objects::convert(&model, &dir.path().join("m.object"), opts, "m")],
        instances: vec![objects::instance("m", TransformChain::default())],
        instance_tables: Vec::new(),
        lights: vec![],
    };
    let scene = Scene::from_def(Path::new("m.scene"), &def).unwrap();
    let mut ctx = TraceCtx::new(&scene);
    // Parallel to both triangles' planes? No: through the y=0 triangle's plane at a slant, missing it.
    let ray = Ray::new(Vec3::new(0.5, 0.5, 0.5), Vec3::new(1.0, 0.6, 0.7));
    let _ = scene.intersect(&ray, &mut ctx);
    assert!(ctx.stats[0].tests <= 2, "{} tests for 2 triangles", ctx.stats[0].tests);
    assert_eq!(ctx.stats[0].instance_visits, 1);
}

/// Tiny triangles seen from far away, as the island's leaves are: Moller-Trumbore's rounding
/// grows with the distance to the origin, so it accepts some hits whose exact point lies outside
/// the triangle's box, which one traversal meets and another does not (a packet's rays visit
/// the boxes of their neighbours). Every hit is placed by its own triangle's box
/// (`bvh::wide::own_t`) and counts only from the instance's box (`bvh::wide::counts`), so
/// packets of pixel samples, rows of pixels and rays alone agree bit for bit, and occlusion
/// with the closest hit.
#[test]
fn far_tiny_triangles_agree_in_packets_and_alone() {
    let mut rng = Rng::lcg(23);
    let (positions, triangles) = rng.triangle_soup(20000, -0.5, 0.5, 0.03);
    let mesh = coray_accel::scene::ArrayMesh { positions: &positions, triangles: &triangles };
    let instances: Vec<(u32, coray_geom::Transform)> =
        (0..4).map(|i| (0, coray_geom::Transform::translate(Vec3::new(i as f32 * 1.2, 0.0, 0.0)))).collect();
    let scene = Scene::from_arrays(Path::new("far"), &[mesh], &instances, Vec::new(), Accel::BVHS).unwrap();
    let mut ctx = TraceCtx::new(&scene);
    let (mut differ, mut groups, mut hits) = (0u32, 0, 0);
    for g in 0..400 {
        let o = Vec3::new(1.8, 0.0, 0.0) + rng.vec(-1.0, 1.0).normalized() * 20000.0;
        let aim = Vec3::new(rng.range(-0.4, 4.0), rng.range(-0.4, 0.4), rng.range(-0.4, 0.4));
        let (fwd, side) = ((aim - o).normalized(), Vec3::new(0.0, 0.0, 1.0));
        // A pixel's 4 x 4 samples (1e-5 radians apart), or a row of 16 pixels (1e-4).
        let step = if g % 2 == 0 { 1e-5 } else { 1e-4 };
        let up = fwd.cross(side).normalized();
        let side = up.cross(fwd);
        let rays: Vec<Ray> = (0..16)
            .map(|k| {
                let (x, y) = if g % 2 == 0 { (k % 4, k / 4) } else { (k, 0) };
                Ray::new(o, fwd + side * (x as f32 * step) + up * (y as f32 * step))
            })
            .collect();
        for group in [&rays[..], &rays[..8]] {
            let (mut got, mut occ) = ([None; 16], [None; 16]);
            if !scene.intersect_packet(group, &mut got, &mut ctx) {
                return; // No packet path on this processor.
            }
            assert!(scene.occluded_packet(group, &mut occ, &mut ctx));
            groups += 1;
            for (k, r) in group.iter().enumerate() {
                let want = scene.intersect(r, &mut ctx);
                let key = |h: Option<coray_accel::Hit>| {
                    h.map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.instance, h.prim))
                };
                differ += (key(got[k]) != key(want)) as u32;
                hits += want.is_some() as u32;
                assert_eq!(key(got[k]), key(want), "group {g} lane {k} of {}: {r:?}", group.len());
                assert_eq!(occ[k].is_some(), want.is_some(), "group {g} lane {k}: occlusion");
                assert_eq!(
                    scene.occluded(r, &mut ctx),
                    want.is_some(),
                    "group {g} lane {k}: occlusion alone"
                );
            }
        }
    }
    // Without the rule 14 of these rays differ between a packet and alone.
    assert_eq!((differ, groups), (0, 800));
    assert!(hits > 3000, "{hits} hits");
}

/// Far and grazing rays at small triangles and slivers, where Moller-Trumbore's `t`, `u` and
/// `v` are ill-conditioned: it accepts rays that pass beside a triangle and puts hits before
/// the triangle's box. Every structure places each hit by its own triangle's box
/// (`bvh::wide::own_t`), so the mesh BVHs (ray by ray and in packets), the mesh grids, both
/// scene tiers and the deferred walk by voxel and by treelet, answered unit by unit as a
/// co-processor answers (plain Moller-Trumbore, checked as the answers come back), all give
/// brute force's hit, bit for bit. Before that rule the grids and the BVHs parted on such rays
/// (the island at scale 0.1 in 7 of 480,000 pixels).
///
/// A hit the rule moves lies where the ray enters its triangle's box, which may be in a voxel
/// that does not list the triangle (a sliver's box is mostly empty), so a grid finds it only
/// on its way to the triangle: rays whose interval ends between the two (here: at their hit,
/// the shadow rays of a surface behind) are left to the BVHs and the treelets.
#[test]
fn far_grazing_rays_at_slivers_agree_across_structures() {
    let mut rng = Rng::lcg(31);
    // A height field of 40 x 40 quads (shared edges and vertices) and a fan of slivers.
    let n = 40;
    let mut field = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            field.push(Vec3::new(i as f32 / n as f32, rng.range(0.0, 0.02), j as f32 / n as f32));
        }
    }
    let at = |i: u32, j: u32| j * (n + 1) + i;
    let quads = (0..n).flat_map(|j| (0..n).map(move |i| (i, j)));
    let field_tris: Vec<[u32; 3]> = quads
        .flat_map(|(i, j)| {
            [[at(i, j), at(i + 1, j), at(i + 1, j + 1)], [at(i, j), at(i + 1, j + 1), at(i, j + 1)]]
        })
        .collect();
    let (mut slivers, mut sliver_tris) = (Vec::new(), Vec::new());
    for k in 0..400u32 {
        let a = rng.vec(0.0, 1.0);
        let b = a + rng.vec(-0.05, 0.05);
        let c = b + rng.vec(-1e-6, 1e-6) + (b - a) * rng.range(-0.5, 0.5);
        slivers.extend([a, b, c]);
        sliver_tris.push([3 * k, 3 * k + 1, 3 * k + 2]);
    }
    let meshes = [
        coray_accel::scene::ArrayMesh { positions: &field, triangles: &field_tris },
        coray_accel::scene::ArrayMesh { positions: &slivers, triangles: &sliver_tris },
    ];
    let instances: Vec<(u32, coray_geom::Transform)> = (0..8)
        .map(|i| {
            let t = TransformChain::new(vec![
                TransformOp::Scale(Vec3::splat(rng.range(0.1, 1.0))),
                TransformOp::Rotate { axis: rng.vec(-1.0, 1.0), degrees: rng.range(0.0, 360.0) },
                TransformOp::Translate(Vec3::new(1.5 * i as f32, 0.0, 0.0) + rng.vec(-0.2, 0.2)),
            ]);
            (i % 2, t.matrix().unwrap())
        })
        .collect();
    let mut scene =
        Scene::from_arrays(Path::new("far"), &meshes, &instances, Vec::new(), Accel::GRIDS).unwrap();
    let key = |h: Option<coray_accel::Hit>| {
        h.map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.instance, h.prim))
    };
    // Rays from far away at points on the triangles' edges and corners (within the rounding
    // of a far origin's transform, 1e-4 or so: beside the slivers, mostly), some along the
    // world's horizontal.
    let mut rays = Vec::new();
    for k in 0..3000 {
        let ii = rng.below(instances.len());
        let mesh = &scene.meshes[scene.instances[ii].mesh as usize];
        let [a, b, c] = mesh.triangle(rng.below(mesh.blob.triangle_count()));
        let (p, q) = [(a, b), (b, c), (c, a)][k % 3];
        let local = if k % 4 == 0 { p } else { p + (q - p) * rng.f() };
        let world = scene.instances[ii].world_from_object().apply_point(local);
        let from = if k % 2 == 0 {
            rng.vec(-1.0, 1.0)
        } else {
            Vec3::new(rng.range(-1.0, 1.0), rng.range(-0.01, 0.01), rng.range(-1.0, 1.0))
        };
        let o = world + from.normalized() * rng.range(20.0, 500.0);
        rays.push(Ray::new(o, world - o + rng.vec(-1e-6, 1e-6)));
    }
    let want: Vec<_> = rays.iter().map(|r| scene.intersect_brute_force(r)).collect();
    // The same rays ending at their hit: the hit counts within them, a moved hit too.
    let (ends, end_want): (Vec<Ray>, Vec<_>) =
        rays.iter().zip(&want).filter_map(|(r, w)| w.map(|h| (Ray { tmax: h.t, ..*r }, Some(h)))).unzip();
    assert_eq!(
        ends.iter().map(|r| key(scene.intersect_brute_force(r))).collect::<Vec<_>>(),
        end_want.iter().map(|w| key(*w)).collect::<Vec<_>>()
    );
    // What plain Moller-Trumbore finds: the rays on which the rule decides.
    let raw = |scene: &Scene, r: &Ray| {
        let mut best: Option<(f32, u32, u32)> = None;
        for (ii, inst) in scene.instances.iter().enumerate() {
            let mesh = &scene.meshes[inst.mesh as usize];
            let mr = inst.object_from_world.apply_ray(r);
            for k in 0..mesh.blob.triangle_count() {
                let [a, b, c] = mesh.triangle(k);
                if let Some(h) = coray_geom::intersect_triangle(&mr, a, b, c) {
                    let id = (h.t, ii as u32, mesh.blob.prim_ids()[k]);
                    if best.is_none_or(|b| id < b) {
                        best = Some(id);
                    }
                }
            }
        }
        best
    };
    let decided = rays
        .iter()
        .zip(&want)
        .filter(|(r, w)| {
            raw(&scene, r).map(|b| (b.0.to_bits(), b.1, b.2))
                != w.map(|h| (h.t.to_bits(), h.instance, h.prim))
        })
        .count();
    let deferred =
        |scene: &Scene, ray: &Ray, any: bool| coray_testkit::objects::deferred_walk(scene, ray, any).0;
    // `batches`: whether the deferred walk is checked too (by mesh voxel without `treelets`).
    let check = |scene: &mut Scene,
                 what: &str,
                 rays: &[Ray],
                 want: &[Option<coray_accel::Hit>],
                 batches: bool,
                 treelets: bool| {
        if treelets {
            scene.prepare_treelets(Some(16));
        }
        let mut ctx = TraceCtx::new(scene);
        for (k, (r, w)) in rays.iter().zip(want).enumerate() {
            assert_eq!(key(scene.intersect(r, &mut ctx)), key(*w), "{what}: ray {k} {r:?}");
            assert_eq!(scene.occluded(r, &mut ctx), w.is_some(), "{what}: occlusion of ray {k} {r:?}");
            if batches {
                assert_eq!(key(deferred(scene, r, false)), key(*w), "{what}: deferred ray {k} {r:?}");
                assert_eq!(
                    deferred(scene, r, true).is_some(),
                    w.is_some(),
                    "{what}: deferred occlusion of ray {k}"
                );
            }
        }
        for (g, group) in rays.chunks(16).enumerate() {
            let (mut got, mut occ) = ([None; 16], [None; 16]);
            if !scene.intersect_packet(group, &mut got, &mut ctx) {
                break; // No packets here (grids at the mesh tier, or this processor).
            }
            assert!(scene.occluded_packet(group, &mut occ, &mut ctx));
            for (k, w) in want[16 * g..16 * g + group.len()].iter().enumerate() {
                assert_eq!(key(got[k]), key(*w), "{what}: packet {g} lane {k}");
                assert_eq!(occ[k].is_some(), w.is_some(), "{what}: packet {g} lane {k}: occlusion");
            }
        }
        if treelets {
            scene.prepare_treelets(None);
        }
    };
    for accel in ["grid", "bvh", "bvh,grid", "grid,bvh"] {
        scene.set_accel(Accel::parse(accel).unwrap());
        check(&mut scene, accel, &rays, &want, true, false);
        check(&mut scene, &format!("{accel}, treelets"), &rays, &want, true, true);
        // Rays that end at their hit, where the mesh tier is a BVH, and batched by treelet.
        if accel.ends_with("bvh") {
            check(&mut scene, &format!("{accel}, ending at the hit"), &ends, &end_want, false, false);
            check(&mut scene, &format!("{accel}, treelets, ending at the hit"), &ends, &end_want, true, true);
        }
    }
    let hits = want.iter().filter(|h| h.is_some()).count();
    assert!(hits > 1200, "{hits} of {} rays hit", rays.len());
    // The rule decided (plain Moller-Trumbore's closest hit is another, or elsewhere) on rays
    // enough to mean something.
    assert!(decided >= 20, "the rule decided {decided} rays");
}

/// Hits the own-box rule moves (`bvh::wide::own_t`) on a long sliver of a flat mesh that lies
/// 1e4 from its origin and is instanced back to the world's: the triangles' boxes are grown for
/// the rounding of such coordinates, far beyond what the instances' world boxes would be grown
/// for the world's. The instances' boxes hold their triangles' grown boxes, so the instance
/// tiers (which keep a hit only from its instance's box, `bvh::wide::counts`) keep every moved
/// hit that brute force keeps, ray by ray and in packets, whether the ray ends at the moved hit,
/// beyond it or an ulp before it.
#[test]
fn moved_hits_in_instances_far_from_their_mesh_origin() {
    let mut rng = Rng::lcg(777);
    let off = Vec3::new(1e4, 0.0, 0.0);
    let (a, b) = (off, Vec3::new(1.0, 0.002, 1.0) + off);
    let c = a + (b - a) * 0.6 + Vec3::new(2e-6, 0.0, -2e-6);
    let mut positions = vec![a, b, c];
    for _ in 0..3000 {
        let p = Vec3::new(rng.range(0.0, 1.0), rng.range(0.0, 0.002), rng.range(0.0, 1.0)) + off;
        positions.extend([p, p + Vec3::new(1e-4, 0.0, 0.0), p + Vec3::new(0.0, 0.0, 1e-4)]);
    }
    let triangles: Vec<[u32; 3]> =
        (0..positions.len() as u32 / 3).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
    let mesh = coray_accel::scene::ArrayMesh { positions: &positions, triangles: &triangles };
    let back = coray_geom::Transform::translate(off * -1.0);
    let instances =
        [(0, back), (0, coray_geom::Transform::translate(off * -1.0 + Vec3::new(0.0, 50.0, 0.0)))];
    let mut scene =
        Scene::from_arrays(Path::new("far-origin"), &[mesh], &instances, Vec::new(), Accel::BVHS).unwrap();
    // Grazing rays at the sliver whose hit the rule moves, each with its interval ending at the
    // moved hit, beyond it and an ulp before it.
    let mut rays = Vec::new();
    while rays.len() < 3 * 400 {
        let target = a + (b - a) * rng.f() + (c - a) * rng.f() - off;
        let az = rng.range(0.0, std::f32::consts::TAU);
        let dir = Vec3::new(az.cos(), rng.range(-0.006, 0.006), az.sin());
        let o = target - dir * rng.range(5.0, 500.0);
        let ray = Ray::new(o, target - o);
        let mr = scene.instances[0].object_from_world.apply_ray(&ray);
        let Some(h) = coray_geom::intersect_triangle(&mr, a, b, c) else { continue };
        let br = coray_accel::bvh::wide::BoxRay::new(&mr);
        let Some(t) =
            coray_accel::bvh::wide::own_t(&br, h.t, a.to_array(), (b - a).to_array(), (c - a).to_array())
        else {
            continue;
        };
        if t != h.t {
            rays.extend([Ray { tmax: t, ..ray }, ray, Ray { tmax: f32::from_bits(t.to_bits() - 1), ..ray }]);
        }
    }
    let want: Vec<_> = rays.iter().map(|r| scene.intersect_brute_force(r)).collect();
    let key = |h: Option<coray_accel::Hit>| {
        h.map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.instance, h.prim))
    };
    let on_sliver = want.iter().filter(|w| w.is_some_and(|h| h.prim == 0)).count();
    assert!(on_sliver > 600, "{on_sliver} of {} rays keep the moved hit", rays.len());
    for accel in ["bvh", "grid,bvh"] {
        scene.set_accel(Accel::parse(accel).unwrap());
        let mut ctx = TraceCtx::new(&scene);
        for (k, (r, w)) in rays.iter().zip(&want).enumerate() {
            assert_eq!(key(scene.intersect(r, &mut ctx)), key(*w), "{accel}: ray {k} {r:?}");
            assert_eq!(scene.occluded(r, &mut ctx), w.is_some(), "{accel}: occlusion of ray {k}");
        }
        for (g, group) in rays.chunks(16).enumerate() {
            let (mut got, mut occ) = ([None; 16], [None; 16]);
            if !scene.intersect_packet(group, &mut got, &mut ctx) {
                break; // No packets on this processor.
            }
            assert!(scene.occluded_packet(group, &mut occ, &mut ctx));
            for (k, w) in want[16 * g..16 * g + group.len()].iter().enumerate() {
                assert_eq!(key(got[k]), key(*w), "{accel}: packet {g} lane {k}");
                assert_eq!(occ[k].is_some(), w.is_some(), "{accel}: packet {g} lane {k}: occlusion");
            }
        }
    }
}

/// A valid world ray whose direction overflows to infinity in an instance's space (a huge
/// direction, an instance shrunk by four): its slab distances are NaN, which enter every box,
/// unused slots' empty ones too. The walk ends there instead of treating the unused slot as a
/// leaf (which indexed past the leaf blocks); the answers are those of brute force, ray by
/// ray and in packets.
#[test]
fn directions_that_overflow_in_an_instance_end_the_walk() {
    let mut rng = Rng::lcg(5);
    let (positions, triangles) = rng.triangle_soup(3000, -0.5, 0.5, 0.05);
    let mesh = coray_accel::scene::ArrayMesh { positions: &positions, triangles: &triangles };
    let shrink = coray_geom::Transform::scale(Vec3::new(0.25, 0.25, 0.25));
    let instances = [(0u32, shrink), (0u32, coray_geom::Transform::translate(Vec3::new(3.0, 0.0, 0.0)))];
    let scene =
        Scene::from_arrays(Path::new("overflow"), &[mesh], &instances, Vec::new(), Accel::BVHS).unwrap();
    let mut ctx = TraceCtx::new(&scene);
    let mut rays = Vec::new();
    for k in 0..64 {
        let d = Vec3::new(1e38, 1e38 * (k % 3) as f32, -1e38 * (k % 5) as f32);
        rays.push(Ray::new(rng.vec(-2.0, 2.0), d));
    }
    for r in &rays {
        let want = scene.intersect_brute_force(r).map(|h| (h.t.to_bits(), h.instance, h.prim));
        assert_eq!(scene.intersect(r, &mut ctx).map(|h| (h.t.to_bits(), h.instance, h.prim)), want, "{r:?}");
        assert_eq!(scene.occluded(r, &mut ctx), want.is_some(), "{r:?}");
    }
    for group in rays.chunks(16) {
        let (mut got, mut occ) = ([None; 16], [None; 16]);
        if scene.intersect_packet(group, &mut got, &mut ctx) {
            assert!(scene.occluded_packet(group, &mut occ, &mut ctx));
            for (k, r) in group.iter().enumerate() {
                let want = scene.intersect_brute_force(r).map(|h| (h.t.to_bits(), h.instance, h.prim));
                assert_eq!(got[k].map(|h| (h.t.to_bits(), h.instance, h.prim)), want, "{r:?}");
                assert_eq!(occ[k].is_some(), want.is_some(), "{r:?}");
            }
        }
    }
}

/// An instance's material: one per mesh where every instance of each mesh has the same (two
/// scene instances of one object, or a binary table's records of it), one per instance where
/// an object places a mesh twice with two materials (its `.object` edited to add the second
/// placement); `material_of` names each instance's own either way, through `<instance>`s and
/// through a table of more records than its loader converts in one block.
#[test]
fn instance_materials_are_per_mesh_unless_a_mesh_has_two() {
    use coray_accel::scene::InstanceMaterials;
    use coray_formats::instances::{write_instance_table, InstanceRecord};
    use coray_formats::object::Material;
    use coray_formats::scene::InstanceTableDef;
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng::lcg(5);
    let mut mesh = random_mesh(&mut rng, 40, "m");
    mesh.material = Some("red".into());
    let materials = vec![Material::default_named("red"), Material::default_named("blue")];
    let model = ImportedModel { meshes: vec![mesh], materials, ..Default::default() };
    let path = dir.path().join("o.object");
    let opts = ConvertOptions { target: 4.0, grid: None, ..Default::default() };
    let resource = objects::convert(&model, &path, opts, "o");
    let by_elements = SceneDef {
        resources: vec![resource.clone()],
        instances: vec![
            objects::instance("o", TransformChain::default()),
            objects::instance(
                "o",
                TransformChain::new(vec![TransformOp::Translate(Vec3::new(30.0, 0.0, 0.0))]),
            ),
        ],
        ..Default::default()
    };
    // 70,000 records: more than one of the loader's blocks of 65,536.
    let records: Vec<InstanceRecord> = (0..70_000)
        .map(|i| {
            let x = (i % 300) as f32 * 30.0;
            let z = (i / 300) as f32 * 30.0;
            InstanceRecord {
                resource: 0,
                rows: [[1.0, 0.0, 0.0, x], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, z]],
            }
        })
        .collect();
    let table = dir.path().join("t.instances");
    write_instance_table(&table, &records).unwrap();
    let by_table = SceneDef {
        resources: vec![resource],
        instance_tables: vec![InstanceTableDef { source: "t.instances".into(), path: table, line: 1 }],
        ..Default::default()
    };
    let names = |s: &Scene| -> Vec<String> {
        (0..s.instances.len() as u32).map(|i| s.materials[s.material_of(i) as usize].name.clone()).collect()
    };
    let load = |def: &SceneDef| Scene::from_def(&dir.path().join("s.scene"), def).unwrap();
    for (def, n) in [(&by_elements, 2), (&by_table, 70_000)] {
        let scene = load(def);
        assert!(matches!(scene.instance_materials, InstanceMaterials::PerMesh(ref v) if v.len() == 1));
        assert_eq!(names(&scene), vec!["o:red".to_string(); n]);
    }
    // The object places its mesh a second time, in blue.
    let text = std::fs::read_to_string(&path).unwrap();
    let placed = text.lines().find(|l| l.trim_start().starts_with("<instance mesh=")).unwrap().to_string();
    let blue = placed.replace("red", "blue");
    assert_ne!(blue, placed, "the placement names its material: {placed}");
    std::fs::write(&path, text.replace(&placed, &format!("{placed}\n{blue}"))).unwrap();
    for (def, n) in [(&by_elements, 2), (&by_table, 70_000)] {
        let scene = load(def);
        assert_eq!(scene.instances.len(), 2 * n);
        assert!(
            matches!(scene.instance_materials, InstanceMaterials::PerInstance(ref v) if v.len() == 2 * n)
        );
        let want: Vec<String> = (0..2 * n).map(|i| ["o:red", "o:blue"][i % 2].to_string()).collect();
        assert_eq!(names(&scene), want);
    }
}
