//! Procedural scenes for `coray gen`, tests and benchmarks written through the real pipeline. Meshes are generated,
//! written as `.3ds` files, read back by the `.3ds` importer and converted by meshconv into
//! `.object` files and blobs; then the scene and view XML are written.
//!
//! The meshes put their triangles unevenly in their boxes (thin tubes, dense caps, clustered
//! spikes): the case the thesis says uniform grids handle badly.

use anyhow::{bail, Context, Result};
use coray_accel::meshconv::{convert_model, ConvertOptions, MeshForm};
use coray_formats::import::{import_model, tds, ImportedMesh, ImportedModel};
use coray_formats::object::Material;
use coray_formats::scene::{write_scene, InstanceDef, LightDef, ResourceDef, SceneDef};
use coray_formats::view::{write_view, ViewDef};
use coray_formats::{TransformChain, TransformOp};
use coray_geom::Vec3;
use std::f32::consts::PI;
use std::path::Path;

pub mod island;
pub mod island_scene;
pub use island_scene::generate_island;

/// A tube along a (p, q) torus knot; its radius swells and shrinks along the curve.
pub fn torus_knot(
    p: f32,
    q: f32,
    scale: f32,
    tube: f32,
    segments: u32,
    sides: u32,
) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let curve = |t: f32| {
        let r = 2.0 + (q * t).cos();
        Vec3::new(r * (p * t).cos(), r * (p * t).sin(), -(q * t).sin()) * scale
    };
    let mut pos = Vec::with_capacity((segments * sides) as usize);
    for i in 0..segments {
        let t = 2.0 * PI * i as f32 / segments as f32;
        let h = 1e-3;
        let c = curve(t);
        let tan = (curve(t + h) - curve(t - h)).normalized();
        let acc = curve(t + h) + curve(t - h) - c * 2.0;
        let mut n = (acc - tan * acc.dot(tan)).normalized();
        if n == Vec3::ZERO {
            n = tan.cross(Vec3::new(0.0, 0.0, 1.0)).normalized();
        }
        let b = tan.cross(n);
        let radius = tube * scale * (1.0 + 0.6 * (3.0 * t).sin().powi(2));
        for j in 0..sides {
            let a = 2.0 * PI * j as f32 / sides as f32;
            pos.push(c + (n * a.cos() + b * a.sin()) * radius);
        }
    }
    let mut tris = Vec::with_capacity((2 * segments * sides) as usize);
    for i in 0..segments {
        let i1 = (i + 1) % segments;
        for j in 0..sides {
            let j1 = (j + 1) % sides;
            let (a, b, c, d) = (i * sides + j, i1 * sides + j, i1 * sides + j1, i * sides + j1);
            tris.push([a, b, c]);
            tris.push([a, c, d]);
        }
    }
    (pos, tris)
}

/// A bumpy sphere whose latitude rows crowd towards one pole (most triangles in a small cap).
pub fn lumpy_sphere(radius: f32, rows: u32, cols: u32, seed: f32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let mut pos = Vec::new();
    for i in 0..=rows {
        let f = i as f32 / rows as f32;
        let theta = PI * f * f;
        for j in 0..cols {
            let phi = 2.0 * PI * j as f32 / cols as f32;
            let bump = 1.0
                + 0.18 * (3.0 * theta + seed).sin() * (5.0 * phi).cos()
                + 0.07 * (11.0 * theta).cos() * (7.0 * phi + seed).sin();
            let d = Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
            pos.push(d * (radius * bump));
        }
    }
    let mut tris = Vec::new();
    for i in 0..rows {
        for j in 0..cols {
            let j1 = (j + 1) % cols;
            let (a, b, c, d) = (i * cols + j, (i + 1) * cols + j, (i + 1) * cols + j1, i * cols + j1);
            // The first row's top corners and the last row's bottom corners sit on a pole:
            // skip the triangle that would be degenerate there.
            if i + 1 < rows {
                tris.push([a, b, c]);
            }
            if i > 0 {
                tris.push([a, c, d]);
            }
        }
    }
    (pos, tris)
}

