//! A scene file's import (`coray import`, and `coray render` of a scene file): a glTF 2.0 or pbrt-v4 scene into our formats. Each of its objects (a glTF
//! mesh; a pbrt object definition, and pbrt's shapes outside any as one) goes through meshconv's
//! pipeline (an `.object`, mesh blobs and stored BVHs); the scene file places one instance per
//! node or `ObjectInstance` (its world transform as a `matrix`), with the file's lights (or two
//! beside the camera); the view is the file's first camera (or `--camera N`), else one framing
//! the scene.

use crate::meshconv::{convert_model, ConvertOptions};
use coray_formats::import::read_scene;
use coray_formats::scene::{write_scene, InstanceDef, LightDef, LightKind, ResourceDef, SceneDef};
use coray_formats::view::{write_view, ViewDef};
use coray_formats::{Error, Result};
use coray_formats::{TransformChain, TransformOp};
use coray_geom::{Transform, Vec3};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What `coray import` is asked for.
pub struct ImportArgs<'a> {
    pub input: &'a Path,
    pub output: &'a Path,
    pub camera: Option<usize>,
    pub size: Option<(u32, u32)>,
    /// The multisample level; `None`: the one nearest the file's samples per pixel, else 1.
    pub multisample: Option<u32>,
}

/// The multisample level (1, 4 or 16 samples per pixel) nearest `spp` on a log scale.
pub fn nearest_multisample(spp: u32) -> u32 {
    let l = (spp.max(1) as f64).log2();
    (0..3u32).min_by(|&a, &b| (l - 2.0 * a as f64).abs().total_cmp(&(l - 2.0 * b as f64).abs())).unwrap_or(1)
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

/// What an import wrote, and the files it read.
pub struct Imported {
    pub scene: PathBuf,
    pub view: PathBuf,
    pub sources: Vec<PathBuf>,
}

pub fn import(a: &ImportArgs) -> Result<Imported> {
    let t0 = Instant::now();
    if let Some(m) = a.multisample.filter(|&m| m > 2) {
        return Err(Error::in_file(a.input, format!("multisample level {m}: expected 0, 1 or 2")));
    }
    let mut scene = read_scene(a.input)?;
    for w in &scene.warnings {
        eprintln!("coray: warning: {w}");
    }
    if scene.instances.is_empty() {
        return Err(Error::in_file(a.input, "the scene places no triangle meshes"));
    }
    let stem =
        a.input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
    let dir = a.output;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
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
        convert_model(model, &file, ConvertOptions::default(), &mut |_, _| None)?;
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
    let camera = match (a.camera, scene.cameras.first()) {
        (Some(k), _) => match scene.cameras.get(k) {
            Some(cam) => Some(cam),
            None => {
                return Err(Error::in_file(
                    a.input,
                    format!(
                        "camera {k} asked for: the scene has {} perspective cameras",
                        scene.cameras.len()
                    ),
                ))
            }
        },
        (None, cam) => cam,
    };
    let aspect = camera.and_then(|c| c.aspect);
    let (width, height) = a.size.or(scene.resolution).unwrap_or_else(|| {
        let aspect = aspect.filter(|x| x.is_finite() && *x > 0.05 && *x < 20.0).unwrap_or(4.0 / 3.0);
        (800, ((800.0 / aspect).round() as u32).clamp(1, 16384))
    });
    let (world_from_camera, fov, near) = match camera {
        Some(cam) => (cam.world_from_camera, cam.yfov_degrees(width, height), cam.znear),
        None => {
            let fov = 50f32;
            let dist = r / (fov.to_radians() * 0.5).sin();
            (Transform::translate(c + Vec3::new(0.0, 0.0, dist)), fov, dist * 1e-3)
        }
    };
    let multisample = match (a.multisample, scene.samples_per_pixel) {
        (Some(m), _) => m,
        (None, Some(spp)) => {
            let m = nearest_multisample(spp);
            eprintln!(
                "coray: {spp} samples per pixel asked for: the view takes {} (multisample {m})",
                1 << (2 * m)
            );
            m
        }
        (None, None) => 1,
    };
    let eye = world_from_camera.apply_point(Vec3::ZERO);
    // Without lights of its own that cast shadows (an environment light casts none), the scene
    // is lit from beside the camera and from above.
    if scene.lights.iter().all(|l| l.kind == LightKind::Environment) {
        eprintln!(
            "coray: warning: the scene has no lights that cast shadows: two are placed, at the camera and above the scene"
        );
        let light = |position: Vec3, k: f32| {
            LightDef::point(position, Vec3::splat(0.05), Vec3::splat(k), Vec3::splat(k * 0.5))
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
        multisample,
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
    Ok(Imported { scene: scene_file, view: view_file, sources: scene.sources })
}

/// The first line of a cache's stamp: what wrote it (a later coray may import differently).
const STAMP_HEAD: &str = concat!("coray-import 1 ", env!("CARGO_PKG_VERSION"));
const STAMP: &str = "import.stamp";

/// Where `coray render` keeps the import of a scene file it is given directly: the folder
/// `NAME.coray` beside it.
pub fn cache_dir(input: &Path) -> PathBuf {
    let mut name = input.file_name().unwrap_or_default().to_os_string();
    name.push(".coray");
    input.with_file_name(name)
}

/// One line of the stamp: a source file's size, modification time (ns) and path, or `missing`
/// and its path for a file the import looked for and did not find (an image left out with a
/// warning), so that the file turning up later also makes a new import.
fn stamp_line(path: &Path) -> String {
    let meta = std::fs::metadata(path).ok().and_then(|m| {
        let t = m.modified().ok()?.duration_since(std::time::UNIX_EPOCH).ok()?.as_nanos();
        Some((m.len(), t))
    });
    match meta {
        Some((len, t)) => format!("{len} {t} {}", path.display()),
        None => format!("missing - {}", path.display()),
    }
}

/// Whether the cache's stamp names this coray and every file it lists is as it was.
fn cache_is_current(dir: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join(STAMP)) else {
        return false;
    };
    let mut lines = text.lines();
    if lines.next() != Some(STAMP_HEAD) {
        return false;
    }
    let mut any = false;
    for line in lines {
        let path = line.splitn(3, ' ').nth(2).unwrap_or("");
        if stamp_line(Path::new(path)) != line {
            return false;
        }
        any = true;
    }
    any
}

/// The scene and view of `input` (a glTF or pbrt file) imported into [`cache_dir`], importing
/// it first where the cache is missing or any file the import read has changed since (by size
/// and modification time). A new import is written beside the cache and renamed into place, so
/// an interrupted one leaves the old cache (or none), never half of one.
pub fn cached_import(input: &Path) -> Result<(PathBuf, PathBuf)> {
    let dir = cache_dir(input);
    // A folder of that name that is not an import (no stamp) is the user's: never replaced.
    if dir.exists() && !dir.join(STAMP).is_file() {
        return Err(Error::in_file(
            &dir,
            format!("this folder exists and is not an import coray made (it has no {STAMP}); move it, or import with `coray import -o DIR`"),
        ));
    }
    let stem = input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
    // The names `import` gives them.
    let files = |d: &Path| (d.join(format!("{stem}.scene")), d.join(format!("{stem}.view")));
    if cache_is_current(&dir) {
        eprintln!("coray: {} is unchanged: rendering its import in {}", input.display(), dir.display());
        return Ok(files(&dir));
    }
    let mut tmp = dir.clone().into_os_string();
    tmp.push(format!(".tmp-{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    let _ = std::fs::remove_dir_all(&tmp);
    eprintln!("coray: importing {} into {}", input.display(), dir.display());
    let done = import(&ImportArgs { input, output: &tmp, camera: None, size: None, multisample: None })
        .and_then(|imported| {
            let named = |f: &Path| dir.join(f.file_name().unwrap_or_default());
            let files = (named(&imported.scene), named(&imported.view));
            let mut stamp = format!("{STAMP_HEAD}\n");
            for src in &imported.sources {
                stamp.push_str(&stamp_line(src));
                stamp.push('\n');
            }
            coray_formats::atomic::write_bytes_atomic(&tmp.join(STAMP), stamp.as_bytes())?;
            // The old import is renamed aside first (a render still reading it keeps its open
            // files), then removed.
            let mut old = dir.clone().into_os_string();
            old.push(format!(".old-{}", std::process::id()));
            let old = PathBuf::from(old);
            let had_old = dir.exists() && std::fs::rename(&dir, &old).is_ok();
            std::fs::rename(&tmp, &dir).map_err(|e| Error::io(&dir, e))?;
            if had_old {
                let _ = std::fs::remove_dir_all(&old);
            }
            Ok(files)
        });
    match done {
        Ok(files) => Ok(files),
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            // Another coray may have put a current import in place meanwhile.
            if cache_is_current(&dir) {
                return Ok(files(&dir));
            }
            Err(e)
        }
    }
}
