//! Importers for common mesh formats: `.3ds` (chunk reader written here), `.obj` with `.mtl`,
//! and `.ply` (ASCII and binary, gzipped too) each return an [`ImportedModel`]; whole scenes,
//! glTF 2.0 ([`gltf`]) and pbrt-v4 ([`pbrt`]), an [`ImportedScene`] ([`read_scene`] takes
//! either). Each error names the file and the line, byte offset or JSON path. The readers bound
//! their allocations by the input's size.

pub mod gltf;
pub mod obj;
pub mod pbrt;
pub mod ply;
pub mod scene;
pub mod tds;

pub use scene::{FovAxis, ImportedCamera, ImportedScene};

use crate::object::Material;
use crate::{Error, Result};
use coray_geom::Vec3;
use std::path::Path;

/// The largest mesh file the importers read.
pub const MAX_MODEL_BYTES: u64 = 1 << 33;

/// One triangle mesh from a model file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportedMesh {
    pub name: String,
    pub positions: Vec<Vec3>,
    /// Per-vertex normals, if the file has them (same length as `positions`).
    pub normals: Option<Vec<Vec3>>,
    /// Per-vertex texture coordinates, if the file has them (same length as `positions`), in
    /// glTF's convention: (0, 0) is the image's top-left corner, `v` grows downwards.
    pub texcoords: Option<Vec<[f32; 2]>>,
    pub triangles: Vec<[u32; 3]>,
    /// The material's name in [`ImportedModel::materials`].
    pub material: Option<String>,
}

/// The meshes and materials of one model file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportedModel {
    pub meshes: Vec<ImportedMesh>,
    pub materials: Vec<Material>,
    /// Base colour textures: a material's name and its image.
    pub textures: Vec<(String, ImportedTexture)>,
    /// Problems that did not stop the import (a missing material library, say).
    pub warnings: Vec<String>,
}

/// A material's base colour texture as its image file's bytes (PNG or JPEG), which meshconv
/// writes beside the object and a scene decodes when it loads.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedTexture {
    /// Shared: one image may serve many meshes.
    pub bytes: std::sync::Arc<[u8]>,
    /// The file extension its bytes call for: `png` or `jpg`.
    pub extension: &'static str,
}

/// The formats the importers know.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFormat {
    Tds,
    Obj,
    Ply,
}

/// Guesses a model's format by its content, falling back to the extension.
pub fn detect_format(path: &Path, head: &[u8]) -> Option<ModelFormat> {
    if head.len() >= 6 && head[0] == 0x4d && head[1] == 0x4d {
        return Some(ModelFormat::Tds);
    }
    if head.starts_with(b"ply") && head.get(3).is_some_and(|c| *c == b'\n' || *c == b'\r') {
        return Some(ModelFormat::Ply);
    }
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("3ds") => Some(ModelFormat::Tds),
        Some("ply") => Some(ModelFormat::Ply),
        Some("obj") => Some(ModelFormat::Obj),
        _ => {
            // OBJ is plain text with lines starting with known keywords.
            let text = std::str::from_utf8(&head[..head.len().min(4096)]).ok()?;
            let looks_obj = text.lines().any(|l| {
                let l = l.trim_start();
                l.starts_with("v ") || l.starts_with("f ") || l.starts_with("o ") || l.starts_with("mtllib")
            });
            looks_obj.then_some(ModelFormat::Obj)
        }
    }
}

/// Reads a model file of any known format.
pub fn import_model(path: &Path) -> Result<ImportedModel> {
    let bytes = read_maybe_gz(path, MAX_MODEL_BYTES)?;
    match detect_format(path, &bytes) {
        Some(ModelFormat::Tds) => tds::parse_3ds(path, &bytes),
        Some(ModelFormat::Obj) => obj::parse_obj(path, &bytes),
        Some(ModelFormat::Ply) => ply::parse_ply(path, &bytes),
        None => Err(Error::in_file(path, "unknown model format: expected a .3ds, .obj or .ply file")),
    }
}

/// The scene formats [`read_scene`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneFormat {
    Gltf,
    Pbrt,
}

impl SceneFormat {
    /// The format of a scene file by its extension (`.gltf`, `.glb`; `.pbrt`, `.pbrt.gz`).
    pub fn of(path: &Path) -> Option<SceneFormat> {
        let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        if name.ends_with(".gltf") || name.ends_with(".glb") {
            Some(SceneFormat::Gltf)
        } else if name.ends_with(".pbrt") || name.ends_with(".pbrt.gz") {
            Some(SceneFormat::Pbrt)
        } else {
            None
        }
    }
}

/// Reads a whole scene: glTF 2.0 (`.gltf`, `.glb`) or pbrt-v4 (`.pbrt`, `.pbrt.gz`), by its
/// extension.
pub fn read_scene(path: &Path) -> Result<ImportedScene> {
    match SceneFormat::of(path) {
        Some(SceneFormat::Gltf) => gltf::read_gltf(path),
        Some(SceneFormat::Pbrt) => pbrt::read_pbrt(path),
        None => Err(Error::in_file(path, "unknown scene format: expected a .gltf, .glb or .pbrt file")),
    }
}

/// A file's bytes, decompressed where it is gzipped (by its magic number), refusing more than
/// `limit` bytes either way.
pub fn read_maybe_gz(path: &Path, limit: u64) -> Result<Vec<u8>> {
    let bytes = crate::error::read_limited(path, limit)?;
    if !bytes.starts_with(&[0x1f, 0x8b]) {
        return Ok(bytes);
    }
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::MultiGzDecoder::new(&bytes[..])
        .take(limit + 1)
        .read_to_end(&mut out)
        .map_err(|e| Error::in_file(path, format!("gzip data does not decompress: {e}")))?;
    if out.len() as u64 > limit {
        return Err(Error::in_file(
            path,
            format!("decompresses to more than the {limit} bytes this reader accepts"),
        ));
    }
    Ok(out)
}

/// Area-weighted smooth vertex normals (zero-area and non-finite triangles contribute nothing;
/// a vertex no triangle lends a direction to gets a zero normal, which shading replaces by the
/// geometric normal).
pub fn smooth_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for t in triangles {
        let (a, b, c) = (positions[t[0] as usize], positions[t[1] as usize], positions[t[2] as usize]);
        let fnrm = (b - a).cross(c - a);
        if !fnrm.is_finite() {
            continue;
        }
        for &i in t {
            n[i as usize] += fnrm;
        }
    }
    n.iter().map(|v| v.normalized()).collect()
}
