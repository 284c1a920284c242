//! The Autodesk `.3ds` chunk reader and writer, written here (the `ds3` crate panics on fuzzed
//! input). A chunk is a little-endian `u16` id and a `u32` length that counts its 6-byte
//! header; every length is checked against its parent's end before it is followed.
//!
//! Read: objects (`0x4000`) with triangle meshes (`0x4100`): vertex lists (`0x4110`), face
//! lists (`0x4120`) and their per-material face groups (`0x4130`); materials (`0xAFFF`) with
//! name, ambient, diffuse and specular colours, shininess and self-illumination. A mesh whose
//! faces use several materials becomes one mesh per material. Other chunks (cameras, lights,
//! keyframes) are skipped.

use super::{ImportedMesh, ImportedModel};
use crate::object::Material;
use crate::{Error, Result};
use coray_geom::Vec3;
use std::path::Path;

const MAIN: u16 = 0x4D4D;
const VERSION: u16 = 0x0002;
const EDITOR: u16 = 0x3D3D;
const MESH_VERSION: u16 = 0x3D3E;
const OBJECT: u16 = 0x4000;
const TRIMESH: u16 = 0x4100;
const VERTICES: u16 = 0x4110;
const FACES: u16 = 0x4120;
const FACE_MATERIAL: u16 = 0x4130;
const MATERIAL: u16 = 0xAFFF;
const MAT_NAME: u16 = 0xA000;
const MAT_AMBIENT: u16 = 0xA010;
const MAT_DIFFUSE: u16 = 0xA020;
const MAT_SPECULAR: u16 = 0xA030;
const MAT_SHININESS: u16 = 0xA040;
const MAT_SELF_ILPCT: u16 = 0xA084;
const COLOR_F32: u16 = 0x0010;
const COLOR_U8: u16 = 0x0011;
const COLOR_U8_GAMMA: u16 = 0x0012;
const COLOR_F32_GAMMA: u16 = 0x0013;
const PCT_U16: u16 = 0x0030;
const PCT_F32: u16 = 0x0031;

const MAX_DEPTH: u32 = 32;

struct Reader<'a> {
    path: &'a Path,
    b: &'a [u8],
}

#[derive(Clone, Copy)]
struct Chunk {
    id: u16,
    /// Offset of the chunk header.
    start: usize,
    /// Offset of the data after the header.
    data: usize,
    end: usize,
}

impl<'a> Reader<'a> {
    fn err(&self, off: usize, msg: impl Into<String>) -> Error {
        Error::at_byte(self.path, off as u64, msg)
    }

    /// The count of a list chunk `s` (a u16, then `count` items of `item_bytes` each), checked
    /// against the chunk's size.
    fn list(&self, s: Chunk, list: &str, items: &str, item_bytes: usize) -> Result<usize> {
        let n = self.u16_at(s.data, s.end, &format!("{list} count"))? as usize;
        if s.data + 2 + item_bytes * n > s.end {
            return Err(self.err(
                s.data,
                format!(
                    "{list} list of {n} {items} needs {} bytes, the chunk has {}",
                    2 + item_bytes * n,
                    s.end - s.data
                ),
            ));
        }
        Ok(n)
    }

    /// The chunks between `from` and `end`.
    fn chunks(&self, from: usize, end: usize, parent: &str) -> Result<Vec<Chunk>> {
        let mut out = Vec::new();
        let mut p = from;
        while p < end {
            if end - p < 6 {
                return Err(self.err(
                    p,
                    format!("{} stray bytes at the end of {parent}, too few for a chunk header", end - p),
                ));
            }
            let id = u16::from_le_bytes([self.b[p], self.b[p + 1]]);
            let len =
                u32::from_le_bytes([self.b[p + 2], self.b[p + 3], self.b[p + 4], self.b[p + 5]]) as usize;
            if len < 6 {
                return Err(
                    self.err(p + 2, format!("chunk {id:#06x} has length {len}, less than its 6-byte header"))
                );
            }
            if len > end - p {
                return Err(self.err(
                    p + 2,
                    format!("chunk {id:#06x} of {len} bytes overruns {parent}, which ends at byte {end}"),
                ));
            }
            out.push(Chunk { id, start: p, data: p + 6, end: p + len });
            p += len;
        }
        Ok(out)
    }

