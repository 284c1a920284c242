//! glTF 2.0 scenes (`.gltf` with external or embedded buffers, `.glb`): the node tree flattened
//! into instances of meshes with their world transforms, the cameras, `KHR_lights_punctual`
//! lights and each material's base colour and emission.
//!
//! The `gltf` crate parses and validates the document (JSON or GLB container, indices between
//! its objects); buffers and accessors are read here, every range checked against the bytes
//! there are before it is read, so that a hostile file gives an error naming its JSON path,
//! never a panic or an allocation larger than the file.
//!
//! A glTF mesh becomes one object (one mesh per triangle primitive, each with its material);
//! every node that uses it becomes an instance (one per entry where it has
//! `EXT_mesh_gpu_instancing`). What our shading cannot show (textures,
//! transparency, light falloff, spot cones) is listed once in the warnings.

use super::scene::{FovAxis, ImportedCamera, ImportedScene};
use super::{ImportedMesh, ImportedModel};
use crate::object::Material;
use crate::scene::{LightDef, LightKind};
use crate::{Error, Result};
use coray_geom::{Aabb, Transform, Vec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The largest glTF file (or external buffer) read.
pub const MAX_GLTF_BYTES: u64 = 1 << 33;

/// Reads a `.gltf` or `.glb` file and the buffers it names.
pub fn read_gltf(path: &Path) -> Result<ImportedScene> {
    parse_gltf(path, &crate::error::read_limited(path, MAX_GLTF_BYTES)?)
}

/// [`read_gltf`] on the file's bytes; `path` names it in errors and anchors its external
/// buffers.
pub fn parse_gltf(path: &Path, bytes: &[u8]) -> Result<ImportedScene> {
    // The crate's validation indexes some references before checking them (a primitive's
    // POSITION accessor), and its accessors trust what it validated: those references are
    // checked first, and a panic in the crate on a file it let through is still an error here,
    // not a crash (nor a message on stderr).
    if bytes.starts_with(b"glTF") {
        // The GLB header, checked before the crate subtracts its own size from its length.
        let word =
            |k: usize| bytes.get(4 * k..4 * k + 4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]));
        match (word(1), word(2)) {
            (Some(2), Some(len)) if (12..=bytes.len() as u64).contains(&(len as u64)) => {}
            (Some(2), Some(len)) => {
                return Err(Error::at_byte(
                    path,
                    8,
                    format!("GLB length {len}: the file has {} bytes", bytes.len()),
                ))
            }
            (Some(v), Some(_)) => {
                return Err(Error::at_byte(path, 4, format!("GLB version {v}: expected 2")))
            }
            _ => return Err(Error::at_byte(path, 0, "a GLB header needs 12 bytes")),
        }
    }
    let raw = quietly(|| gltf::Gltf::from_slice_without_validation(bytes));
    if let Some(Ok(raw)) = &raw {
        let json = raw.document.as_json();
        for (m, mesh) in json.meshes.iter().enumerate() {
            for (k, prim) in mesh.primitives.iter().enumerate() {
                for (semantic, acc) in &prim.attributes {
                    if acc.value() >= json.accessors.len() {
                        return Err(Error::in_file(
                            path,
                            format!(
                                "meshes[{m}].primitives[{k}].attributes.{semantic:?}: accessor {} does not exist ({} accessors)",
                                acc.value(),
                                json.accessors.len()
                            ),
                        ));
                    }
                }
            }
        }
    }
    let failed = || Error::in_file(path, "the glTF reader failed on a malformed document");
    let gltf = quietly(|| gltf::Gltf::from_slice(bytes))
        .ok_or_else(failed)?
        .map_err(|e| Error::in_file(path, format!("not a valid glTF 2.0 file: {e}")))?;
    quietly(|| flatten(path, &gltf)).ok_or_else(failed)?
}

