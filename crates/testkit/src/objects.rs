//! Scenes from meshes through the real pipeline: a model converted by meshconv into an object
//! file and its blobs, named as a scene's resource.

use coray_accel::meshconv::{convert_model, ConvertOptions};
use coray_formats::import::ImportedModel;
use coray_formats::scene::{InstanceDef, ResourceDef};
use coray_formats::TransformChain;
use std::path::Path;

/// Converts `model` into the object file `path` (and blobs beside it) with `opts`, taking the
/// subdivision meshconv proposes for each mesh; returns the resource `id` naming it.
pub fn convert(model: &ImportedModel, path: &Path, opts: ConvertOptions, id: &str) -> ResourceDef {
    convert_model(model, path, opts, &mut |_, _| None).unwrap();
    resource(id, path)
}

/// The object resource `id` at `path`, as a scene file's `<resource rel="object">` on line 1.
pub fn resource(id: &str, path: &Path) -> ResourceDef {
    ResourceDef {
        rel: "object".into(),
        id: id.into(),
        source: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        path: path.to_path_buf(),
        line: 1,
    }
}

/// An instance of the resource `id` placed by `transform` (on line 1).
pub fn instance(id: &str, transform: TransformChain) -> InstanceDef {
    InstanceDef { rsrc: id.into(), transform, line: 1 }
}

/// The deferred walk of `ray` through `scene`, each unit it waits on answered as a co-processor
/// answers it: plain Moller-Trumbore over the unit's triangles (the host's operations, so the
/// same bits), the closest hit (the earlier triangle on a tie, as the kernels keep it) or, with
/// `any`, the first it meets; the walk checks each answer ([`coray_accel::walk::Walk::offer`]).
/// Returns the walk's hit and the number of units it waited on.
pub fn deferred_walk(
    scene: &coray_accel::Scene,
    ray: &coray_geom::Ray,
    any: bool,
) -> (Option<coray_accel::Hit>, u64) {
    use coray_accel::walk::{Driver, Walk, Walked};
    let mut walk = Walk::new(scene, *ray, Driver::Batched);
    let mut units = 0;
    while let Some(q) = walk.advance(scene, &mut Walked::default()) {
        units += 1;
        let mesh = &scene.meshes[q.mesh as usize];
        let mr = walk.mesh_ray(scene);
        let mut best: Option<(f32, f32, f32, u32)> = None;
        for j in 0..mesh.unit_tris(q.unit.index()) as u32 {
            let s = mesh.unit_stored(q.unit.index(), j);
            let [a, b, c] = mesh.triangle(s as usize);
            if let Some(h) = coray_geom::intersect_triangle(&mr, a, b, c) {
                if best.is_none_or(|x| h.t < x.0) {
                    best = Some((h.t, h.u, h.v, s));
                }
                if any {
                    break;
                }
            }
        }
        walk.offer(scene, any, best);
    }
    (walk.best(), units)
}
