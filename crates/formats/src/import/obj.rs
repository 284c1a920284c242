//! Wavefront `.obj` with `.mtl` materials, read line by line so that each error names its line.
//!
//! Read: `v`, `vn`, `f` (with `v`, `v/vt`, `v/vt/vn` and `v//vn` corners, negative indices,
//! polygons fan-triangulated), `o` and `g` (start a new mesh), `usemtl` (a new mesh per
//! material) and `mtllib` (`Ka`, `Kd`, `Ks`, `Ke`, `Ns`, resolved relative to the `.obj`).
//! Texture coordinates and other statements are skipped.

use super::{ImportedMesh, ImportedModel};
use crate::object::Material;
use crate::{Error, Result};
use coray_geom::Vec3;
use std::collections::HashMap;
use std::path::Path;

struct Group {
    name: String,
    material: Option<String>,
    /// (position index, normal index) per unified vertex.
    corners: Vec<(u32, Option<u32>)>,
    lookup: HashMap<(u32, Option<u32>), u32>,
    triangles: Vec<[u32; 3]>,
}

impl Group {
    fn new(name: String, material: Option<String>) -> Group {
        Group { name, material, corners: Vec::new(), lookup: HashMap::new(), triangles: Vec::new() }
    }
}

fn parse_floats<const N: usize>(path: &Path, line: u32, rest: &str, what: &str) -> Result<[f32; N]> {
    let mut out = [0f32; N];
    let mut it = rest.split_whitespace();
    for (i, slot) in out.iter_mut().enumerate() {
        let tok = it
            .next()
            .ok_or_else(|| Error::at_line(path, line, 1, format!("{what} needs {N} numbers, found {i}")))?;
        *slot = tok
            .parse()
            .map_err(|_| Error::at_line(path, line, 1, format!("{what}: \"{tok}\" is not a number")))?;
    }
    Ok(out)
}

/// Resolves a 1-based (or negative, relative) OBJ index against `n` elements.
fn resolve_index(path: &Path, line: u32, tok: &str, n: usize, what: &str) -> Result<u32> {
    let i: i64 = tok.parse().map_err(|_| {
        Error::at_line(path, line, 1, format!("face {what} index \"{tok}\" is not a whole number"))
    })?;
    let r = if i > 0 {
        i - 1
    } else if i < 0 {
        n as i64 + i
    } else {
        -1
    };
    if r < 0 || r >= n as i64 {
        return Err(Error::at_line(
            path,
            line,
            1,
            format!("face {what} index {i} is out of range: {n} defined so far"),
        ));
    }
    Ok(r as u32)
}

pub fn parse_obj(path: &Path, bytes: &[u8]) -> Result<ImportedModel> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::at_byte(path, e.valid_up_to() as u64, "the file is not UTF-8 text"))?;
    let mut positions: Vec<Vec3> = Vec::new();
    let mut normals: Vec<Vec3> = Vec::new();
    let mut groups: Vec<Group> = vec![Group::new("default".into(), None)];
    let mut materials: Vec<Material> = Vec::new();
    let mut current_name = String::from("default");
    let mut warnings = Vec::new();
    for (line, kw, rest) in keyword_lines(text) {
        let rest = rest.trim();
        match kw {
            "v" => {
                let [x, y, z] = parse_floats::<3>(path, line, rest, "vertex 'v'")?;
                positions.push(Vec3::new(x, y, z));
            }
            "vn" => {
                let [x, y, z] = parse_floats::<3>(path, line, rest, "normal 'vn'")?;
                normals.push(Vec3::new(x, y, z));
            }
            "f" => {
                let g = groups.last_mut().expect("there is always a group");
                let mut poly: Vec<u32> = Vec::new();
                for corner in rest.split_whitespace() {
                    let mut parts = corner.split('/');
                    let vtok = parts.next().unwrap_or("");
                    let v = resolve_index(path, line, vtok, positions.len(), "vertex")?;
                    let _vt = parts.next();
                    let n = match parts.next() {
                        Some(t) if !t.is_empty() => {
                            Some(resolve_index(path, line, t, normals.len(), "normal")?)
                        }
                        _ => None,
                    };
                    if parts.next().is_some() {
                        return Err(Error::at_line(
                            path,
                            line,
                            1,
                            format!("face corner \"{corner}\" has more than three parts"),
                        ));
                    }
                    let key = (v, n);
                    let idx = match g.lookup.get(&key) {
                        Some(&i) => i,
                        None => {
                            let i = g.corners.len() as u32;
                            g.corners.push(key);
                            g.lookup.insert(key, i);
                            i
                        }
                    };
                    poly.push(idx);
                }
                if poly.len() < 3 {
                    return Err(Error::at_line(
                        path,
                        line,
                        1,
                        format!("face has {} corners; at least 3 are needed", poly.len()),
                    ));
                }
                for k in 1..poly.len() - 1 {
                    g.triangles.push([poly[0], poly[k], poly[k + 1]]);
                }
            }
            "o" | "g" => {
                current_name = if rest.is_empty() { "default".into() } else { rest.to_string() };
                let mat = groups.last().and_then(|g| g.material.clone());
                groups.push(Group::new(current_name.clone(), mat));
            }
            "usemtl" => {
                groups.push(Group::new(current_name.clone(), Some(rest.to_string())));
            }
            "mtllib" => {
                for name in rest.split_whitespace() {
                    let mpath = crate::xml::resolve(path, name);
                    let mbytes = match crate::error::read_limited(&mpath, 1 << 28) {
                        Ok(b) => b,
                        Err(e) => {
                            warnings.push(format!(
                                "{}: line {line}: material library not read, using default materials: {e}",
                                path.display()
                            ));
                            continue;
                        }
                    };
                    for m in parse_mtl(&mpath, &mbytes)? {
                        if !materials.iter().any(|o| o.name == m.name) {
                            materials.push(m);
                        }
                    }
                }
            }
            // Texture coordinates, smoothing groups, free-form geometry and the rest: not ours.
            _ => {}
        }
    }
    let mut model = ImportedModel { meshes: Vec::new(), materials, textures: Vec::new(), warnings };
    let has_normals = !normals.is_empty();
    let mut names_seen: HashMap<String, u32> = HashMap::new();
    for g in groups {
        if g.triangles.is_empty() {
            continue;
        }
        let pos: Vec<Vec3> = g.corners.iter().map(|&(v, _)| positions[v as usize]).collect();
        let nrm = if has_normals && g.corners.iter().all(|(_, n)| n.is_some()) {
            Some(g.corners.iter().map(|&(_, n)| normals[n.unwrap_or(0) as usize]).collect())
        } else {
            None
        };
        let count = names_seen.entry(g.name.clone()).or_insert(0);
        *count += 1;
        let name = if *count > 1 { format!("{}.{}", g.name, count) } else { g.name.clone() };
        if let Some(m) = &g.material {
            if !model.materials.iter().any(|x| &x.name == m) {
                model.materials.push(Material::default_named(m));
            }
        }
        model.meshes.push(ImportedMesh {
            name,
            positions: pos,
            normals: nrm,
            triangles: g.triangles,
            texcoords: None,
            material: g.material,
        });
    }
    Ok(model)
}