#[cfg(not(fuzzing))]
thread_local! {
    /// Set while [`quietly`] runs on this thread: its panics print nothing.
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// `f()`, or `None` if it panicked, without the panic's message (the default hook's, kept for
/// every other panic).
#[cfg(not(fuzzing))]
fn quietly<T>(f: impl FnOnce() -> T) -> Option<T> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(|q| q.get()) {
                previous(info);
            }
        }));
    });
    let was = QUIET.with(|q| q.replace(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET.with(|q| q.set(was));
    r.ok()
}

/// Under the fuzzer (`--cfg fuzzing`) a panic is what it looks for: let it through.
#[cfg(fuzzing)]
fn quietly<T>(f: impl FnOnce() -> T) -> Option<T> {
    Some(f())
}

/// Walks the default scene (or the first) and reads what it uses.
fn flatten(path: &Path, gltf: &gltf::Gltf) -> Result<ImportedScene> {
    let doc = &gltf.document;
    let err = |at: &str, what: String| Error::in_file(path, format!("{at}: {what}"));
    let mut warnings = BTreeSet::new();
    for ext in doc.extensions_required() {
        if ext != "KHR_lights_punctual" {
            return Err(err("extensionsRequired", format!("extension {ext} is not supported")));
        }
    }
    for ext in doc.extensions_used() {
        if !matches!(
            ext,
            "KHR_lights_punctual" | "KHR_materials_emissive_strength" | "EXT_mesh_gpu_instancing"
        ) {
            warnings.insert(format!("extension {ext} is ignored"));
        }
    }
    let mut sources = vec![path.to_path_buf()];
    let buffers = read_buffers(path, doc, gltf.blob.as_deref(), &mut sources)?;
    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    let mut out = ImportedScene { bounds: Aabb::EMPTY, ..Default::default() };
    let Some(scene) = scene else {
        return Err(err("scenes", "the file has no scene".into()));
    };
    let mut images = Images { sources: &mut sources, read: vec![None; doc.images().len()] };
    // Meshes are read once, the first time a node uses them.
    let mut object_of: Vec<Option<Option<usize>>> = vec![None; doc.meshes().len()];
    let mut seen = vec![false; doc.nodes().len()];
    let mut stack: Vec<(gltf::Node, Transform)> = scene.nodes().map(|n| (n, Transform::IDENTITY)).collect();
    stack.reverse();
    while let Some((node, parent)) = stack.pop() {
        let at = format!("nodes[{}]", node.index());
        if std::mem::replace(&mut seen[node.index()], true) {
            return Err(err(
                &at,
                "reached twice in the node tree (a cycle, or a node with two parents)".into(),
            ));
        }
        let cols = node.transform().matrix();
        let local = Transform::from_rows(std::array::from_fn(|r| std::array::from_fn(|c| cols[c][r] as f64)));
        let world = parent * local;
        if node.skin().is_some() || node.weights().is_some() {
            warnings
                .insert("skins and morph targets are ignored (meshes are taken in their rest pose)".into());
        }
        if let Some(mesh) = node.mesh() {
            let k = mesh.index();
            if object_of[k].is_none() {
                let model = read_mesh(path, &mesh, &buffers, &mut images, &mut warnings)?;
                object_of[k] = Some(if model.meshes.is_empty() {
                    None
                } else {
                    let name = mesh.name().map(str::to_owned).unwrap_or_else(|| format!("mesh{k}"));
                    out.objects.push((name, model));
                    Some(out.objects.len() - 1)
                });
            }
            if let Some(Some(obj)) = object_of[k] {
                // EXT_mesh_gpu_instancing: one instance per entry of its accessors, each in the
                // node's space; else the node's own.
                let places = match instancing(path, doc, &node, &buffers, &at)? {
                    Some(locals) => locals.into_iter().map(|l| world * l).collect(),
                    None => vec![world],
                };
                let mesh_box = Aabb::from_points(
                    out.objects[obj].1.meshes.iter().flat_map(|m| m.positions.iter().copied()),
                );
                let mut singular = 0usize;
                for place in places {
                    if place.inverse().is_none() {
                        singular += 1;
                        continue;
                    }
                    out.bounds = out.bounds.union(&place.apply_aabb(&mesh_box));
                    out.instances.push((obj, place));
                }
                if singular > 0 {
                    warnings
                        .insert(format!("{at}: {singular} instances with a singular transform are left out"));
                }
            }
        }
        if let Some(cam) = node.camera() {
            match cam.projection() {
                gltf::camera::Projection::Perspective(p) => out.cameras.push(ImportedCamera {
                    name: cam.name().map(str::to_owned).unwrap_or_else(|| format!("camera{}", cam.index())),
                    world_from_camera: world,
                    fov_degrees: p.yfov().to_degrees(),
                    fov_axis: FovAxis::Vertical,
                    aspect: p.aspect_ratio(),
                    znear: p.znear(),
                }),
                gltf::camera::Projection::Orthographic(_) => {
                    warnings.insert(format!("{at}: orthographic cameras are not supported; left out"));
                }
            }
        }
        if let Some(light) = node.light() {
            read_light(&light, &world, &at, &mut out, &mut warnings);
        }
        for child in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((child, world));
        }
    }
    drop(images);
    out.warnings = warnings.into_iter().collect();
    out.sources = sources;
    Ok(out)
}

