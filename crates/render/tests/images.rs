//! Rendered images of small analytic scenes against independently computed expectations, and
//! determinism across thread counts.
//!
//! Tolerance: 1e-4 absolute per channel where the expectation is exact (flat surfaces, no
//! interpolation error); the differences come only from f32 rounding and the shadow-ray offset.

use coray_accel::meshconv::ConvertOptions;
use coray_accel::Scene;
use coray_formats::import::{ImportedMesh, ImportedModel};
use coray_formats::object::Material;
use coray_formats::scene::{LightDef, SceneDef};
use coray_formats::view::ViewDef;
use coray_formats::{TransformChain, TransformOp};
use coray_geom::Vec3;
use coray_render::camera::Camera;
use coray_render::direct::{render, RenderOptions};
use coray_testkit::objects;
use std::path::Path;

fn quad(name: &str, half: f32, z: f32, material: &str) -> ImportedMesh {
    ImportedMesh {
        name: name.into(),
        positions: vec![
            Vec3::new(-half, -half, z),
            Vec3::new(half, -half, z),
            Vec3::new(half, half, z),
            Vec3::new(-half, half, z),
        ],
        normals: None,
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        texcoords: None,
        material: Some(material.into()),
    }
}

fn mat(name: &str) -> Material {
    Material {
        name: name.into(),
        ambient: Vec3::new(1.0, 0.5, 0.25),
        diffuse: Vec3::new(0.5, 0.25, 1.0),
        specular: Vec3::new(0.3, 0.3, 0.3),
        emission: Vec3::new(0.05, 0.0, 0.0),
        shininess: 10.0,
        texture: None,
    }
}

fn light(p: Vec3) -> LightDef {
    LightDef::point(p, Vec3::splat(0.1), Vec3::new(1.0, 0.9, 0.8), Vec3::ONE)
}

fn scene_of(
    dir: &Path,
    meshes: Vec<ImportedMesh>,
    transforms: Vec<TransformChain>,
    lights: Vec<LightDef>,
) -> Scene {
    let model = ImportedModel { meshes, materials: vec![mat("m")], textures: Vec::new(), warnings: vec![] };
    let opts = ConvertOptions { target: 1.0, grid: None, ..Default::default() };
    let def = SceneDef {
        grid: None,
        resources: vec![objects::convert(&model, &dir.join("o.object"), opts, "o")],
        instances: transforms.into_iter().map(|t| objects::instance("o", t)).collect(),
        instance_tables: Vec::new(),
        lights,
    };
    Scene::from_def(&dir.join("s.scene"), &def).unwrap()
}

/// The floor: a 20 x 20 square at z = 0 (normal +z), once, lit by one light at (3, 2, 5).
fn lit_floor(dir: &Path) -> (Scene, LightDef) {
    let l = light(Vec3::new(3.0, 2.0, 5.0));
    let scene = scene_of(dir, vec![quad("floor", 10.0, 0.0, "m")], vec![TransformChain::default()], vec![l]);
    (scene, l)
}

fn view(w: u32, h: u32, fov: f32, ms: u32, eye_z: f32) -> ViewDef {
    ViewDef {
        width: w,
        height: h,
        fov,
        near: 0.1,
        multisample: ms,
        camera: TransformChain::new(vec![TransformOp::Translate(Vec3::new(0.0, 0.0, -eye_z))]),
        output: None,
        output_path: None,
    }
}

/// The expected colour of the plane z = 0 (normal +z) seen from `eye` at a point `p`, lit by
/// `l` with nothing in between: the formula written out independently of the renderer.
fn expected_plane(p: Vec3, eye: Vec3, l: &LightDef, m: &Material) -> Vec3 {
    let n = Vec3::new(0.0, 0.0, 1.0);
    let ld = (l.position().unwrap() - p).normalized();
    let v = (eye - p).normalized();
    let ndl = n.dot(ld).max(0.0);
    let r = n * (2.0 * ndl) - ld;
    let spec = if ndl > 0.0 { r.dot(v).max(0.0).powf(m.shininess) } else { 0.0 };
    m.emission
        + l.ambient.mul_elem(m.ambient)
        + l.diffuse.mul_elem(m.diffuse) * ndl
        + l.specular.mul_elem(m.specular) * spec
}