/// A height field with a dense cluster of tall spikes near one corner.
pub fn spiky_field(size: f32, n: u32, seed: f32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let mut pos = Vec::with_capacity(((n + 1) * (n + 1)) as usize);
    let spikes: Vec<(f32, f32, f32)> = (0..24)
        .map(|k| {
            let a = k as f32 * 2.399 + seed;
            let r = 0.08 + 0.25 * (k as f32 / 24.0).sqrt();
            (0.3 + r * a.cos(), 0.3 + r * a.sin(), 0.25 + 0.5 * ((k as f32 * 1.7 + seed).sin() * 0.5 + 0.5))
        })
        .collect();
    for i in 0..=n {
        for j in 0..=n {
            // Warp the parameter so that vertices crowd near (0.3, 0.3).
            let warp = |u: f32| {
                let d = u - 0.3;
                0.3 + d.signum()
                    * d.abs().powf(1.6)
                    * if d < 0.0 { 0.3f32.powf(-0.6) } else { 0.7f32.powf(-0.6) }
            };
            let (u, v) = (warp(i as f32 / n as f32), warp(j as f32 / n as f32));
            let mut h = 0.03 * (9.0 * u + seed).sin() * (7.0 * v).cos();
            for &(sx, sy, sh) in &spikes {
                let d2 = (u - sx).powi(2) + (v - sy).powi(2);
                h += sh * (-d2 / 0.0009).exp();
            }
            pos.push(Vec3::new((u - 0.5) * size, h * size * 0.6, (v - 0.5) * size));
        }
    }
    let mut tris = Vec::with_capacity((2 * n * n) as usize);
    let w = n + 1;
    for i in 0..n {
        for j in 0..n {
            let (a, b, c, d) = (i * w + j, (i + 1) * w + j, (i + 1) * w + j + 1, i * w + j + 1);
            tris.push([a, c, b]);
            tris.push([a, d, c]);
        }
    }
    (pos, tris)
}

/// Splits a mesh into parts of at most `max` vertices and faces (the `.3ds` limit is 65535).
pub fn split_mesh(
    name: &str,
    pos: &[Vec3],
    tris: &[[u32; 3]],
    material: &str,
    max: usize,
) -> Vec<ImportedMesh> {
    let mut parts = Vec::new();
    let mut remap = vec![u32::MAX; pos.len()];
    let mut cur = ImportedMesh::default();
    let mut touched: Vec<u32> = Vec::new();
    let flush = |cur: &mut ImportedMesh,
                 parts: &mut Vec<ImportedMesh>,
                 remap: &mut Vec<u32>,
                 touched: &mut Vec<u32>| {
        if !cur.triangles.is_empty() {
            let mut m = std::mem::take(cur);
            m.name = format!("{name}{:02}", parts.len() + 1);
            m.material = Some(material.to_string());
            parts.push(m);
        }
        for &t in touched.iter() {
            remap[t as usize] = u32::MAX;
        }
        touched.clear();
    };
    for t in tris {
        let new_verts = t.iter().filter(|&&v| remap[v as usize] == u32::MAX).count();
        if cur.positions.len() + new_verts > max || cur.triangles.len() + 1 > max {
            flush(&mut cur, &mut parts, &mut remap, &mut touched);
        }
        let mut nt = [0u32; 3];
        for k in 0..3 {
            let v = t[k] as usize;
            if remap[v] == u32::MAX {
                remap[v] = cur.positions.len() as u32;
                cur.positions.push(pos[v]);
                touched.push(v as u32);
            }
            nt[k] = remap[v];
        }
        cur.triangles.push(nt);
    }
    flush(&mut cur, &mut parts, &mut remap, &mut touched);
    parts
}

fn material(name: &str, diffuse: Vec3, specular: f32) -> Material {
    Material {
        name: name.into(),
        ambient: diffuse * 0.3,
        diffuse,
        specular: Vec3::splat(specular),
        emission: Vec3::ZERO,
        shininess: 40.0,
        texture: None,
    }
}

struct MeshSpec {
    name: String,
    pos: Vec<Vec3>,
    tris: Vec<[u32; 3]>,
    mat: Material,
}

fn scaled(n: f32, detail: f32) -> u32 {
    ((n * detail.sqrt()).round() as u32).max(4)
}

