//! The BVH builder and layouts on awkward input: `validate()` after every build, and wide
//! traversal against brute force over raw triangle lists (degenerate, NaN, coincident).

use coray_accel::bvh::build::{BuildParams, Bvh, MAX_DEPTH};
use coray_accel::bvh::mesh::triangle_box;
use coray_accel::bvh::{InstanceBvh, MeshBvh, SourceTri, Width};
use coray_geom::{intersect_triangle, Aabb, Ray, Vec3};
use coray_testkit::Rng;

fn tris_from(corners: Vec<[Vec3; 3]>) -> Vec<SourceTri> {
    corners.into_iter().enumerate().map(|(i, c)| SourceTri { corners: c, prim: i as u32 }).collect()
}

fn boxes(tris: &[SourceTri]) -> Vec<Aabb> {
    tris.iter().map(|t| triangle_box(&t.corners)).collect()
}

fn brute(tris: &[SourceTri], r: &Ray) -> Option<(u32, u32, u32)> {
    let mut best: Option<(f32, u32, f32, f32)> = None;
    for t in tris {
        if let Some(h) = intersect_triangle(r, t.corners[0], t.corners[1], t.corners[2]) {
            if best.is_none_or(|(bt, bp, _, _)| h.t < bt || (h.t == bt && t.prim < bp)) {
                best = Some((h.t, t.prim, h.u, h.v));
            }
        }
    }
    best.map(|(t, p, u, v)| (t.to_bits(), p, u.to_bits() ^ v.to_bits()))
}

fn check_all_layouts(tris: &[SourceTri], rays: &[Ray]) {
    let bin = Bvh::build(&boxes(tris), BuildParams::TRIANGLES);
    bin.validate(&boxes(tris), BuildParams::TRIANGLES).unwrap();
    for width in [Width::W8, Width::W4] {
        for simd in [true, false] {
            let mut b = MeshBvh::from_binary(&bin, tris, width);
            b.set_simd(simd);
            b.validate().unwrap();
            for r in rays {
                let mut tests = 0;
                let got = b
                    .intersect::<false>(r, &mut tests)
                    .map(|(h, _, p)| (h.t.to_bits(), p, h.u.to_bits() ^ h.v.to_bits()));
                let want = brute(tris, r);
                assert_eq!(got, want, "{width:?} simd {simd}: ray {r:?}");
                assert_eq!(
                    b.intersect::<true>(r, &mut tests).is_some(),
                    want.is_some(),
                    "any-hit {width:?} {r:?}"
                );
            }
        }
    }
}

fn random_rays(rng: &mut Rng, n: usize) -> Vec<Ray> {
    (0..n)
        .map(|i| {
            let o = rng.vec(-20.0, 20.0);
            match i % 3 {
                0 => Ray::new(o, (rng.vec(-3.0, 3.0) - o).normalized()),
                1 => Ray::with_interval(rng.vec(-3.0, 3.0), rng.vec(-1.0, 1.0), 0.5, 8.0),
                _ => Ray::new(Vec3::new(o.x.round(), o.y.round(), -30.0), Vec3::new(0.0, 0.0, 1.0)),
            }
        })
        .collect()
}

#[test]
fn random_soup_agrees_with_brute_force() {
    let mut rng = Rng::lcg(11);
    let corners: Vec<[Vec3; 3]> = (0..3000)
        .map(|i| {
            let c = if i % 7 == 0 { rng.vec(-8.0, 8.0) } else { rng.vec(-2.0, 2.0) };
            let s = if i % 31 == 0 { 5.0 } else { 0.3 };
            [c + rng.vec(-s, s), c + rng.vec(-s, s), c + rng.vec(-s, s)]
        })
        .collect();
    let tris = tris_from(corners);
    let rays = random_rays(&mut rng, 3000);
    check_all_layouts(&tris, &rays);
}