/// Where the camera's sub-sample ray meets the plane z = 0 (camera at (0, 0, eye_z) looking down -z).
#[allow(clippy::too_many_arguments)]
fn plane_point(x: u32, y: u32, sx: u32, sy: u32, n: u32, w: u32, h: u32, fov: f32, eye_z: f32) -> Vec3 {
    let t = (fov.to_radians() / 2.0).tan();
    let fx = (x as f32 + (sx as f32 + 0.5) / n as f32) / w as f32 * 2.0 - 1.0;
    let fy = 1.0 - (y as f32 + (sy as f32 + 0.5) / n as f32) / h as f32 * 2.0;
    Vec3::new(fx * t * w as f32 / h as f32 * eye_z, fy * t * eye_z, 0.0)
}

#[test]
fn lit_plane_matches_the_formula_at_every_multisample_setting() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, l) = lit_floor(dir.path());
    let m = mat("m");
    let (w, h, fov, ez) = (40, 30, 90.0, 10.0);
    for ms in 0..=2 {
        let v = view(w, h, fov, ms, ez);
        let out = render(&scene, &Camera::from_view(&v), &RenderOptions::default(), &|_| {});
        let n = 1u32 << ms;
        let mut checked = 0;
        for y in 0..h {
            for x in 0..w {
                let mut want = Vec3::ZERO;
                let mut inside = true;
                for sy in 0..n {
                    for sx in 0..n {
                        let p = plane_point(x, y, sx, sy, n, w, h, fov, ez);
                        inside &= p.x.abs() < 9.9 && p.y.abs() < 9.9;
                        want += expected_plane(p, Vec3::new(0.0, 0.0, ez), &l, &m);
                    }
                }
                if !inside {
                    continue;
                }
                let want = want / (n * n) as f32;
                let got = out.image.pixel(x, y);
                for k in 0..3 {
                    assert!(
                        (got[k] - want[k]).abs() < 1e-4,
                        "ms {ms} pixel ({x}, {y}) channel {k}: {} vs {}",
                        got[k],
                        want[k]
                    );
                }
                checked += 1;
            }
        }
        assert!(checked > 500);
    }
}

#[test]
fn hard_shadow_falls_where_geometry_says() {
    // Light straight above at z = 6, a 2 x 2 occluder at z = 2: its shadow on the floor is the
    // square |x|, |y| < 1.5. From the eye at z = 10 the occluder hides the floor inside 1.25.
    let dir = tempfile::tempdir().unwrap();
    let l = light(Vec3::new(0.0, 0.0, 6.0));
    let scene = scene_of(
        dir.path(),
        vec![quad("floor", 10.0, 0.0, "m"), quad("occluder", 1.0, 2.0, "m")],
        vec![TransformChain::default()],
        vec![l],
    );
    let m = mat("m");
    let (w, h, fov, ez) = (160, 160, 30.0, 10.0);
    let out = render(&scene, &Camera::from_view(&view(w, h, fov, 0, ez)), &RenderOptions::default(), &|_| {});
    let ambient_only = m.emission + l.ambient.mul_elem(m.ambient);
    let (mut shadowed, mut lit) = (0, 0);
    for y in 0..h {
        for x in 0..w {
            let p = plane_point(x, y, 0, 0, 1, w, h, fov, ez);
            let r = p.x.abs().max(p.y.abs());
            let got = Vec3::from_slice(out.image.pixel(x, y));
            if r > 1.3 && r < 1.45 {
                assert!(
                    (got - ambient_only).abs().max_elem() < 1e-5,
                    "({x}, {y}) at r={r} should be in shadow: {got:?}"
                );
                shadowed += 1;
            } else if r > 1.55 {
                let want = expected_plane(p, Vec3::new(0.0, 0.0, ez), &l, &m);
                assert!(
                    (got - want).abs().max_elem() < 1e-4,
                    "({x}, {y}) at r={r} should be lit: {got:?} vs {want:?}"
                );
                lit += 1;
            }
        }
    }
    assert!(shadowed > 100 && lit > 1000, "{shadowed} shadowed, {lit} lit pixels checked");
}