/// The local transforms of a node's `EXT_mesh_gpu_instancing` instances (its `TRANSLATION`,
/// `ROTATION` and `SCALE` accessors, float; each missing one the identity), or `None` where the
/// node has none.
fn instancing(
    path: &Path,
    doc: &gltf::Document,
    node: &gltf::Node,
    buffers: &[Vec<u8>],
    at: &str,
) -> Result<Option<Vec<Transform>>> {
    let Some(ext) = node.extension_value("EXT_mesh_gpu_instancing") else {
        return Ok(None);
    };
    let at = format!("{at}.extensions.EXT_mesh_gpu_instancing");
    let err = |what: String| Error::in_file(path, format!("{at}: {what}"));
    let attrs =
        ext.get("attributes").and_then(|a| a.as_object()).ok_or_else(|| err("no attributes".into()))?;
    let read = |name: &str, dims: Dimensions| -> Result<Option<Vec<[f32; 4]>>> {
        let Some(v) = attrs.get(name) else { return Ok(None) };
        let index = v.as_u64().ok_or_else(|| err(format!("{name} is not an accessor index")))? as usize;
        let acc = doc.accessors().nth(index).ok_or_else(|| err(format!("{name}: no accessor {index}")))?;
        let at = format!("{at}.attributes.{name}");
        if acc.data_type() != DataType::F32 || acc.dimensions() != dims {
            return Err(Error::in_file(
                path,
                format!("{at} (accessor {index}): expected {dims:?} of FLOAT (quantized instances are not supported)"),
            ));
        }
        let f = |b: &[u8], k: usize| f32::from_le_bytes([b[4 * k], b[4 * k + 1], b[4 * k + 2], b[4 * k + 3]]);
        let n = dims.multiplicity();
        Ok(Some(
            elements(path, &acc, buffers, &at)?
                .into_iter()
                .map(|e| std::array::from_fn(|k| if k < n { f(e, k) } else { 0.0 }))
                .collect(),
        ))
    };
    let t = read("TRANSLATION", Dimensions::Vec3)?;
    let r = read("ROTATION", Dimensions::Vec4)?;
    let s = read("SCALE", Dimensions::Vec3)?;
    let counts: Vec<usize> = [&t, &r, &s].iter().filter_map(|a| a.as_ref().map(Vec::len)).collect();
    let Some(&n) = counts.first() else { return Err(err("none of TRANSLATION, ROTATION, SCALE".into())) };
    if counts.iter().any(|&c| c != n) {
        return Err(err(format!("its accessors' counts differ ({counts:?})")));
    }
    Ok(Some(
        (0..n)
            .map(|i| {
                let tr = t.as_ref().map_or([0.0; 3], |t| [t[i][0], t[i][1], t[i][2]]);
                let rot = r.as_ref().map_or([0.0, 0.0, 0.0, 1.0], |r| r[i]);
                let sc = s.as_ref().map_or([1.0; 3], |s| [s[i][0], s[i][1], s[i][2]]);
                let cols =
                    gltf::scene::Transform::Decomposed { translation: tr, rotation: rot, scale: sc }.matrix();
                Transform::from_rows(std::array::from_fn(|r| std::array::from_fn(|c| cols[c][r] as f64)))
            })
            .collect(),
    ))
}