#[test]
fn grid_of_axis_aligned_squares_and_shared_edges() {
    // A 20x20 grid of unit squares (two triangles each) in the plane z = 0: rays through the
    // shared edges and corners, and rays lying in the plane.
    let mut corners = Vec::new();
    for j in 0..20 {
        for i in 0..20 {
            let p = |x: i32, y: i32| Vec3::new(x as f32, y as f32, 0.0);
            corners.push([p(i, j), p(i + 1, j), p(i + 1, j + 1)]);
            corners.push([p(i, j), p(i + 1, j + 1), p(i, j + 1)]);
        }
    }
    let tris = tris_from(corners);
    let mut rays = Vec::new();
    for k in 0..400 {
        let (x, y) = ((k % 21) as f32, (k / 21) as f32 * 0.5);
        rays.push(Ray::new(Vec3::new(x, y, 5.0), Vec3::new(0.0, 0.0, -1.0)));
        rays.push(Ray::new(Vec3::new(x + 0.5, y, -5.0), Vec3::new(0.01, 0.0, 1.0)));
        rays.push(Ray::new(Vec3::new(-1.0, y, 0.0), Vec3::new(1.0, 0.0, 0.0)));
        // From far away with long, slanted directions, at the shared edges: t is large and its
        // rounding moves the hit by more than any spatial padding (found on the colony scene).
        let o = Vec3::new(x * 0.7 - 9000.0, y + 7000.0, 20000.0 + x);
        let d = (Vec3::new(x, y, 0.0) - o) * (1.0 / 577.3);
        rays.push(Ray::new(o, d));
        rays.push(Ray::new(o, d * 31.0));
    }
    check_all_layouts(&tris, &rays);
}

#[test]
fn degenerate_nan_and_coincident_triangles() {
    let mut rng = Rng::lcg(3);
    let mut corners = Vec::new();
    // 500 copies of one triangle (every centroid equal: median splits), points, slivers.
    let t = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)];
    corners.extend(std::iter::repeat_n(t, 500));
    for _ in 0..200 {
        let p = rng.vec(-3.0, 3.0);
        corners.push([p, p, p]);
        corners.push([p, p + Vec3::new(1.0, 0.0, 0.0), p + Vec3::new(2.0, 0.0, 0.0)]);
    }
    corners.push([Vec3::new(f32::NAN, 0.0, 0.0), Vec3::ONE, Vec3::ZERO]);
    corners.push([Vec3::new(f32::INFINITY, 0.0, 0.0), Vec3::ONE, Vec3::ZERO]);
    let tris = tris_from(corners);
    let bx = boxes(&tris);
    let bin = Bvh::build(&bx, BuildParams::TRIANGLES);
    bin.validate(&bx, BuildParams::TRIANGLES).unwrap();
    assert_eq!(bin.order.len(), tris.len() - 2, "the two non-finite triangles are left out");
    let rays = random_rays(&mut rng, 1000);
    check_all_layouts(&tris, &rays);
}

#[test]
fn empty_single_and_deep_inputs() {
    let empty = Bvh::build(&[], BuildParams::TRIANGLES);
    empty.validate(&[], BuildParams::TRIANGLES).unwrap();
    let b = MeshBvh::build(&[], Width::W8);
    b.validate().unwrap();
    assert!(b.intersect::<false>(&Ray::new(Vec3::ZERO, Vec3::ONE), &mut 0).is_none());
    let one =
        tris_from(vec![[Vec3::new(-1.0, -1.0, 1.0), Vec3::new(1.0, -1.0, 1.0), Vec3::new(0.0, 1.0, 1.0)]]);
    check_all_layouts(
        &one,
        &[Ray::new(Vec3::ZERO, Vec3::new(0.0, 0.0, 1.0)), Ray::new(Vec3::ZERO, Vec3::new(0.0, 0.0, -1.0))],
    );
    // Exponentially spread boxes make SAH trees lopsided; the depth stays bounded.
    let bx: Vec<Aabb> = (0..2000)
        .map(|i| {
            let x = 1.01f32.powi(i);
            Aabb::new(Vec3::new(x, 0.0, 0.0), Vec3::new(x * 1.001, 1.0, 1.0))
        })
        .collect();
    let bin = Bvh::build(&bx, BuildParams::INSTANCES);
    bin.validate(&bx, BuildParams::INSTANCES).unwrap();
    assert!(bin.depth() <= MAX_DEPTH);
}

#[test]
fn validate_catches_broken_trees() {
    let mut rng = Rng::lcg(5);
    let bx: Vec<Aabb> = (0..100)
        .map(|_| {
            let p = rng.vec(0.0, 10.0);
            Aabb::new(p, p + Vec3::ONE)
        })
        .collect();
    let good = Bvh::build(&bx, BuildParams::TRIANGLES);
    good.validate(&bx, BuildParams::TRIANGLES).unwrap();
    let mut shrunk = good.clone();
    shrunk.nodes[0].max[0] -= 1.0;
    assert!(shrunk.validate(&bx, BuildParams::TRIANGLES).is_err());
    let mut dup = good.clone();
    dup.order[1] = dup.order[0];
    assert!(dup.validate(&bx, BuildParams::TRIANGLES).is_err());
    let mut cyc = good.clone();
    let i = cyc.nodes.iter().position(|n| !n.is_leaf() && n.first > 1).unwrap();
    cyc.nodes[i].first = 0;
    assert!(cyc.validate(&bx, BuildParams::TRIANGLES).is_err());
}

