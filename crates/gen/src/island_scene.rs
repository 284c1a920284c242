//! `coray gen island`: a scene of the Moana Island's class through the real pipeline. A
//! terrain, a few hundred distinct plant and rock meshes ([`crate::island`]) converted by
//! meshconv with their stored BVHs, and about ten million placements of them (random turns
//! about the vertical and scales, standing on the ground) in a binary instance table
//! ([`coray_formats::instances`]) that the scene file names.
//!
//! At `--scale 1`: about 24 million distinct triangles (terrain 2 M, four 2 M-triangle trees,
//! sixteen large plants of 300 k, eighty of 50 k, a hundred and sixty small ones of 12 k, forty
//! rocks) and about 10 million placements (11 million mesh instances: meshes above 60 k
//! triangles are several `.3ds` parts), some 207 billion instanced triangles. `--scale F`
//! multiplies each mesh's placements by F and the mesh counts and triangle counts by the
//! square root of F (the tests render one at 1e-3).

use crate::island::{plant, rock, terrain, terrain_height, Rng};
use crate::{chain, material, rot, tr, write_and_convert, write_scene_and_view, Generated, MeshSpec};
use anyhow::{bail, Context, Result};
use coray_formats::instances::{InstanceRecord, InstanceTableWriter};
use coray_formats::scene::{InstanceDef, InstanceTableDef, LightDef, LightKind, ResourceDef, SceneDef};
use coray_formats::TransformChain;
use coray_geom::Vec3;
use rayon::prelude::*;
use std::path::Path;

/// The island's side in scene units (metres, say); its ground rises to about 8% of it.
const SIZE: f32 = 4000.0;
const SEED: u64 = 0x15_1a_4d;

/// One kind of mesh: how many distinct meshes, their triangles, how often each is placed and
/// at what scales.
struct Tier {
    name: &'static str,
    meshes: u32,
    triangles: u32,
    placements: u64,
    scale: (f32, f32),
    rock: bool,
    colour: Vec3,
}

fn tiers(f: f64) -> Vec<Tier> {
    let s = f.sqrt();
    let meshes = |n: f64| ((n * s).round() as u32).max(1);
    let tris = |n: f64| ((n * s).round() as u32).max(2000);
    let placed = |n: f64| ((n * f).round() as u64).max(2);
    let t = |name, m, tr, p, scale, rock, colour| Tier {
        name,
        meshes: meshes(m),
        triangles: tris(tr),
        placements: placed(p),
        scale,
        rock,
        colour,
    };
    vec![
        t("tree", 4.0, 2e6, 100.0, (25.0, 40.0), false, Vec3::new(0.25, 0.45, 0.2)),
        t("palm", 16.0, 3e5, 2000.0, (10.0, 18.0), false, Vec3::new(0.3, 0.55, 0.25)),
        t("shrub", 80.0, 5e4, 20000.0, (2.0, 5.0), false, Vec3::new(0.35, 0.6, 0.2)),
        t("grass", 160.0, 1.2e4, 50000.0, (0.4, 1.2), false, Vec3::new(0.45, 0.65, 0.25)),
        t("rock", 40.0, 5e4, 10000.0, (1.0, 8.0), true, Vec3::new(0.5, 0.48, 0.45)),
    ]
}