/// A `KHR_lights_punctual` light: a point light at its node's place, a spot light there
/// shining down the node's `-z` with its cone, a directional light shining down `-z`.
fn read_light(
    light: &gltf::khr_lights_punctual::Light,
    world: &Transform,
    at: &str,
    out: &mut ImportedScene,
    warnings: &mut BTreeSet<String>,
) {
    use gltf::khr_lights_punctual::Kind;
    let c = light.color();
    let color = Vec3::new(c[0], c[1], c[2]);
    warnings.insert(
        "light intensities and distance falloff are not modelled: each light shines with its colour at full strength"
            .into(),
    );
    let position = world.apply_point(Vec3::ZERO);
    let down = world.apply_vector(Vec3::new(0.0, 0.0, -1.0));
    let kind = match light.kind() {
        Kind::Point => LightKind::Point { position },
        Kind::Spot { inner_cone_angle, outer_cone_angle } => {
            // The schema's bounds: 0 <= inner < outer <= pi/2 (a file that breaks them is kept
            // within them).
            let outer = outer_cone_angle.to_degrees();
            let outer = if outer.is_finite() { outer.clamp(1e-3, 90.0) } else { 45.0 };
            let inner = inner_cone_angle.to_degrees();
            let inner = if inner.is_finite() { inner.clamp(0.0, outer) } else { 0.0 };
            LightKind::Spot { position, direction: down, inner_degrees: inner, outer_degrees: outer }
        }
        Kind::Directional => LightKind::Directional { direction: down },
    };
    let direction_ok = match kind {
        LightKind::Spot { direction, .. } | LightKind::Directional { direction } => {
            direction.is_finite() && direction != Vec3::ZERO
        }
        _ => true,
    };
    if !position.is_finite() || !direction_ok {
        warnings.insert(format!("{at}: a light whose node transform is degenerate is left out"));
        return;
    }
    out.lights.push(LightDef { kind, ambient: color * 0.05, diffuse: color, specular: color });
}

/// The bytes a URI names: a base64 `data:` URI, or a file beside the glTF (percent-decoded, at
/// most `limit` bytes; added to `sources`), or why not.
fn uri_bytes(
    path: &Path,
    uri: &str,
    limit: u64,
    sources: &mut Vec<PathBuf>,
) -> std::result::Result<Vec<u8>, String> {
    if uri.starts_with("data:") {
        let Some((_, data)) = uri.split_once(";base64,") else {
            return Err("a data: URI that is not base64".into());
        };
        use base64::Engine;
        return base64::engine::general_purpose::STANDARD
            .decode(data)
            .map_err(|e| format!("its base64 data does not decode: {e}"));
    }
    let name = percent_decode(uri);
    if name.contains("://") {
        return Err(format!("the URI \"{uri}\" is not a file beside the glTF"));
    }
    let file = path.parent().unwrap_or(Path::new(".")).join(&name);
    sources.push(file.clone());
    crate::error::read_limited(&file, limit).map_err(|e| format!("{e}"))
}

/// The bytes of every buffer: the GLB's `BIN` chunk, a `data:` URI, or a file beside the glTF.
/// The files read are added to `sources`.
fn read_buffers(
    path: &Path,
    doc: &gltf::Document,
    blob: Option<&[u8]>,
    sources: &mut Vec<PathBuf>,
) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::new();
    for b in doc.buffers() {
        let at = format!("buffers[{}]", b.index());
        let err = |what: String| Error::in_file(path, format!("{at}: {what}"));
        let data = match b.source() {
            gltf::buffer::Source::Bin => blob
                .ok_or_else(|| err("refers to the GLB's binary chunk, which the file does not have".into()))?
                .to_vec(),
            gltf::buffer::Source::Uri(uri) => uri_bytes(path, uri, MAX_GLTF_BYTES, sources).map_err(err)?,
        };
        if data.len() < b.length() {
            return Err(err(format!("declares {} bytes but has {}", b.length(), data.len())));
        }
        out.push(data);
    }
    Ok(out)
}