    fn u16_at(&self, off: usize, end: usize, what: &str) -> Result<u16> {
        if off + 2 > end {
            return Err(self.err(off, format!("chunk ends before the {what}")));
        }
        Ok(u16::from_le_bytes([self.b[off], self.b[off + 1]]))
    }

    fn f32_at(&self, off: usize) -> f32 {
        f32::from_le_bytes([self.b[off], self.b[off + 1], self.b[off + 2], self.b[off + 3]])
    }

    /// A zero-terminated string starting at `off`; returns it and the offset after the zero.
    fn cstr(&self, off: usize, end: usize) -> Result<(String, usize)> {
        let rest = &self.b[off..end];
        let n = rest
            .iter()
            .position(|&c| c == 0)
            .ok_or_else(|| self.err(off, "name is not zero-terminated within its chunk"))?;
        Ok((String::from_utf8_lossy(&rest[..n]).into_owned(), off + n + 1))
    }

    fn color(&self, c: &Chunk) -> Result<Vec3> {
        let mut lin = None;
        let mut gam = None;
        for s in self.chunks(c.data, c.end, "a colour chunk")? {
            let n = s.end - s.data;
            match s.id {
                COLOR_F32 | COLOR_F32_GAMMA if n >= 12 => {
                    let v = Vec3::new(self.f32_at(s.data), self.f32_at(s.data + 4), self.f32_at(s.data + 8));
                    if s.id == COLOR_F32 {
                        lin = Some(v)
                    } else {
                        gam = Some(v)
                    }
                }
                COLOR_U8 | COLOR_U8_GAMMA if n >= 3 => {
                    let v = Vec3::new(
                        self.b[s.data] as f32,
                        self.b[s.data + 1] as f32,
                        self.b[s.data + 2] as f32,
                    ) / 255.0;
                    if s.id == COLOR_U8 {
                        gam = gam.or(Some(v))
                    } else {
                        lin = lin.or(Some(v))
                    }
                }
                COLOR_F32 | COLOR_F32_GAMMA | COLOR_U8 | COLOR_U8_GAMMA => {
                    return Err(
                        self.err(s.start, format!("colour chunk {:#06x} is too short ({n} bytes)", s.id))
                    )
                }
                _ => {}
            }
        }
        let v = lin.or(gam).unwrap_or(Vec3::ZERO);
        if !v.is_finite() {
            return Err(self.err(c.start, "colour is not finite"));
        }
        Ok(v)
    }

    fn percent(&self, c: &Chunk) -> Result<f32> {
        for s in self.chunks(c.data, c.end, "a percentage chunk")? {
            match s.id {
                PCT_U16 if s.end - s.data >= 2 => {
                    return Ok(self.u16_at(s.data, s.end, "percentage")? as f32 / 100.0)
                }
                PCT_F32 if s.end - s.data >= 4 => {
                    let v = self.f32_at(s.data);
                    return if v.is_finite() {
                        Ok(v / 100.0)
                    } else {
                        Err(self.err(s.data, "percentage is not finite"))
                    };
                }
                PCT_U16 | PCT_F32 => return Err(self.err(s.start, "percentage chunk is too short")),
                _ => {}
            }
        }
        Ok(0.0)
    }