/// Writes the island into `dir` (`island.scene`, `island.instances`, `island.view`, an object
/// and blobs per mesh, and the instance BVH, `compact` as `coray bvh --compact` stores it; the
/// mesh BVHs in `form`, as `coray bvh --indexed --quantised` stores them).
pub fn generate_island(
    dir: &Path,
    scale: f64,
    view: Option<(u32, u32, u32)>,
    compact: bool,
    form: coray_accel::meshconv::MeshForm,
) -> Result<Generated> {
    if !(scale > 0.0 && scale <= 4.0) {
        bail!("--scale must be above 0 and at most 4");
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let tiers = tiers(scale);
    let cells = ((1000.0 * scale.sqrt()).round() as u32).clamp(16, 2000);
    // The meshes: terrain first, then each tier's, generated and converted in parallel.
    let mut jobs: Vec<(String, Option<(usize, u32)>)> = vec![("terrain".into(), None)];
    for (ti, t) in tiers.iter().enumerate() {
        jobs.extend((0..t.meshes).map(|k| (format!("{}{k}", t.name), Some((ti, k)))));
    }
    let objects: Vec<(String, usize)> = jobs
        .par_iter()
        .map(|(name, job)| {
            let (pos, tris, mat) = match *job {
                None => {
                    let (p, t) = terrain(SIZE, cells, SEED);
                    (p, t, material("ground", Vec3::new(0.6, 0.55, 0.4), 0.05))
                }
                Some((ti, k)) => {
                    let t = &tiers[ti];
                    let seed = SEED ^ ((ti as u64) << 40) ^ (k as u64 * 0x9e37_79b9);
                    // Triangle counts vary by a factor of two within a tier.
                    let n = (t.triangles as f32 * (0.7 + 0.6 * Rng::new(seed).f32())) as u32;
                    let (p, tr) = if t.rock { rock(seed, n) } else { plant(seed, n) };
                    (p, tr, material(&format!("{}-paint", t.name), t.colour, 0.1))
                }
            };
            let triangles = tris.len();
            let spec = MeshSpec { name: name.clone(), pos, tris, mat };
            Ok((write_and_convert(dir, &spec, form)?, triangles))
        })
        .collect::<Result<_>>()?;
    let mut def = SceneDef::default();
    for ((name, _), (obj, _)) in jobs.iter().zip(&objects) {
        def.resources.push(ResourceDef {
            rel: "object".into(),
            id: name.clone(),
            source: obj.clone(),
            path: dir.join(obj),
            line: 0,
        });
    }
    // The terrain as an element; every plant and rock in the table.
    def.instances.push(InstanceDef {
        rsrc: "terrain".into(),
        transform: TransformChain::new(vec![]),
        line: 0,
    });
    let table = "island.instances";
    let records: u64 = tiers.iter().map(|t| t.meshes as u64 * t.placements).sum();
    let mut w = InstanceTableWriter::create(&dir.join(table), records)?;
    let mut rng = Rng::new(SEED ^ 0x05ca_77e2);
    let mut resource = 1u32;
    for t in &tiers {
        for _ in 0..t.meshes {
            for _ in 0..t.placements {
                w.push(&place(&mut rng, resource, t.scale))?;
            }
            resource += 1;
        }
    }
    w.finish()?;
    def.instance_tables.push(InstanceTableDef { source: table.into(), path: dir.join(table), line: 0 });
    def.lights = vec![
        LightDef {
            kind: LightKind::Directional { direction: Vec3::new(-0.4, -1.0, 0.3) },
            ambient: Vec3::ZERO,
            diffuse: Vec3::new(1.0, 0.95, 0.85),
            specular: Vec3::splat(0.3),
        },
        LightDef {
            kind: LightKind::Environment,
            ambient: Vec3::ZERO,
            diffuse: Vec3::new(0.25, 0.32, 0.45),
            specular: Vec3::ZERO,
        },
    ];
    // From above the southern shore (+z), looking north and 14 degrees down.
    let camera = chain(vec![tr(0.0, -0.085 * SIZE, -0.42 * SIZE), rot(1.0, 0.0, 0.0, 14.0)]);
    let (scene, view) = write_scene_and_view(dir, "island", &def, view, (60.0, 1.0), camera)?;
    // The instance BVH stored beside the scene: a render maps it instead of building it.
    coray_accel::Scene::store_instance_bvh(&scene, true, compact)?;
    let triangles = objects.iter().map(|o| o.1).sum();
    Ok(Generated { scene, view, triangles, meshes: objects.len(), instances: records as usize + 1 })
}

/// A placement standing on dry ground: a turn about the vertical, a scale in `scale`, the
/// mesh's base (its origin) at the ground's height.
fn place(rng: &mut Rng, resource: u32, scale: (f32, f32)) -> InstanceRecord {
    let (mut x, mut z, mut y) = (0.0, 0.0, 0.0);
    for _ in 0..64 {
        x = rng.range(-0.5, 0.5) * SIZE;
        z = rng.range(-0.5, 0.5) * SIZE;
        y = terrain_height(SIZE, SEED, x, z);
        if y > 0.0 {
            break;
        }
    }
    let s = rng.range(scale.0, scale.1);
    let (sin, cos) = crate::island::sin_cos(rng.range(0.0, std::f32::consts::TAU));
    InstanceRecord {
        resource,
        rows: [[s * cos, 0.0, s * sin, x], [0.0, s, 0.0, y], [-s * sin, 0.0, s * cos, z]],
    }
}