/// The non-empty lines of an OBJ or MTL file without their `#` comments: line number (from 1),
/// the keyword, and the rest of the line.
fn keyword_lines(text: &str) -> impl Iterator<Item = (u32, &str, &str)> {
    text.lines().enumerate().filter_map(|(ln, raw)| {
        let l = raw.split('#').next().unwrap_or("").trim();
        if l.is_empty() {
            return None;
        }
        let (kw, rest) = l.split_once(char::is_whitespace).unwrap_or((l, ""));
        Some(((ln + 1) as u32, kw, rest))
    })
}

/// Parses a `.mtl` file.
pub fn parse_mtl(path: &Path, bytes: &[u8]) -> Result<Vec<Material>> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::at_byte(path, e.valid_up_to() as u64, "the file is not UTF-8 text"))?;
    let mut out: Vec<Material> = Vec::new();
    for (line, kw, rest) in keyword_lines(text) {
        if kw == "newmtl" {
            let mut m = Material::default_named(rest.trim());
            m.specular = Vec3::ZERO;
            out.push(m);
            continue;
        }
        let Some(m) = out.last_mut() else {
            if matches!(kw, "Ka" | "Kd" | "Ks" | "Ke" | "Ns") {
                return Err(Error::at_line(path, line, 1, format!("\"{kw}\" before any newmtl")));
            }
            continue;
        };
        let color = || -> Result<Vec3> {
            let [r, g, b] = parse_floats::<3>(path, line, rest, kw)?;
            Ok(Vec3::new(r, g, b))
        };
        match kw {
            "Ka" => m.ambient = color()?,
            "Kd" => m.diffuse = color()?,
            "Ks" => m.specular = color()?,
            "Ke" => m.emission = color()?,
            "Ns" => m.shininess = parse_floats::<1>(path, line, rest, "Ns")?[0].clamp(0.0, 10000.0),
            _ => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quads_negative_indices_and_normals() {
        let src = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\no quad\nf -4//1 -3//1 -2//1 -1//1\n";
        let m = parse_obj(Path::new("q.obj"), src.as_bytes()).unwrap();
        assert_eq!(m.meshes.len(), 1);
        assert_eq!(m.meshes[0].name, "quad");
        assert_eq!(m.meshes[0].triangles.len(), 2);
        assert_eq!(m.meshes[0].normals.as_ref().unwrap()[0], Vec3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse_obj(Path::new("b.obj"), b"v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("out of range"), "{e}");
        let e = parse_obj(Path::new("b.obj"), b"v 0 zero 0\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("not a number"), "{e}");
        let e = parse_obj(Path::new("b.obj"), b"v 0 0 0\nf 1 1\n").unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
    }
}
