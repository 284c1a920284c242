//! Stanford `.ply`, ASCII and binary (both byte orders). Reads the `vertex` element's `x y z`
//! (and `nx ny nz` when all three are present, and texture coordinates `u v`, `s t`,
//! `texture_u texture_v` or `texture_s texture_t`, flipped to ours: `v` down the image) and the
//! `face` element's `vertex_indices` (or `vertex_index`) list, fan-triangulating polygons;
//! other elements and properties are skipped.

use super::{ImportedMesh, ImportedModel};
use crate::{Error, Result};
use coray_geom::Vec3;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
enum Prop {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Prop>,
}

#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Le,
    Be,
}

/// A cursor over the body that reads values in the file's encoding.
struct Body<'a> {
    path: &'a Path,
    b: &'a [u8],
    pos: usize,
    enc: Encoding,
    /// For ASCII: the current line number.
    line: u32,
}

impl<'a> Body<'a> {
    fn err(&self, msg: impl Into<String>) -> Error {
        match self.enc {
            Encoding::Ascii => Error::at_line(self.path, self.line, 1, msg),
            _ => Error::at_byte(self.path, self.pos as u64, msg),
        }
    }

    fn ascii_token(&mut self) -> Result<&'a str> {
        loop {
            while self.pos < self.b.len()
                && (self.b[self.pos] == b' ' || self.b[self.pos] == b'\t' || self.b[self.pos] == b'\r')
            {
                self.pos += 1;
            }
            if self.pos < self.b.len() && self.b[self.pos] == b'\n' {
                self.pos += 1;
                self.line += 1;
                continue;
            }
            break;
        }
        let s = self.pos;
        while self.pos < self.b.len() && !self.b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if s == self.pos {
            return Err(self.err("file ends before all elements are read"));
        }
        std::str::from_utf8(&self.b[s..self.pos]).map_err(|_| self.err("value is not text"))
    }

    fn read(&mut self, t: Scalar) -> Result<f64> {
        if self.enc == Encoding::Ascii {
            let tok = self.ascii_token()?;
            return tok.parse::<f64>().map_err(|_| self.err(format!("\"{tok}\" is not a number")));
        }
        let n = t.size();
        if self.pos + n > self.b.len() {
            return Err(self.err("file ends before all elements are read"));
        }
        let mut raw = [0u8; 8];
        raw[..n].copy_from_slice(&self.b[self.pos..self.pos + n]);
        if self.enc == Encoding::Be {
            raw[..n].reverse();
        }
        self.pos += n;
        Ok(match t {
            Scalar::I8 => raw[0] as i8 as f64,
            Scalar::U8 => raw[0] as f64,
            Scalar::I16 => i16::from_le_bytes([raw[0], raw[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([raw[0], raw[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(raw),
        })
    }
}

pub fn parse_ply(path: &Path, b: &[u8]) -> Result<ImportedModel> {
    // Header: text lines up to "end_header".
    let mut pos = 0usize;
    let mut line_no = 0u32;
    let mut elements: Vec<Element> = Vec::new();
    let mut enc = None;
    loop {
        let end = b[pos..].iter().position(|&c| c == b'\n').map(|i| pos + i).ok_or_else(|| {
            Error::at_line(path, line_no + 1, 1, "file ends inside the PLY header (no end_header)")
        })?;
        line_no += 1;
        let line = std::str::from_utf8(&b[pos..end])
            .map_err(|_| Error::at_line(path, line_no, 1, "header line is not text"))?
            .trim();
        pos = end + 1;
        let err = |m: String| Error::at_line(path, line_no, 1, m);
        let toks: Vec<&str> = line.split_whitespace().collect();
        if line_no == 1 {
            if line != "ply" {
                return Err(err("not a PLY file (the first line must be \"ply\")".into()));
            }
            continue;
        }
        match toks.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                enc = Some(match toks.get(1).copied() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::Le,
                    Some("binary_big_endian") => Encoding::Be,
                    other => {
                        return Err(err(format!(
                            "format {other:?}: expected ascii, binary_little_endian or binary_big_endian"
                        )))
                    }
                });
            }
            Some("element") => {
                if toks.len() != 3 {
                    return Err(err("expected \"element NAME COUNT\"".into()));
                }
                let count: u64 = toks[2]
                    .parse()
                    .map_err(|_| err(format!("element count \"{}\" is not a whole number", toks[2])))?;
                elements.push(Element { name: toks[1].into(), count, props: Vec::new() });
            }
            Some("property") => {
                let el = elements.last_mut().ok_or_else(|| err("property before any element".into()))?;
                let p = if toks.get(1) == Some(&"list") {
                    if toks.len() != 5 {
                        return Err(err("expected \"property list COUNT_TYPE ITEM_TYPE NAME\"".into()));
                    }
                    let ct =
                        Scalar::parse(toks[2]).ok_or_else(|| err(format!("unknown type \"{}\"", toks[2])))?;
                    let it =
                        Scalar::parse(toks[3]).ok_or_else(|| err(format!("unknown type \"{}\"", toks[3])))?;
                    if matches!(ct, Scalar::F32 | Scalar::F64) {
                        return Err(err("a list count must have an integer type".into()));
                    }
                    Prop::List(toks[4].into(), ct, it)
                } else {
                    if toks.len() != 3 {
                        return Err(err("expected \"property TYPE NAME\"".into()));
                    }
                    let t =
                        Scalar::parse(toks[1]).ok_or_else(|| err(format!("unknown type \"{}\"", toks[1])))?;
                    Prop::Scalar(toks[2].into(), t)
                };
                el.props.push(p);
            }
            Some("end_header") => break,
            Some(other) => return Err(err(format!("unknown PLY header keyword \"{other}\""))),
        }
    }
    let enc = enc.ok_or_else(|| Error::at_line(path, line_no, 1, "the PLY header has no format line"))?;
    let remaining = (b.len() - pos) as u64;
    // Every element takes at least one byte (binary) or two (ASCII value and separator):
    // counts beyond that cannot be in the file, so refuse them before allocating.
    for e in &elements {
        let min = e
            .props
            .iter()
            .map(|p| match p {
                Prop::Scalar(_, t) => t.size(),
                Prop::List(_, c, _) => c.size(),
            })
            .sum::<usize>()
            .max(1) as u64;
        let min = if enc == Encoding::Ascii { 2 * e.props.len().max(1) as u64 } else { min };
        if e.count.saturating_mul(min) > remaining {
            return Err(Error::at_line(path, line_no, 1, format!("element \"{}\" claims {} entries, more than the file's {remaining} remaining bytes can hold", e.name, e.count)));
        }
    }
    let mut body = Body { path, b, pos, enc, line: line_no + 1 };
    let mut positions: Vec<Vec3> = Vec::new();
    let mut normals: Vec<Vec3> = Vec::new();
    let mut texcoords: Vec<[f32; 2]> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut have_vertices = false;
    let mut vals: Vec<f64> = Vec::new();
    for e in &elements {
        let is_vertex = e.name == "vertex";
        let is_face = e.name == "face";
        let find = |n: &str| e.props.iter().position(|p| matches!(p, Prop::Scalar(name, _) if name == n));
        let (xi, yi, zi) = (find("x"), find("y"), find("z"));
        let (nxi, nyi, nzi) = (find("nx"), find("ny"), find("nz"));
        let with_normals = nxi.is_some() && nyi.is_some() && nzi.is_some();
        // Texture coordinates under any of their usual names.
        let uv = [("u", "v"), ("s", "t"), ("texture_u", "texture_v"), ("texture_s", "texture_t")]
            .iter()
            .find_map(|(a, b)| Some((find(a)?, find(b)?)));
        if is_vertex {
            if xi.is_none() || yi.is_none() || zi.is_none() {
                return Err(Error::at_line(
                    path,
                    line_no,
                    1,
                    "the vertex element needs x, y and z properties",
                ));
            }
            have_vertices = true;
        }
        let face_list = e
            .props
            .iter()
            .position(|p| matches!(p, Prop::List(n, _, _) if n == "vertex_indices" || n == "vertex_index"));
        if is_face && face_list.is_none() {
            return Err(Error::at_line(path, line_no, 1, "the face element needs a vertex_indices list"));
        }
        for _ in 0..e.count {
            vals.clear();
            let mut poly: Vec<u32> = Vec::new();
            for (pi, p) in e.props.iter().enumerate() {
                match p {
                    Prop::Scalar(_, t) => vals.push(body.read(*t)?),
                    Prop::List(_, ct, it) => {
                        let n = body.read(*ct)?;
                        if !(0.0..=1.0e6).contains(&n) || n.fract() != 0.0 {
                            return Err(body.err(format!("list length {n} is not a sensible count")));
                        }
                        vals.push(0.0);
                        for _ in 0..n as usize {
                            let v = body.read(*it)?;
                            if is_face && Some(pi) == face_list {
                                if !(v >= 0.0 && v.fract() == 0.0 && v < positions.len() as f64) {
                                    return Err(body.err(format!(
                                        "face vertex index {v} is out of range: {} vertices",
                                        positions.len()
                                    )));
                                }
                                poly.push(v as u32);
                            }
                        }
                    }
                }
            }
            if is_vertex {
                let g = |i: Option<usize>| vals[i.unwrap_or(0)] as f32;
                positions.push(Vec3::new(g(xi), g(yi), g(zi)));
                if with_normals {
                    normals.push(Vec3::new(g(nxi), g(nyi), g(nzi)));
                }
                // PLY's v runs up the image, ours (glTF's) down it.
                if let Some((ui, vi)) = uv {
                    texcoords.push([vals[ui] as f32, 1.0 - vals[vi] as f32]);
                }
            } else if is_face {
                if !have_vertices {
                    return Err(body.err("faces come before the vertex element"));
                }
                if poly.len() >= 3 {
                    for k in 1..poly.len() - 1 {
                        triangles.push([poly[0], poly[k], poly[k + 1]]);
                    }
                }
            }
        }
    }
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into());
    let normals = (normals.len() == positions.len() && !normals.is_empty()).then_some(normals);
    let texcoords = (texcoords.len() == positions.len() && !texcoords.is_empty()).then_some(texcoords);
    let mut model = ImportedModel::default();
    if !triangles.is_empty() {
        model.meshes.push(ImportedMesh { name, positions, normals, triangles, texcoords, material: None });
    }
    Ok(model)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_agree() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
        let a = parse_ply(Path::new("a.ply"), ascii).unwrap();
        let mut bin = b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
        for p in [[0f32, 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]] {
            for v in p {
                bin.extend_from_slice(&v.to_be_bytes());
            }
        }
        bin.push(4);
        for i in [0i32, 1, 2, 3] {
            bin.extend_from_slice(&i.to_be_bytes());
        }
        let b = parse_ply(Path::new("b.ply"), &bin).unwrap();
        assert_eq!(a.meshes[0].triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(a.meshes[0].positions, b.meshes[0].positions);
        assert_eq!(a.meshes[0].triangles, b.meshes[0].triangles);
        for n in 0..bin.len() - 1 {
            assert!(parse_ply(Path::new("b.ply"), &bin[..n]).is_err(), "truncated at {n}");
        }
    }

    #[test]
    fn huge_counts_are_refused_before_allocating() {
        let src = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        let e = parse_ply(Path::new("h.ply"), src).unwrap_err().to_string();
        assert!(e.contains("claims"), "{e}");
    }
}
