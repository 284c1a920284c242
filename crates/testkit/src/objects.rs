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