/// `%xx` escapes in a relative URI, decoded (other bytes kept).
fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The bytes of each element of an accessor (`count` slices of `size` bytes), checked against
/// its view and buffer.
fn elements<'b>(
    path: &Path,
    acc: &gltf::Accessor,
    buffers: &'b [Vec<u8>],
    at: &str,
) -> Result<Vec<&'b [u8]>> {
    let err = |what: String| Error::in_file(path, format!("{at} (accessor {}): {what}", acc.index()));
    if acc.sparse().is_some() {
        return Err(err("sparse accessors are not supported".into()));
    }
    let Some(view) = acc.view() else {
        return Err(err("has no buffer view".into()));
    };
    let comp = match acc.data_type() {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    };
    let size = comp * acc.dimensions().multiplicity();
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return Err(err(format!("byteStride {stride} is less than an element's {size} bytes")));
    }
    let data = &buffers[view.buffer().index()];
    let (start, len) = (view.offset(), view.length());
    let Some(view_bytes) = start.checked_add(len).and_then(|end| data.get(start..end)) else {
        return Err(err(format!(
            "its view (bytes {start} + {len}) lies outside its buffer of {}",
            data.len()
        )));
    };
    let count = acc.count();
    let need = if count == 0 {
        0
    } else {
        (count - 1).checked_mul(stride).and_then(|n| n.checked_add(acc.offset() + size)).unwrap_or(usize::MAX)
    };
    if need > view_bytes.len() {
        return Err(err(format!(
            "{count} elements of {size} bytes at stride {stride} from offset {} need {need} bytes; its view has {}",
            acc.offset(),
            view_bytes.len()
        )));
    }
    Ok((0..count).map(|i| &view_bytes[acc.offset() + i * stride..][..size]).collect())
}

/// An accessor of `VEC3` floats (positions, normals).
fn read_vec3(path: &Path, acc: &gltf::Accessor, buffers: &[Vec<u8>], at: &str) -> Result<Vec<Vec3>> {
    if acc.data_type() != DataType::F32 || acc.dimensions() != Dimensions::Vec3 {
        return Err(Error::in_file(
            path,
            format!(
                "{at} (accessor {}): expected VEC3 of FLOAT (quantized attributes are not supported)",
                acc.index()
            ),
        ));
    }
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    Ok(elements(path, acc, buffers, at)?
        .into_iter()
        .map(|e| Vec3::new(f(e), f(&e[4..]), f(&e[8..])))
        .collect())
}

/// An accessor of unsigned `SCALAR` indices.
fn read_indices(path: &Path, acc: &gltf::Accessor, buffers: &[Vec<u8>], at: &str) -> Result<Vec<u32>> {
    let read: fn(&[u8]) -> u32 = match (acc.data_type(), acc.dimensions()) {
        (DataType::U8, Dimensions::Scalar) => |b| b[0] as u32,
        (DataType::U16, Dimensions::Scalar) => |b| u16::from_le_bytes([b[0], b[1]]) as u32,
        (DataType::U32, Dimensions::Scalar) => |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        _ => {
            return Err(Error::in_file(
                path,
                format!(
                    "{at} (accessor {}): indices must be SCALAR of UNSIGNED_BYTE, SHORT or INT",
                    acc.index()
                ),
            ))
        }
    };
    Ok(elements(path, acc, buffers, at)?.into_iter().map(read).collect())
}

