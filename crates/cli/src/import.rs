//! `coray import`: a glTF 2.0 scene into our formats. Each glTF mesh goes through meshconv's
//! pipeline (an `.object`, mesh blobs and stored BVHs); the scene file places one instance per
//! node that uses it (its world transform as a `matrix`), with the file's lights (or one beside
//! the camera); the view is the file's first camera (or `--camera N`), else one framing the
//! scene.

use anyhow::{bail, Context, Result};
use coray_accel::meshconv::{convert_model, ConvertOptions};
use coray_formats::import::gltf::{place_directional, read_gltf};
use coray_formats::scene::{write_scene, InstanceDef, LightDef, ResourceDef, SceneDef};
use coray_formats::view::{write_view, ViewDef};
use coray_formats::{TransformChain, TransformOp};
use coray_geom::{Transform, Vec3};
use std::path::Path;
use std::time::Instant;

/// What `coray import` is asked for.
pub struct ImportArgs<'a> {
    pub input: &'a Path,
    pub output: &'a Path,
    pub camera: Option<usize>,
    pub size: Option<(u32, u32)>,
    pub multisample: u32,
}

/// The matrix op of a transform (its rows rounded to `f32`).
fn matrix(t: &Transform) -> TransformOp {
    TransformOp::Matrix(t.rows_f32())
}

/// A file name from a name in the glTF (letters, digits, `-`, `_`), unique among `used`.
fn file_name(name: &str, used: &mut std::collections::HashSet<String>) -> String {
    let base: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
        .collect();
    let base = if base.is_empty() { "mesh".to_owned() } else { base };
    let (mut n, mut name) = (2, base.clone());
    while !used.insert(name.clone()) {
        name = format!("{base}.{n}");
        n += 1;
    }
    name
}

pub fn import(a: &ImportArgs) -> Result<()> {
    let t0 = Instant::now();
    let ext = a.input.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("gltf" | "glb")) {
        bail!("{}: expected a .gltf or .glb file (pbrt-v4 import is not written yet)", a.input.display());
    }
    if a.multisample > 2 {
        bail!("--multisample must be 0, 1 or 2");
    }
    let mut scene = read_gltf(a.input)?;
    place_directional(&mut scene);
    for w in &scene.warnings {
        eprintln!("coray: warning: {w}");
    }
    if scene.instances.is_empty() {
        bail!("{}: the scene places no triangle meshes", a.input.display());
    }
    let stem =
        a.input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
    let dir = a.output;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // One object per glTF mesh that some node places.
    let mut used = std::collections::HashSet::new();
    let mut def = SceneDef::default();
    let mut ids = vec![None; scene.objects.len()];
    let mut triangles = 0u64;
    for &(obj, _) in &scene.instances {
        if ids[obj].is_some() {
            continue;
        }
        let (name, model) = &scene.objects[obj];
        let id = file_name(name, &mut used);
        let file = dir.join(format!("{id}.object"));
        convert_model(model, &file, ConvertOptions::default(), &mut |_, _| None)
            .with_context(|| format!("converting mesh \"{name}\""))?;
        triangles += model.meshes.iter().map(|m| m.triangles.len() as u64).sum::<u64>();
        def.resources.push(ResourceDef {
            rel: "object".into(),
            id: id.clone(),
            source: format!("{id}.object"),
            path: file,
            line: 0,
        });
        ids[obj] = Some(id);
    }
    for (obj, world) in &scene.instances {
        let rsrc = ids[*obj].clone().expect("converted above");
        def.instances.push(InstanceDef {
            rsrc,
            transform: TransformChain::new(vec![matrix(world)]),
            line: 0,
        });
    }
    // The view: a camera of the file, else one framing the bounds from +z.
    let (c, r) = (scene.bounds.center(), 0.5 * scene.bounds.extent().length().max(1e-6));
    let (world_from_camera, fov, aspect, near) = match (a.camera, scene.cameras.first()) {
        (Some(k), _) => {
            let Some(cam) = scene.cameras.get(k) else {
                bail!("--camera {k}: the scene has {} perspective cameras", scene.cameras.len());
            };
            (cam.world_from_camera, cam.yfov_degrees, cam.aspect, cam.znear)
        }
        (None, Some(cam)) => (cam.world_from_camera, cam.yfov_degrees, cam.aspect, cam.znear),
        (None, None) => {
            let fov = 50f32;
            let dist = r / (fov.to_radians() * 0.5).sin();
            (Transform::translate(c + Vec3::new(0.0, 0.0, dist)), fov, None, dist * 1e-3)
        }
    };
    let (width, height) = a.size.unwrap_or_else(|| {
        let aspect = aspect.filter(|x| x.is_finite() && *x > 0.05 && *x < 20.0).unwrap_or(4.0 / 3.0);
        (800, ((800.0 / aspect).round() as u32).clamp(1, 16384))
    });
    let eye = world_from_camera.apply_point(Vec3::ZERO);
    // Without lights of its own, the scene is lit from beside the camera and from above.
    if scene.lights.is_empty() {
        eprintln!(
            "coray: warning: the scene has no lights: two are placed, at the camera and above the scene"
        );
        let light = |position: Vec3, k: f32| LightDef {
            position,
            ambient: Vec3::splat(0.05),
            diffuse: Vec3::splat(k),
            specular: Vec3::splat(k * 0.5),
        };
        scene.lights.push(light(eye, 0.6));
        scene.lights.push(light(c + Vec3::new(0.3 * r, 4.0 * r, 2.0 * r), 0.6));
    }
    def.lights = scene.lights.clone();
    let scene_file = dir.join(format!("{stem}.scene"));
    write_scene(&scene_file, &def)?;
    let view = ViewDef {
        width,
        height,
        fov: fov.clamp(0.1, 179.0),
        near: near.max(0.0),
        multisample: a.multisample,
        camera: TransformChain::new(vec![matrix(&world_from_camera), TransformOp::Invert]),
        output: Some(format!("{stem}.png")),
        output_path: None,
    };
    let view_file = dir.join(format!("{stem}.view"));
    write_view(&view_file, &view)?;
    eprintln!(
        "imported {} in {:.2} s: {} meshes ({} triangles), {} instances, {} cameras, {} lights; wrote {} and {}",
        a.input.display(),
        t0.elapsed().as_secs_f64(),
        def.resources.len(),
        triangles,
        def.instances.len(),
        scene.cameras.len(),
        def.lights.len(),
        scene_file.display(),
        view_file.display()
    );
    Ok(())
}