    fn material(&self, c: &Chunk) -> Result<Material> {
        let mut m = Material::default_named("");
        m.specular = Vec3::ZERO;
        let mut self_illum = 0.0;
        for s in self.chunks(c.data, c.end, "a material chunk")? {
            match s.id {
                MAT_NAME => m.name = self.cstr(s.data, s.end)?.0,
                MAT_AMBIENT => m.ambient = self.color(&s)?,
                MAT_DIFFUSE => m.diffuse = self.color(&s)?,
                MAT_SPECULAR => m.specular = self.color(&s)?,
                // 3ds shininess is a percentage; map 0..1 to a Phong exponent of 1..128.
                MAT_SHININESS => m.shininess = 1.0 + 127.0 * self.percent(&s)?.clamp(0.0, 1.0),
                MAT_SELF_ILPCT => self_illum = self.percent(&s)?.clamp(0.0, 1.0),
                _ => {}
            }
        }
        m.emission = m.diffuse * self_illum;
        Ok(m)
    }

    fn trimesh(&self, c: &Chunk, name: &str, out: &mut Vec<ImportedMesh>) -> Result<()> {
        let mut positions: Vec<Vec3> = Vec::new();
        let mut faces: Vec<([u32; 3], usize)> = Vec::new();
        let mut groups: Vec<(String, Vec<u16>)> = Vec::new();
        for s in self.chunks(c.data, c.end, "a triangle mesh chunk")? {
            match s.id {
                VERTICES => {
                    let n = self.list(s, "vertex", "vertices", 12)?;
                    positions = (0..n)
                        .map(|i| {
                            let o = s.data + 2 + 12 * i;
                            Vec3::new(self.f32_at(o), self.f32_at(o + 4), self.f32_at(o + 8))
                        })
                        .collect();
                }
                FACES => {
                    let n = self.list(s, "face", "faces", 8)?;
                    let list_end = s.data + 2 + 8 * n;
                    faces = (0..n)
                        .map(|i| {
                            let o = s.data + 2 + 8 * i;
                            let idx = |k: usize| {
                                u16::from_le_bytes([self.b[o + 2 * k], self.b[o + 2 * k + 1]]) as u32
                            };
                            ([idx(0), idx(1), idx(2)], o)
                        })
                        .collect();
                    for g in self.chunks(list_end, s.end, "a face list chunk")? {
                        if g.id == FACE_MATERIAL {
                            let (mat, p) = self.cstr(g.data, g.end)?;
                            let k = self.u16_at(p, g.end, "face group count")? as usize;
                            if p + 2 + 2 * k > g.end {
                                return Err(self.err(
                                    p,
                                    format!("material group of {k} faces is longer than its chunk"),
                                ));
                            }
                            let mut ids = Vec::with_capacity(k);
                            for i in 0..k {
                                let f = self.u16_at(p + 2 + 2 * i, g.end, "face index")?;
                                if f as usize >= n {
                                    return Err(self.err(
                                        p + 2 + 2 * i,
                                        format!("material group names face {f}, but the list has {n} faces"),
                                    ));
                                }
                                ids.push(f);
                            }
                            groups.push((mat, ids));
                        }
                    }
                }
                _ => {}
            }
        }
        for (f, off) in &faces {
            if let Some(&bad) = f.iter().find(|&&i| i as usize >= positions.len()) {
                return Err(self.err(
                    *off,
                    format!("face uses vertex {bad}, but the mesh has {} vertices", positions.len()),
                ));
            }
        }
        if faces.is_empty() {
            return Ok(());
        }
        // Split by material: faces in no group keep no material.
        let mut assigned: Vec<Option<usize>> = vec![None; faces.len()];
        for (gi, (_, ids)) in groups.iter().enumerate() {
            for &f in ids {
                assigned[f as usize] = Some(gi);
            }
        }
        let mut parts: Vec<(Option<usize>, Vec<[u32; 3]>)> = Vec::new();
        for (fi, (f, _)) in faces.iter().enumerate() {
            let key = assigned[fi];
            match parts.iter_mut().find(|(k, _)| *k == key) {
                Some((_, v)) => v.push(*f),
                None => parts.push((key, vec![*f])),
            }
        }
        let multi = parts.len() > 1;
        for (key, tris) in parts {
            let material = key.map(|g| groups[g].0.clone());
            let mesh_name = match (&material, multi) {
                (Some(m), true) => format!("{name}:{m}"),
                _ => name.to_string(),
            };
            out.push(ImportedMesh {
                name: mesh_name,
                positions: positions.clone(),
                normals: None,
                triangles: tris,
                texcoords: None,
                material,
            });
        }
        Ok(())
    }