/// A glTF mesh's triangle primitives as meshes with their materials.
fn read_mesh(
    path: &Path,
    mesh: &gltf::Mesh,
    buffers: &[Vec<u8>],
    images: &mut Images,
    warnings: &mut BTreeSet<String>,
) -> Result<ImportedModel> {
    let mut model = ImportedModel::default();
    let mesh_name = mesh.name().map(str::to_owned).unwrap_or_else(|| format!("mesh{}", mesh.index()));
    for prim in mesh.primitives() {
        let at = format!("meshes[{}].primitives[{}]", mesh.index(), prim.index());
        let mode = prim.mode();
        if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
            warnings.insert(format!("{at}: points and lines are not rendered"));
            continue;
        }
        let Some(pos) = prim.get(&gltf::Semantic::Positions) else {
            return Err(Error::in_file(path, format!("{at}: has no POSITION attribute")));
        };
        let positions = read_vec3(path, &pos, buffers, &format!("{at}.attributes.POSITION"))?;
        let normals = match prim.get(&gltf::Semantic::Normals) {
            Some(n) => {
                let n = read_vec3(path, &n, buffers, &format!("{at}.attributes.NORMAL"))?;
                (n.len() == positions.len()).then_some(n)
            }
            None => None,
        };
        let order: Vec<u32> = match prim.indices() {
            Some(acc) => {
                let idx = read_indices(path, &acc, buffers, &format!("{at}.indices"))?;
                if let Some((k, &i)) = idx.iter().enumerate().find(|(_, &i)| i as usize >= positions.len()) {
                    return Err(Error::in_file(
                        path,
                        format!(
                            "{at}.indices (accessor {}): index {k} is {i}, beyond the {} vertices",
                            acc.index(),
                            positions.len()
                        ),
                    ));
                }
                idx
            }
            None => (0..positions.len() as u32).collect(),
        };
        let triangles: Vec<[u32; 3]> = match mode {
            Mode::Triangles => order.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
            Mode::TriangleStrip => (0..order.len().saturating_sub(2))
                .map(|i| {
                    if i % 2 == 0 {
                        [order[i], order[i + 1], order[i + 2]]
                    } else {
                        [order[i + 1], order[i], order[i + 2]]
                    }
                })
                .collect(),
            _ => (1..order.len().saturating_sub(1)).map(|i| [order[0], order[i], order[i + 1]]).collect(),
        };
        let material = material(&prim.material(), warnings);
        // The base colour texture, where the primitive has the coordinates it is sampled at.
        let texture = match prim.material().pbr_metallic_roughness().base_color_texture() {
            Some(info) => {
                let at = format!("materials[{}]", prim.material().index().unwrap_or(0));
                match prim.get(&gltf::Semantic::TexCoords(info.tex_coord())) {
                    None => {
                        warnings.insert(format!(
                            "{at}: its base colour texture is left out where a primitive has no TEXCOORD_{}",
                            info.tex_coord()
                        ));
                        None
                    }
                    Some(acc) => {
                        let at_uv = format!(
                            "meshes[{}].primitives[{}].attributes.TEXCOORD_{}",
                            mesh.index(),
                            prim.index(),
                            info.tex_coord()
                        );
                        let uv = read_texcoords(path, &acc, buffers, &at_uv)?;
                        match images.texture(path, &info.texture(), buffers, &at, warnings)? {
                            Some(t) if uv.len() == positions.len() => Some((t, uv)),
                            Some(_) => {
                                warnings.insert(format!(
                                    "{at_uv}: {} coordinates for {} vertices; the texture is left out",
                                    uv.len(),
                                    positions.len()
                                ));
                                None
                            }
                            None => None,
                        }
                    }
                }
            }
            None => None,
        };
        let (texcoords, material) = match texture {
            Some((t, uv)) => {
                // A textured and an untextured use of one glTF material are two of ours.
                let name = format!("{}+texture", material.name);
                if !model.textures.iter().any(|(n, _)| *n == name) {
                    model.textures.push((name.clone(), t));
                }
                (Some(uv), Material { name, ..material })
            }
            None => (None, material),
        };
        if !model.materials.iter().any(|m| m.name == material.name) {
            model.materials.push(material.clone());
        }
        model.meshes.push(ImportedMesh {
            name: format!("{mesh_name}-{}", prim.index()),
            positions,
            normals,
            triangles,
            texcoords,
            material: Some(material.name),
        });
    }
    Ok(model)
}

/// The images textures use, each read once, and the files read for them.
struct Images<'s> {
    sources: &'s mut Vec<PathBuf>,
    /// Per image: not yet looked at, or what it gave.
    read: Vec<Option<Option<super::ImportedTexture>>>,
}