fn dragons_meshes(detail: f32) -> Vec<MeshSpec> {
    // About 72k triangles each at detail 1: 217k in all, as the thesis's "Dragons".
    let (p, t) = torus_knot(2.0, 3.0, 30.0, 0.32, scaled(1200.0, detail), scaled(30.0, detail));
    let a = MeshSpec {
        name: "knot".into(),
        pos: p,
        tris: t,
        mat: material("jade", Vec3::new(0.2, 0.7, 0.35), 0.6),
    };
    let (p, t) = lumpy_sphere(75.0, scaled(190.0, detail), scaled(190.0, detail), 0.7);
    let b = MeshSpec {
        name: "lump".into(),
        pos: p,
        tris: t,
        mat: material("clay", Vec3::new(0.75, 0.45, 0.25), 0.3),
    };
    let (p, t) = spiky_field(200.0, scaled(190.0, detail), 1.3);
    let c = MeshSpec {
        name: "spikes".into(),
        pos: p,
        tris: t,
        mat: material("bone", Vec3::new(0.8, 0.8, 0.7), 0.2),
    };
    vec![a, b, c]
}

fn colony_meshes(detail: f32) -> Vec<MeshSpec> {
    // Twelve meshes of about 57k triangles: 690k in all, as the thesis's "Colony Ship".
    let mut v = Vec::new();
    let colours = [
        Vec3::new(0.7, 0.7, 0.75),
        Vec3::new(0.5, 0.55, 0.7),
        Vec3::new(0.8, 0.6, 0.3),
        Vec3::new(0.4, 0.7, 0.6),
    ];
    for k in 0..12u32 {
        let c = colours[k as usize % 4];
        let seed = k as f32 * 0.77;
        let (name, (p, t)) = match k % 3 {
            0 => (
                format!("hull{k}"),
                lumpy_sphere(40.0 + 5.0 * (k % 4) as f32, scaled(169.0, detail), scaled(169.0, detail), seed),
            ),
            1 => (
                format!("conduit{k}"),
                torus_knot(
                    2.0 + (k % 2) as f32,
                    3.0 + (k % 4) as f32 * 2.0 - 2.0 * ((k % 4) == 2) as u32 as f32,
                    14.0,
                    0.25,
                    scaled(950.0, detail),
                    scaled(30.0, detail),
                ),
            ),
            _ => (format!("antenna{k}"), spiky_field(110.0, scaled(169.0, detail), seed)),
        };
        v.push(MeshSpec { name, pos: p, tris: t, mat: material(&format!("paint{k}"), c, 0.5) });
    }
    v
}

/// Writes one mesh as a `.3ds` file and converts it (its BVHs in `form`): returns the object
/// file's name.
fn write_and_convert(dir: &Path, m: &MeshSpec, form: MeshForm) -> Result<String> {
    let model = ImportedModel {
        meshes: split_mesh("OBJ", &m.pos, &m.tris, &m.mat.name, 60000),
        materials: vec![m.mat.clone()],
        textures: Vec::new(),
        warnings: vec![],
    };
    let bytes = tds::model_to_3ds(&model).map_err(anyhow::Error::msg)?;
    let src = dir.join(format!("{}.3ds", m.name));
    coray_formats::atomic::write_bytes_atomic(&src, &bytes)?;
    let back = import_model(&src)?;
    let obj = format!("{}.object", m.name);
    let opts = ConvertOptions { form, ..ConvertOptions::default() };
    convert_model(&back, &dir.join(&obj), opts, &mut |_, _| None)?;
    Ok(obj)
}

fn chain(ops: Vec<TransformOp>) -> TransformChain {
    TransformChain::new(ops)
}

fn rot(x: f32, y: f32, z: f32, degrees: f32) -> TransformOp {
    TransformOp::Rotate { axis: Vec3::new(x, y, z), degrees }
}

fn tr(x: f32, y: f32, z: f32) -> TransformOp {
    TransformOp::Translate(Vec3::new(x, y, z))
}

fn light(p: Vec3, c: Vec3) -> LightDef {
    LightDef::point(p, c * 0.1, c, c)
}

/// What `gen` wrote.
pub struct Generated {
    pub scene: std::path::PathBuf,
    pub view: std::path::PathBuf,
    pub triangles: usize,
    pub meshes: usize,
    pub instances: usize,
}