    fn walk(
        &self,
        from: usize,
        end: usize,
        parent: &str,
        depth: u32,
        model: &mut ImportedModel,
    ) -> Result<()> {
        if depth > MAX_DEPTH {
            return Err(self.err(from, "chunks nested too deeply"));
        }
        for c in self.chunks(from, end, parent)? {
            match c.id {
                EDITOR => self.walk(c.data, c.end, "the editor chunk", depth + 1, model)?,
                MATERIAL => {
                    let m = self.material(&c)?;
                    if !model.materials.iter().any(|o| o.name == m.name) {
                        model.materials.push(m);
                    }
                }
                OBJECT => {
                    let (name, p) = self.cstr(c.data, c.end)?;
                    for s in self.chunks(p, c.end, "an object chunk")? {
                        if s.id == TRIMESH {
                            self.trimesh(&s, &name, &mut model.meshes)?;
                        }
                    }
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// Parses a `.3ds` file.
pub fn parse_3ds(path: &Path, b: &[u8]) -> Result<ImportedModel> {
    let r = Reader { path, b };
    let top = r.chunks(0, b.len(), "the file")?;
    let main = top
        .first()
        .ok_or_else(|| Error::at_byte(path, 0, "empty file: expected a .3ds main chunk (0x4d4d)"))?;
    if main.id != MAIN {
        return Err(Error::at_byte(
            path,
            0,
            format!("first chunk is {:#06x}: expected the .3ds main chunk 0x4d4d", main.id),
        ));
    }
    let mut model = ImportedModel::default();
    r.walk(main.data, main.end, "the main chunk", 0, &mut model)?;
    // Materials referenced but not defined get a default.
    for m in &model.meshes {
        if let Some(name) = &m.material {
            if !model.materials.iter().any(|x| &x.name == name) {
                model.materials.push(Material::default_named(name));
            }
        }
    }
    Ok(model)
}

/// Writes a chunk whose data `body` fills in; patches the length afterwards.
fn chunk(out: &mut Vec<u8>, id: u16, body: impl FnOnce(&mut Vec<u8>)) {
    let start = out.len();
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    body(out);
    let len = (out.len() - start) as u32;
    out[start + 2..start + 6].copy_from_slice(&len.to_le_bytes());
}

fn color_chunk(out: &mut Vec<u8>, id: u16, c: Vec3) {
    chunk(out, id, |o| {
        chunk(o, COLOR_F32, |o| {
            for v in c.to_array() {
                o.extend_from_slice(&v.to_le_bytes());
            }
        })
    });
}

/// Serialises a model as `.3ds`. Each mesh must have at most 65535 vertices and faces (the
/// format's limit); split larger meshes first.
pub fn model_to_3ds(model: &ImportedModel) -> std::result::Result<Vec<u8>, String> {
    for m in &model.meshes {
        if m.positions.len() > 65535 || m.triangles.len() > 65535 {
            return Err(format!("mesh \"{}\" has more than 65535 vertices or faces, the .3ds limit", m.name));
        }
    }
    let mut out = Vec::new();
    chunk(&mut out, MAIN, |o| {
        chunk(o, VERSION, |o| o.extend_from_slice(&3u32.to_le_bytes()));
        chunk(o, EDITOR, |o| {
            chunk(o, MESH_VERSION, |o| o.extend_from_slice(&3u32.to_le_bytes()));
            for m in &model.materials {
                chunk(o, MATERIAL, |o| {
                    chunk(o, MAT_NAME, |o| {
                        o.extend_from_slice(m.name.as_bytes());
                        o.push(0);
                    });
                    color_chunk(o, MAT_AMBIENT, m.ambient);
                    color_chunk(o, MAT_DIFFUSE, m.diffuse);
                    color_chunk(o, MAT_SPECULAR, m.specular);
                    chunk(o, MAT_SHININESS, |o| {
                        chunk(o, PCT_F32, |o| {
                            let pct = ((m.shininess - 1.0) / 127.0).clamp(0.0, 1.0) * 100.0;
                            o.extend_from_slice(&pct.to_le_bytes())
                        })
                    });
                });
            }
            for m in &model.meshes {
                chunk(o, OBJECT, |o| {
                    o.extend_from_slice(m.name.as_bytes());
                    o.push(0);
                    chunk(o, TRIMESH, |o| {
                        chunk(o, VERTICES, |o| {
                            o.extend_from_slice(&(m.positions.len() as u16).to_le_bytes());
                            for p in &m.positions {
                                for v in p.to_array() {
                                    o.extend_from_slice(&v.to_le_bytes());
                                }
                            }
                        });
                        chunk(o, FACES, |o| {
                            o.extend_from_slice(&(m.triangles.len() as u16).to_le_bytes());
                            for t in &m.triangles {
                                for &i in t {
                                    o.extend_from_slice(&(i as u16).to_le_bytes());
                                }
                                o.extend_from_slice(&7u16.to_le_bytes());
                            }
                            if let Some(mat) = &m.material {
                                chunk(o, FACE_MATERIAL, |o| {
                                    o.extend_from_slice(mat.as_bytes());
                                    o.push(0);
                                    o.extend_from_slice(&(m.triangles.len() as u16).to_le_bytes());
                                    for i in 0..m.triangles.len() {
                                        o.extend_from_slice(&(i as u16).to_le_bytes());
                                    }
                                });
                            }
                        });
                    });
                });
            }
        });
    });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> ImportedModel {
        let mut mat = Material::default_named("red");
        mat.diffuse = Vec3::new(1.0, 0.0, 0.0);
        ImportedModel {
            materials: vec![mat],
            meshes: vec![ImportedMesh {
                name: "tri".into(),
                positions: vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
                normals: None,
                triangles: vec![[0, 1, 2]],
                texcoords: None,
                material: Some("red".into()),
            }],
            textures: Vec::new(),
            warnings: vec![],
        }
    }

    #[test]
    fn round_trip() {
        let b = model_to_3ds(&tiny()).unwrap();
        let m = parse_3ds(Path::new("t.3ds"), &b).unwrap();
        assert_eq!(m.meshes.len(), 1);
        assert_eq!(m.meshes[0].triangles, vec![[0, 1, 2]]);
        assert_eq!(m.meshes[0].positions[1], Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(m.materials[0].diffuse, Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(m.meshes[0].material.as_deref(), Some("red"));
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let b = model_to_3ds(&tiny()).unwrap();
        for n in 0..b.len() {
            let r = parse_3ds(Path::new("t.3ds"), &b[..n]);
            assert!(r.is_err(), "truncated to {n} bytes parsed");
        }
    }

    #[test]
    fn overrunning_chunk_names_its_offset() {
        let mut b = model_to_3ds(&tiny()).unwrap();
        // The editor chunk starts after MAIN (6) and VERSION (10): make it longer than MAIN.
        b[18..22].copy_from_slice(&10_000u32.to_le_bytes());
        let e = parse_3ds(Path::new("t.3ds"), &b).unwrap_err().to_string();
        assert!(e.contains("byte 18") && e.contains("overruns"), "{e}");
    }

    #[test]
    fn face_index_out_of_range() {
        let mut m = tiny();
        m.meshes[0].triangles[0] = [0, 1, 9];
        let b = model_to_3ds(&m).unwrap();
        let e = parse_3ds(Path::new("t.3ds"), &b).unwrap_err().to_string();
        assert!(e.contains("vertex 9"), "{e}");
    }
}