#[test]
fn instance_transforms_move_geometry_and_normals() {
    // The floor tipped over and moved away, then brought back by an instance's inverse chain:
    // renders like the untransformed floor. Pixel (19, 14) looks exactly along the diagonal the
    // two triangles share, which plain Moller-Trumbore misses there after the transforms.
    let dir = tempfile::tempdir().unwrap();
    let (plain, l) = lit_floor(dir.path());
    let dir2 = tempfile::tempdir().unwrap();
    let moved = TransformChain::new(vec![
        TransformOp::Rotate { axis: Vec3::new(1.0, 2.0, 0.5), degrees: 73.0 },
        TransformOp::Translate(Vec3::new(4.0, -3.0, 2.0)),
        TransformOp::Invert,
        TransformOp::Rotate { axis: Vec3::new(0.0, 0.0, 1.0), degrees: 90.0 },
    ]);
    // Pre-apply the forward part to the mesh so that the chain brings it back to z = 0, turned
    // by 90 degrees about z (the square looks the same).
    let fwd = TransformChain::new(moved.ops[..2].to_vec()).matrix().unwrap();
    let mut q = quad("floor", 10.0, 0.0, "m");
    for p in &mut q.positions {
        *p = fwd.apply_point(*p);
    }
    let back = scene_of(dir2.path(), vec![q], vec![moved], vec![l]);
    let v = view(40, 30, 90.0, 0, 10.0);
    let a = render(&plain, &Camera::from_view(&v), &RenderOptions::default(), &|_| {});
    let b = render(&back, &Camera::from_view(&v), &RenderOptions::default(), &|_| {});
    let mut diff = 0f32;
    for y in 2..28 {
        for x in 2..38 {
            for k in 0..3 {
                diff = diff.max((a.image.pixel(x, y)[k] - b.image.pixel(x, y)[k]).abs());
            }
        }
    }
    assert!(diff < 1e-3, "max difference {diff}");
}

#[test]
fn image_does_not_depend_on_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let l = light(Vec3::new(3.0, 2.0, 5.0));
    let mut meshes = vec![quad("floor", 10.0, 0.0, "m")];
    // Some clutter for shadows.
    for i in 0..6 {
        let mut q = quad(&format!("c{i}"), 1.0 + i as f32 * 0.2, 1.0 + i as f32 * 0.5, "m");
        for p in &mut q.positions {
            *p += Vec3::new(i as f32 - 3.0, (i % 2) as f32, 0.0);
        }
        meshes.push(q);
    }
    let scene = scene_of(
        dir.path(),
        meshes,
        vec![
            TransformChain::default(),
            TransformChain::new(vec![TransformOp::Translate(Vec3::new(1.0, 1.0, 0.5))]),
        ],
        vec![l, light(Vec3::new(-4.0, 1.0, 3.0))],
    );
    let cam = Camera::from_view(&view(64, 48, 70.0, 1, 12.0));
    let images: Vec<Vec<u32>> = [1, 2, 3]
        .iter()
        .map(|&n| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
            let opts = RenderOptions { tile: 7, ..Default::default() };
            pool.install(|| render(&scene, &cam, &opts, &|_| {}))
                .image
                .data
                .iter()
                .map(|v| v.to_bits())
                .collect()
        })
        .collect();
    assert_eq!(images[0], images[1]);
    assert_eq!(images[0], images[2]);
}