/// Writes scene `name` ("dragons" or "colony") into `dir`. `detail` scales the triangle
/// counts (1 gives the thesis's sizes); `width`/`height`/`multisample` set the view.
pub fn generate(name: &str, dir: &Path, detail: f32, view: Option<(u32, u32, u32)>) -> Result<Generated> {
    if !(detail > 0.0 && detail <= 16.0) {
        bail!("--detail must be above 0 and at most 16");
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (specs, per_mesh, lights, grid, cam_z) = match name {
        "dragons" => (
            dragons_meshes(detail),
            2,
            vec![
                light(Vec3::new(300.0, 250.0, 300.0), Vec3::new(1.0, 0.35, 0.3)),
                light(Vec3::new(-300.0, 200.0, 250.0), Vec3::new(0.3, 1.0, 0.4)),
                light(Vec3::new(0.0, 300.0, -250.0), Vec3::new(0.35, 0.45, 1.0)),
                light(Vec3::new(50.0, 450.0, 400.0), Vec3::new(0.9, 0.9, 0.8)),
            ],
            [10, 10, 20],
            -480.0,
        ),
        "colony" => (
            colony_meshes(detail),
            3,
            vec![
                light(Vec3::new(500.0, 400.0, 600.0), Vec3::new(1.0, 0.95, 0.85)),
                light(Vec3::new(-600.0, 200.0, 300.0), Vec3::new(0.45, 0.55, 0.9)),
            ],
            [16, 16, 16],
            -760.0,
        ),
        other => bail!("unknown scene \"{other}\": expected dragons, colony or island"),
    };
    let mut def = SceneDef { grid: Some(grid), ..Default::default() };
    let mut triangles = 0;
    let n = specs.len();
    for (k, m) in specs.iter().enumerate() {
        triangles += m.tris.len();
        let obj = write_and_convert(dir, m, MeshForm::default())?;
        def.resources.push(ResourceDef {
            rel: "object".into(),
            id: m.name.clone(),
            source: obj.clone(),
            path: dir.join(&obj),
            line: 0,
        });
        for i in 0..per_mesh {
            // Dragons: three columns, two rows. Colony: a 6 x 6 block.
            let (x, y, z) = if name == "dragons" {
                ((k as f32 - 1.0) * 210.0, (i as f32 - 0.5) * 200.0, 40.0 * i as f32)
            } else {
                let slot = k * per_mesh + i;
                (
                    ((slot % 6) as f32 - 2.5) * 150.0,
                    ((slot / 6) as f32 - 2.5) * 140.0,
                    60.0 * ((slot * 5) % 3) as f32,
                )
            };
            let spin = 360.0 * ((k * 7 + i * 3) % 11) as f32 / 11.0;
            def.instances.push(InstanceDef {
                rsrc: m.name.clone(),
                transform: chain(vec![
                    rot(0.3, 1.0, 0.2, spin),
                    rot(1.0, 0.0, 0.0, if i % 2 == 1 { 180.0 } else { 0.0 }),
                    tr(x, y, z),
                ]),
                line: 0,
            });
        }
    }
    def.lights = lights;
    let camera = chain(vec![rot(1.0, 0.0, 0.0, 18.0), tr(0.0, 0.0, cam_z)]);
    let (scene, view) = write_scene_and_view(dir, name, &def, view, (70.0, 4.0), camera)?;
    Ok(Generated { scene, view, triangles, meshes: n, instances: n * per_mesh })
}

/// Writes `DIR/NAME.scene` and its view `DIR/NAME.view` (its size and multisampling `view`, by
/// default 800x600 at 16 spp; `fov` and `near` in `lens`), which renders to `NAME.hdfb`.
fn write_scene_and_view(
    dir: &Path,
    name: &str,
    def: &SceneDef,
    view: Option<(u32, u32, u32)>,
    (fov, near): (f32, f32),
    camera: TransformChain,
) -> Result<(std::path::PathBuf, std::path::PathBuf)> {
    let scene = dir.join(format!("{name}.scene"));
    write_scene(&scene, def)?;
    let (width, height, multisample) = view.unwrap_or((800, 600, 2));
    let v = ViewDef {
        width,
        height,
        fov,
        near,
        multisample,
        camera,
        output: Some(format!("{name}.hdfb")),
        output_path: None,
    };
    let view = dir.join(format!("{name}.view"));
    write_view(&view, &v)?;
    Ok((scene, view))
}