impl Images<'_> {
    /// A texture's image as a PNG or JPEG file's bytes: from its buffer view, a `data:` URI or
    /// a file beside the glTF. A view outside its buffer is an error; an image that is missing,
    /// of another format or whose header does not read is left out with a warning naming it.
    fn texture(
        &mut self,
        path: &Path,
        tex: &gltf::Texture,
        buffers: &[Vec<u8>],
        at: &str,
        warnings: &mut BTreeSet<String>,
    ) -> Result<Option<super::ImportedTexture>> {
        use gltf::texture::WrappingMode;
        let s = tex.sampler();
        if s.wrap_s() != WrappingMode::Repeat || s.wrap_t() != WrappingMode::Repeat {
            warnings.insert("texture wrap modes other than REPEAT are shown as REPEAT".into());
        }
        let image = tex.source();
        let k = image.index();
        if let Some(done) = &self.read[k] {
            return Ok(done.clone());
        }
        let at = format!("{at}: images[{k}]");
        let bytes = match image.source() {
            gltf::image::Source::View { view, .. } => {
                let data = &buffers[view.buffer().index()];
                let (start, len) = (view.offset(), view.length());
                let Some(b) = start.checked_add(len).and_then(|end| data.get(start..end)) else {
                    return Err(Error::in_file(
                        path,
                        format!(
                            "{at}: its view (bytes {start} + {len}) lies outside its buffer of {}",
                            data.len()
                        ),
                    ));
                };
                Some(b.to_vec())
            }
            gltf::image::Source::Uri { uri, .. } => {
                uri_bytes(path, uri, crate::texture::MAX_TEXTURE_BYTES, self.sources).ok()
            }
        };
        let texture = bytes.and_then(|bytes| {
            let extension = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
                "png"
            } else if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
                "jpg"
            } else {
                return None;
            };
            // The header must read and its size be within what a scene decodes; the pixels
            // are decoded when a scene loads.
            crate::texture::within_limits(&bytes)
                .then(|| super::ImportedTexture { bytes: bytes.into(), extension })
        });
        if texture.is_none() {
            warnings.insert(format!(
                "{at}: the image is missing, not a PNG or JPEG, or unreadable: the material shows its base colour factor"
            ));
        }
        self.read[k] = Some(texture.clone());
        Ok(texture)
    }
}

/// An accessor of `VEC2` texture coordinates: FLOAT, or normalized UNSIGNED_BYTE or SHORT.
fn read_texcoords(path: &Path, acc: &gltf::Accessor, buffers: &[Vec<u8>], at: &str) -> Result<Vec<[f32; 2]>> {
    let read: fn(&[u8]) -> [f32; 2] = match (acc.data_type(), acc.dimensions(), acc.normalized()) {
        (DataType::F32, Dimensions::Vec2, _) => {
            |b| [f32::from_le_bytes([b[0], b[1], b[2], b[3]]), f32::from_le_bytes([b[4], b[5], b[6], b[7]])]
        }
        (DataType::U8, Dimensions::Vec2, true) => |b| [b[0] as f32 / 255.0, b[1] as f32 / 255.0],
        (DataType::U16, Dimensions::Vec2, true) => |b| {
            [u16::from_le_bytes([b[0], b[1]]) as f32 / 65535.0, u16::from_le_bytes([b[2], b[3]]) as f32 / 65535.0]
        },
        _ => {
            return Err(Error::in_file(
                path,
                format!(
                    "{at} (accessor {}): expected VEC2 of FLOAT, or of normalized UNSIGNED_BYTE or UNSIGNED_SHORT",
                    acc.index()
                ),
            ))
        }
    };
    Ok(elements(path, acc, buffers, at)?.into_iter().map(read).collect())
}

/// A glTF material in our shading: the base colour as the diffuse (and ambient) colour, a
/// specular colour and exponent from metalness and roughness (Phong's exponent of the
/// roughness: `2 / a^2 - 2` with `a = roughness^2`), the emissive factor as emission.
fn material(m: &gltf::Material, warnings: &mut BTreeSet<String>) -> Material {
    let pbr = m.pbr_metallic_roughness();
    let [r, g, b, a] = pbr.base_color_factor();
    if a < 1.0 || !matches!(m.alpha_mode(), gltf::material::AlphaMode::Opaque) {
        warnings.insert("transparency (alpha) is not shown: surfaces are opaque".into());
    }
    let base = Vec3::new(r, g, b);
    let metal = pbr.metallic_factor().clamp(0.0, 1.0);
    let alpha = pbr.roughness_factor().clamp(0.05, 1.0).powi(2);
    let e = m.emissive_factor();
    let strength = m.emissive_strength().unwrap_or(1.0);
    Material {
        name: match m.index() {
            Some(k) => m.name().map(|n| format!("{k}-{n}")).unwrap_or_else(|| format!("material{k}")),
            None => "default".into(),
        },
        ambient: base,
        diffuse: base * (1.0 - metal),
        specular: Vec3::splat(0.04 * (1.0 - metal)) + base * metal,
        emission: Vec3::new(e[0], e[1], e[2]) * strength,
        shininess: (2.0 / (alpha * alpha) - 2.0).clamp(1.0, 1e4),
        texture: None,
    }
}