#[test]
fn instance_walk_visits_exactly_the_boxes_a_ray_enters() {
    let mut rng = Rng::lcg(9);
    let bx = random_boxes(&mut rng, 300, 10.0, (0.1, 3.0));
    let ib = InstanceBvh::build(&bx);
    ib.binary(bx.len(), |i| bx[i]).validate(&bx, BuildParams::INSTANCES).unwrap();
    for r in random_rays(&mut rng, 500) {
        let mut got = Vec::new();
        ib.walk(&r, r.tmax, |i, _, _| {
            got.push(i);
            false
        });
        got.sort();
        let want: Vec<u32> =
            (0..bx.len() as u32).filter(|&i| bx[i as usize].intersect_ray(&r).is_some()).collect();
        // The walk is conservative: it visits every box the exact test enters, and at most a
        // few more that the ray grazes.
        for w in &want {
            assert!(got.contains(w), "box {w} missed by {r:?}");
        }
        assert!(got.len() <= want.len() + 2, "{} visited, {} entered", got.len(), want.len());
    }
}

/// A compact tree (leaves of up to four instances, a coarsened binary tree) walks every
/// instance whose box a ray enters, each once, and its leaf order names each instance once.
#[test]
fn a_compact_instance_tree_visits_every_box_a_ray_enters_once() {
    let mut rng = Rng::lcg(19);
    let bx = random_boxes(&mut rng, 2000, 10.0, (0.1, 2.0));
    let plain = Bvh::build(&bx, BuildParams::INSTANCES);
    for group in [2, 3, 4] {
        let coarse = plain.clone().coarsened(group);
        coarse.validate(&bx, BuildParams { max_leaf: group as usize, ..BuildParams::INSTANCES }).unwrap();
        assert_eq!(coarse.order, plain.order);
        assert!(coarse.nodes.len() < plain.nodes.len() * 2 / 3, "{group}: {} nodes", coarse.nodes.len());
        assert!(coarse.nodes.iter().any(|n| n.count == group));
        let ib = InstanceBvh::build_grouped(bx.len(), |i| bx[i], group);
        let order = ib.leaves.as_ref().expect("a compact tree has a leaf order");
        let mut sorted = order.to_vec();
        sorted.sort();
        assert_eq!(sorted, (0..bx.len() as u32).collect::<Vec<_>>());
        let one = InstanceBvh::build(&bx);
        assert!(ib.tree.nodes.len() * 3 < one.tree.nodes.len() * 2, "{group}: {} nodes", ib.tree.nodes.len());
        for r in random_rays(&mut rng, 300) {
            let mut got = Vec::new();
            ib.walk(&r, r.tmax, |i, _, _| {
                got.push(i);
                false
            });
            got.sort();
            let len = got.len();
            got.dedup();
            assert_eq!(got.len(), len, "an instance visited twice");
            for w in (0..bx.len() as u32).filter(|&i| bx[i as usize].intersect_ray(&r).is_some()) {
                assert!(got.contains(&w), "{group}: box {w} missed by {r:?}");
            }
        }
    }
    // A group of one is the plain tree.
    assert!(plain.clone().coarsened(1) == plain);
}

/// Large builds go parallel inside (binning, bounds, subtrees): the tree is the same on one
/// thread and on several.
#[test]
fn a_large_build_is_the_same_tree_on_one_thread_and_on_four() {
    let bx = random_boxes(&mut Rng::lcg(31), 300_000, 1000.0, (0.01, 5.0));
    let build = |threads: usize, params: BuildParams| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| Bvh::build(&bx, params))
    };
    for params in [BuildParams::INSTANCES, BuildParams::TRIANGLES] {
        let (one, four) = (build(1, params), build(4, params));
        assert!(one == four, "the trees differ");
        one.validate(&bx, params).unwrap();
    }
}

/// `n` boxes with corners in `[-reach, reach]` and sides in `side`.
fn random_boxes(rng: &mut Rng, n: usize, reach: f32, side: (f32, f32)) -> Vec<Aabb> {
    (0..n)
        .map(|_| {
            let p = rng.vec(-reach, reach);
            Aabb::new(p, p + rng.vec(side.0, side.1))
        })
        .collect()
}