/// pbrt's smoothstep, written out again: 0 at or below `a`, 1 at or above `b`.
fn smooth(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Whether the segment from `p` along `d` (to `p + d`) passes through the square
/// `|x|, |y| < half` at height `z`.
fn crosses_square(p: Vec3, d: Vec3, half: f32, z: f32) -> bool {
    let s = (z - p.z) / d.z;
    if !(s > 0.0 && s < 1.0) {
        return false;
    }
    let q = p + d * s;
    q.x.abs() < half && q.y.abs() < half
}

/// A spot, a directional and an environment light over a floor with an occluder above it: every
/// floor pixel against the formula written out here (the spot's cone and smoothstep falloff,
/// the directional light's shadow cast along its direction, the environment's unshadowed
/// diffuse term), the pixels that see nothing show the environment, and the deferred tracer
/// gives the same image bit for bit.
#[test]
fn spot_directional_and_environment_lights_match_the_formula() {
    use coray_formats::scene::LightKind;
    let dir = tempfile::tempdir().unwrap();
    let spot = LightDef {
        kind: LightKind::Spot {
            position: Vec3::new(0.0, 0.0, 8.0),
            direction: Vec3::new(0.0, 0.0, -1.0),
            inner_degrees: 15.0,
            outer_degrees: 25.0,
        },
        ambient: Vec3::splat(0.02),
        diffuse: Vec3::new(0.6, 0.5, 0.4),
        specular: Vec3::splat(0.3),
    };
    let sun = LightDef {
        kind: LightKind::Directional { direction: Vec3::new(-1.0, 0.0, -1.0) },
        ambient: Vec3::splat(0.01),
        diffuse: Vec3::new(0.2, 0.3, 0.2),
        specular: Vec3::splat(0.1),
    };
    let sky = LightDef {
        kind: LightKind::Environment,
        ambient: Vec3::ZERO,
        diffuse: Vec3::new(0.1, 0.15, 0.2),
        specular: Vec3::ZERO,
    };
    let lights = vec![spot, sun, sky];
    let scene = scene_of(
        dir.path(),
        vec![quad("floor", 6.0, 0.0, "m"), quad("occluder", 1.0, 2.0, "m")],
        vec![TransformChain::default()],
        lights.clone(),
    );
    let m = mat("m");
    let (w, h, fov, ez) = (120, 120, 90.0, 10.0);
    let eye = Vec3::new(0.0, 0.0, ez);
    let cam = Camera::from_view(&view(w, h, fov, 0, ez));
    let out = render(&scene, &cam, &RenderOptions::default(), &|_| {});
    let n = Vec3::new(0.0, 0.0, 1.0);
    let (mut floor, mut sky_px, mut spot_edge, mut sun_shadow) = (0, 0, 0, 0);
    for y in 0..h {
        for x in 0..w {
            let p = plane_point(x, y, 0, 0, 1, w, h, fov, ez);
            let got = Vec3::from_slice(out.image.pixel(x, y));
            if p.x.abs().max(p.y.abs()) > 6.05 {
                assert_eq!(got, sky.diffuse, "({x}, {y}) sees nothing: the environment");
                sky_px += 1;
                continue;
            }
            // Off the floor's edge, where the occluder hides it from the eye, or near a shadow's
            // edge: not checked.
            if p.x.abs().max(p.y.abs()) > 5.95 || crosses_square(eye, p - eye, 1.05, 2.0) {
                continue;
            }
            let near_edge = |to: Vec3| crosses_square(p, to, 1.05, 2.0) != crosses_square(p, to, 0.95, 2.0);
            let mut want = m.emission;
            for l in &lights {
                want += l.ambient.mul_elem(m.ambient);
                let (to, f) = match l.kind {
                    LightKind::Environment => {
                        want += l.diffuse.mul_elem(m.diffuse);
                        continue;
                    }
                    LightKind::Spot { position, direction, inner_degrees, outer_degrees } => {
                        let to = position - p;
                        let cos = (-to.normalized()).dot(direction.normalized());
                        let f =
                            smooth(outer_degrees.to_radians().cos(), inner_degrees.to_radians().cos(), cos);
                        if f > 0.0 && f < 1.0 {
                            spot_edge += 1;
                        }
                        (to, f)
                    }
                    LightKind::Directional { direction } => (-direction.normalized() * 100.0, 1.0),
                    LightKind::Point { .. } => unreachable!(),
                };
                if near_edge(to) {
                    want = Vec3::splat(f32::NAN);
                    break;
                }
                if crosses_square(p, to, 1.0, 2.0) {
                    if matches!(l.kind, LightKind::Directional { .. }) {
                        sun_shadow += 1;
                    }
                    continue;
                }
                let ld = to.normalized();
                let ndl = n.dot(ld);
                if f <= 0.0 || ndl <= 0.0 {
                    continue;
                }
                let r = n * (2.0 * ndl) - ld;
                let spec = r.dot((eye - p).normalized()).max(0.0).powf(m.shininess);
                want += (l.diffuse.mul_elem(m.diffuse) * ndl + l.specular.mul_elem(m.specular) * spec) * f;
            }
            if !want.is_finite() {
                continue;
            }
            assert!((got - want).abs().max_elem() < 1e-4, "({x}, {y}) at {p:?}: {got:?} vs {want:?}");
            floor += 1;
        }
    }
    assert!(
        floor > 4000 && sky_px > 2000 && spot_edge > 300 && sun_shadow > 100,
        "{floor} floor, {sky_px} sky, {spot_edge} spot-edge, {sun_shadow} sun-shadowed pixels checked"
    );
    // The deferred tracer: the same image, bit for bit.
    let mut co = coray_coproc::cpu::CpuCoprocessor::new(None);
    let dopts = coray_render::deferred::DeferredOptions { pass_rays: 4096, ..Default::default() };
    let (img, _) =
        coray_render::deferred::render(&scene, &cam, &RenderOptions::default(), &dopts, &mut co, &|_| {})
            .unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(bits(&img.data) == bits(&out.image.data), "the deferred image differs");
}

/// The direct tracer's tiles shade many hits at once (`shade::prepare_many`, structures of
/// arrays) and the deferred tracer one at a time (`shade::prepare`): the same colours for
/// every pattern of blocked shadow rays and the same shadow rays, bit for bit, on the dragons
/// scene's hits (its BVHs' blocks and shading tables) under lights of every kind, misses
/// interleaved, in batches that end part way.
#[test]
fn hits_shaded_at_once_equal_hits_shaded_one_by_one() {
    use coray_formats::scene::LightKind;
    use coray_render::shade::{prepare, prepare_many, Terms};
    let dir = tempfile::tempdir().unwrap();
    let (mut scene, cam) = coray_testkit::generated::load("dragons", dir.path(), 0.25, (64, 48, 1));
    let c = scene.bounds.center();
    let e = scene.bounds.extent();
    scene.lights.extend([
        LightDef {
            kind: LightKind::Spot {
                position: c + Vec3::new(0.0, e.y, 0.0),
                direction: Vec3::new(0.1, -1.0, 0.2),
                inner_degrees: 20.0,
                outer_degrees: 35.0,
            },
            ambient: Vec3::splat(0.02),
            diffuse: Vec3::new(0.6, 0.5, 0.4),
            specular: Vec3::splat(0.3),
        },
        LightDef {
            kind: LightKind::Directional { direction: Vec3::new(-1.0, -0.5, -1.0) },
            ambient: Vec3::splat(0.01),
            diffuse: Vec3::new(0.2, 0.3, 0.2),
            specular: Vec3::splat(0.1),
        },
        LightDef {
            kind: LightKind::Environment,
            ambient: Vec3::splat(0.03),
            diffuse: Vec3::new(0.1, 0.15, 0.2),
            specular: Vec3::ZERO,
        },
    ]);
    let nl = scene.lights.len();
    assert!(scene.lights.iter().any(|l| matches!(l.kind, LightKind::Point { .. })));
    let mut ctx = coray_accel::TraceCtx::new(&scene);
    let mut rng = coray_testkit::Rng::xorshift(7);
    let rays: Vec<_> = (0..6000)
        .map(|_| {
            let (x, y) = (rng.below(cam.width as usize) as u32, rng.below(cam.height as usize) as u32);
            cam.ray(x, y, 0, 0)
        })
        .collect();
    let hits: Vec<_> = rays.iter().map(|r| scene.intersect(r, &mut ctx)).collect();
    let (found, missed) = (hits.iter().flatten().count(), hits.iter().filter(|h| h.is_none()).count());
    assert!(found > 1200 && missed > 100, "{found} hits, {missed} misses");
    let mut terms = Terms::default();
    // Lengths that are not a multiple of the lanes, from a reused buffer.
    for range in [0..1usize, 0..rays.len(), 17..1200, 5..6] {
        prepare_many(&scene, &rays[range.clone()], &hits[range.clone()], 1.0, &mut terms);
        let mut shadow = vec![Vec::new(); nl];
        let mut k = 0;
        for (r, h) in rays[range.clone()].iter().zip(&hits[range.clone()]) {
            let Some(h) = h else { continue };
            let sp = prepare(&scene, r, h, 1.0);
            for pattern in [0u32, !0, 0b0101, 0b1010, rng.next_u32()] {
                let a = sp.finish(|l| pattern >> l & 1 != 0);
                let b = terms.finish(k, |l| pattern >> l & 1 != 0);
                assert_eq!(
                    a.to_array().map(f32::to_bits),
                    b.to_array().map(f32::to_bits),
                    "hit {k}, pattern {pattern:b}"
                );
            }
            for (l, t) in sp.lights.iter().enumerate() {
                if let Some((_, _, ray)) = t.lit {
                    shadow[l].push(((k * nl + l) as u32, ray));
                }
            }
            k += 1;
        }
        assert_eq!(k, terms.hits());
        let mut lit = 0;
        for (l, want) in shadow.iter().enumerate() {
            let (rays, entries) = terms.shadow(l);
            let bits = |(e, r): &(u32, coray_geom::Ray)| {
                let f = [r.origin.to_array(), r.dir.to_array(), [r.tmin, r.tmax, 0.0]];
                (*e, f.map(|v| v.map(f32::to_bits)))
            };
            let got: Vec<_> = entries.iter().copied().zip(rays.iter().copied()).map(|x| bits(&x)).collect();
            assert!(got == want.iter().map(bits).collect::<Vec<_>>(), "light {l}'s shadow rays differ");
            lit += want.len();
        }
        assert!(k < 100 || lit > k, "{lit} lit terms of {k} hits");
    }
}
