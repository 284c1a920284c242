//! The mesh blob: one mesh's triangles in voxel order, read through a memory map.
//!
//! Versions 1 and 2, all little-endian (see `docs/formats.md`); version 2 adds texture
//! coordinates, and is written only for a mesh that has them (a mesh without them is written as
//! version 1, byte for byte as before):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `CORAYBLB` |
//! | 8 | 4 | version, `1` or `2` |
//! | 12 | 4 | flags: bit 0 normals present (always set), bit 1 texture coordinates present (version 2 only); other bits reserved, zero |
//! | 16 | 4 | vertex count `V` (three per stored triangle) |
//! | 20 | 4 | stored triangle count `T = V / 3` |
//! | 24 | 4 | source triangle count `S` (distinct triangles; every id is below it) |
//! | 28 | 4 | CRC-32 (IEEE) of the payload, bytes 64 to the end |
//! | 32 | 4 | CRC-32 of header bytes 0..32 |
//! | 36 | 28 | reserved, zero |
//! | 64 | 12 V | positions, `f32` x y z per vertex |
//! | 64 + 12 V | 12 V | normals, `f32` x y z per vertex |
//! | 64 + 24 V | 8 V | texture coordinates, `f32` u v per vertex (only with bit 1) |
//! | 64 + 24 V (+ 8 V) | 4 T | source triangle id per stored triangle, `u32` |
//!
//! A triangle that overlaps several voxels is stored once per voxel; the id says which source
//! triangle it is, so a tracer can test each triangle once per ray (mailboxing).

use crate::binary::{self, Header};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub const BLOB_MAGIC: &[u8; 8] = b"CORAYBLB";
/// The newest version: 2, with texture coordinates.
pub const BLOB_VERSION: u32 = 2;
pub const BLOB_HEADER_BYTES: usize = 64;
const FLAG_NORMALS: u32 = 1;
const FLAG_TEXCOORDS: u32 = 2;

/// Triangles in the form the blob stores them, for writing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BlobData {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates per vertex, or empty for a mesh without them.
    pub texcoords: Vec<[f32; 2]>,
    pub prim_ids: Vec<u32>,
    pub source_triangles: u32,
}

enum Storage {
    Mapped(memmap2::Mmap),
    Owned(Vec<u32>),
}

impl Storage {
    fn words(&self) -> &[u32] {
        match self {
            Storage::Mapped(m) => bytemuck::cast_slice(&m[..m.len() & !3]),
            Storage::Owned(w) => w,
        }
    }
}

/// A blob's vertex positions, sharing its memory ([`MeshBlob::shared_positions`]).
#[derive(Clone)]
pub struct SharedPositions {
    storage: Arc<Storage>,
    start: usize,
    len: usize,
}

impl AsRef<[f32]> for SharedPositions {
    fn as_ref(&self) -> &[f32] {
        bytemuck::cast_slice(&self.storage.words()[self.start..self.start + self.len])
    }
}

/// A loaded (memory-mapped) blob.
pub struct MeshBlob {
    storage: Arc<Storage>,
    vertex_count: usize,
    texcoords: bool,
    source_triangles: u32,
    payload_crc: u32,
    path: PathBuf,
}

impl std::fmt::Debug for MeshBlob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshBlob").field("path", &self.path).field("vertices", &self.vertex_count).finish()
    }
}

fn le32(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
}

/// The blob's size in bytes for `v` vertices, with or without texture coordinates.
pub fn blob_size(v: u64, texcoords: bool) -> u64 {
    BLOB_HEADER_BYTES as u64 + (24 + 8 * texcoords as u64) * v + 4 * (v / 3)
}

impl MeshBlob {
    /// Opens and checks a blob. `expected_vertices` is the count its object file states.
    pub fn open(path: &Path, expected_vertices: Option<u32>) -> Result<MeshBlob> {
        if cfg!(target_endian = "big") {
            return Err(Error::in_file(
                path,
                "mesh blobs are little-endian; this build runs on a big-endian machine",
            ));
        }
        let map = binary::map(
            path,
            &Header {
                bytes: BLOB_HEADER_BYTES,
                magic: BLOB_MAGIC,
                versions: 1..=BLOB_VERSION,
                what: "mesh blob",
                short: "blob",
            },
        )?;
        let b: &[u8] = &map;
        let len = b.len() as u64;
        let hcrc = le32(b, 32);
        if crc32fast::hash(&b[0..32]) != hcrc {
            return Err(Error::at_byte(
                path,
                32,
                "blob header checksum does not match: the header is damaged",
            ));
        }
        let flags = le32(b, 12);
        let version = le32(b, 8);
        let allowed: &[u32] =
            if version == 1 { &[FLAG_NORMALS] } else { &[FLAG_NORMALS, FLAG_NORMALS | FLAG_TEXCOORDS] };
        if !allowed.contains(&flags) {
            return Err(Error::at_byte(
                path,
                12,
                if version == 1 {
                    format!("blob flags {flags:#x}: expected 0x1 (normals present) in version 1")
                } else {
                    format!("blob flags {flags:#x}: expected 0x1 (normals) or 0x3 (normals and texture coordinates)")
                },
            ));
        }
        let texcoords = flags & FLAG_TEXCOORDS != 0;
        let v = le32(b, 16) as u64;
        let t = le32(b, 20) as u64;
        let s = le32(b, 24);
        if !v.is_multiple_of(3) || t != v / 3 {
            return Err(Error::at_byte(
                path,
                16,
                format!("blob counts disagree: {v} vertices but {t} triangles"),
            ));
        }
        if let Some(ev) = expected_vertices {
            if ev as u64 != v {
                return Err(Error::at_byte(
                    path,
                    16,
                    format!("blob holds {v} vertices but its object file says {ev}"),
                ));
            }
        }
        let want = blob_size(v, texcoords);
        if len != want {
            return Err(Error::at_byte(
                path,
                len.min(want),
                format!("blob is {len} bytes but {v} vertices need exactly {want}: the file is truncated or foreign"),
            ));
        }
        let crc = crc32fast::hash(&b[BLOB_HEADER_BYTES..]);
        if crc != le32(b, 28) {
            return Err(Error::at_byte(
                path,
                28,
                "blob payload checksum does not match: the data is damaged",
            ));
        }
        let ids_off = BLOB_HEADER_BYTES + (24 + 8 * texcoords as usize) * v as usize;
        for (i, id) in b[ids_off..].chunks_exact(4).enumerate() {
            let id = u32::from_le_bytes([id[0], id[1], id[2], id[3]]);
            if id >= s {
                return Err(Error::at_byte(
                    path,
                    (ids_off + 4 * i) as u64,
                    format!("triangle id {id} is not below the source triangle count {s}"),
                ));
            }
        }
        let storage = if (b.as_ptr() as usize).is_multiple_of(4) {
            Storage::Mapped(map)
        } else {
            let words = b.chunks_exact(4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
            Storage::Owned(words)
        };
        let blob = MeshBlob {
            storage: Arc::new(storage),
            vertex_count: v as usize,
            texcoords,
            source_triangles: s,
            payload_crc: crc,
            path: path.to_path_buf(),
        };
        // The checks above read every page; only what traversal and shading touch from now on
        // needs to stay resident.
        blob.release_pages();
        Ok(blob)
    }

    /// A blob held in memory rather than mapped from a file (a scene built from arrays, as the
    /// Python package builds them): the bytes [`blob_to_bytes`] would write, checked as
    /// [`MeshBlob::open`] checks a file. `label` stands for the path in messages.
    pub fn from_data(d: &BlobData, label: &Path) -> Result<MeshBlob> {
        if d.positions.len() > u32::MAX as usize / 3 * 3 {
            return Err(Error::in_file(
                label,
                "mesh is too large for one blob (more than 4294967295 vertices)",
            ));
        }
        if let Some((k, id)) = d.prim_ids.iter().enumerate().find(|(_, &id)| id >= d.source_triangles) {
            return Err(Error::in_file(
                label,
                format!(
                    "stored triangle {k}: id {id} is not below the source triangle count {}",
                    d.source_triangles
                ),
            ));
        }
        let bytes = blob_to_bytes(d);
        let words: Vec<u32> =
            bytes.chunks_exact(4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
        Ok(MeshBlob {
            storage: Arc::new(Storage::Owned(words)),
            vertex_count: d.positions.len(),
            texcoords: !d.texcoords.is_empty(),
            source_triangles: d.source_triangles,
            payload_crc: le32(&bytes, 28),
            path: label.to_path_buf(),
        })
    }

    /// Drops the mapped pages from this process's resident set (they stay in the OS page cache
    /// and are read back on the next access). A scene calls this after it has copied what it
    /// needs out of the blob (a BVH build), so that memory holds only what is still in use.
    pub fn release_pages(&self) {
        #[cfg(unix)]
        if let Storage::Mapped(m) = &*self.storage {
            // SAFETY: the map is a read-only shared mapping of a file nobody writes in place (see
            // `open`); MADV_DONTNEED on it discards no data: the next access reads the same
            // bytes back from the file.
            let _ = unsafe { m.unchecked_advise(memmap2::UncheckedAdvice::DontNeed) };
        }
    }

    fn words(&self) -> &[u32] {
        self.storage.words()
    }

    /// The vertex positions ([`MeshBlob::positions`], 9 floats per stored triangle) as a
    /// handle that shares the blob's memory (no copy) and keeps it alive, for a co-processor
    /// that holds a scene's triangles.
    pub fn shared_positions(&self) -> SharedPositions {
        SharedPositions {
            storage: self.storage.clone(),
            start: BLOB_HEADER_BYTES / 4,
            len: 3 * self.vertex_count,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the blob is mapped from its file (paged in and out by the OS) rather than held
    /// in memory (built from arrays, or copied from a misaligned map).
    pub fn is_mapped(&self) -> bool {
        matches!(*self.storage, Storage::Mapped(_))
    }

    /// Whether the blob holds texture coordinates.
    pub fn has_texcoords(&self) -> bool {
        self.texcoords
    }

    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    pub fn triangle_count(&self) -> usize {
        self.vertex_count / 3
    }

    pub fn source_triangles(&self) -> u32 {
        self.source_triangles
    }

    /// The CRC-32 of the payload (header bytes 28..32): what a stored BVH records to tell
    /// whether it was built from this blob.
    pub fn payload_crc(&self) -> u32 {
        self.payload_crc
    }

    /// Positions, three per stored triangle.
    pub fn positions(&self) -> &[[f32; 3]] {
        let w = &self.words()[BLOB_HEADER_BYTES / 4..];
        bytemuck::cast_slice(&w[..3 * self.vertex_count])
    }

    pub fn normals(&self) -> &[[f32; 3]] {
        let w = &self.words()[BLOB_HEADER_BYTES / 4 + 3 * self.vertex_count..];
        bytemuck::cast_slice(&w[..3 * self.vertex_count])
    }

    /// Texture coordinates, three per stored triangle, where the mesh has them.
    pub fn texcoords(&self) -> Option<&[[f32; 2]]> {
        if !self.texcoords {
            return None;
        }
        let w = &self.words()[BLOB_HEADER_BYTES / 4 + 6 * self.vertex_count..];
        Some(bytemuck::cast_slice(&w[..2 * self.vertex_count]))
    }

    /// Source triangle id of each stored triangle.
    pub fn prim_ids(&self) -> &[u32] {
        let w =
            &self.words()[BLOB_HEADER_BYTES / 4 + (6 + 2 * self.texcoords as usize) * self.vertex_count..];
        &w[..self.vertex_count / 3]
    }
}

/// Serialises blob data (positions, normals, texture coordinates where there are any, and ids
/// must agree in length): version 1 without texture coordinates, 2 with them.
pub fn blob_to_bytes(d: &BlobData) -> Vec<u8> {
    assert_eq!(d.positions.len(), d.normals.len(), "positions and normals differ in length");
    assert_eq!(d.positions.len(), 3 * d.prim_ids.len(), "need three vertices per triangle id");
    let uv = !d.texcoords.is_empty();
    assert!(
        !uv || d.texcoords.len() == d.positions.len(),
        "positions and texture coordinates differ in length"
    );
    let v = d.positions.len() as u32;
    let mut out = Vec::with_capacity(blob_size(v as u64, uv) as usize);
    out.extend_from_slice(BLOB_MAGIC);
    let (version, flags) = if uv { (2, FLAG_NORMALS | FLAG_TEXCOORDS) } else { (1, FLAG_NORMALS) };
    for w in [version, flags, v, v / 3, d.source_triangles, 0] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    out.resize(BLOB_HEADER_BYTES, 0);
    for p in d.positions.iter().chain(d.normals.iter()) {
        for c in p {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in &d.texcoords {
        for c in t {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for id in &d.prim_ids {
        out.extend_from_slice(&id.to_le_bytes());
    }
    let pcrc = crc32fast::hash(&out[BLOB_HEADER_BYTES..]);
    out[28..32].copy_from_slice(&pcrc.to_le_bytes());
    let hcrc = crc32fast::hash(&out[0..32]);
    out[32..36].copy_from_slice(&hcrc.to_le_bytes());
    out
}

/// Writes a blob atomically.
pub fn write_blob(path: &Path, d: &BlobData) -> Result<()> {
    if d.positions.len() > u32::MAX as usize / 3 * 3 {
        return Err(Error::in_file(path, "mesh is too large for one blob (more than 4294967295 vertices)"));
    }
    crate::atomic::write_bytes_atomic(path, &blob_to_bytes(d))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> BlobData {
        BlobData {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            normals: vec![[0.0, 0.0, 1.0]; 3],
            texcoords: Vec::new(),
            prim_ids: vec![0],
            source_triangles: 1,
        }
    }

    #[test]
    fn texture_coordinates_make_version_2_and_nothing_else_changes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.blob");
        let plain = blob_to_bytes(&sample());
        assert_eq!(le32(&plain, 8), 1, "a mesh without texture coordinates stays version 1");
        let mut d = sample();
        d.texcoords = vec![[0.0, 0.0], [1.0, 0.0], [0.25, 0.75]];
        write_blob(&p, &d).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!((le32(&bytes, 8), le32(&bytes, 12)), (2, 3));
        assert_eq!(bytes.len() as u64, blob_size(3, true));
        let b = MeshBlob::open(&p, Some(3)).unwrap();
        assert_eq!(b.texcoords().unwrap()[2], [0.25, 0.75]);
        assert_eq!(b.prim_ids(), &[0]);
        assert_eq!(b.normals()[0], [0.0, 0.0, 1.0]);
        assert!(MeshBlob::open(
            &{
                let q = dir.path().join("plain.blob");
                std::fs::write(&q, &plain).unwrap();
                q
            },
            None
        )
        .unwrap()
        .texcoords()
        .is_none());
        // Version 1 with the texture-coordinate flag, and version 3, are refused where they say.
        let mut bad = plain.clone();
        bad[12] = 3;
        let hcrc = crc32fast::hash(&bad[0..32]);
        bad[32..36].copy_from_slice(&hcrc.to_le_bytes());
        std::fs::write(&p, &bad).unwrap();
        let e = MeshBlob::open(&p, None).unwrap_err().to_string();
        assert!(e.contains("byte 12") && e.contains("version 1"), "{e}");
        let mut bad = bytes.clone();
        bad[8] = 3;
        std::fs::write(&p, &bad).unwrap();
        let e = MeshBlob::open(&p, None).unwrap_err().to_string();
        assert!(e.contains("byte 8") && e.contains("versions 1 to 2"), "{e}");
    }

    #[test]
    fn round_trip_and_damage() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.blob");
        write_blob(&p, &sample()).unwrap();
        let b = MeshBlob::open(&p, Some(3)).unwrap();
        assert_eq!(b.positions()[1], [1.0, 0.0, 0.0]);
        assert_eq!(b.normals()[2], [0.0, 0.0, 1.0]);
        assert_eq!(b.prim_ids(), &[0]);
        // Wrong count in the object file.
        let e = MeshBlob::open(&p, Some(6)).unwrap_err().to_string();
        assert!(e.contains("object file says 6"), "{e}");
        // Truncated.
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 4]).unwrap();
        let e = MeshBlob::open(&p, None).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        // A flipped payload bit.
        let mut bad = bytes.clone();
        bad[70] ^= 1;
        std::fs::write(&p, &bad).unwrap();
        let e = MeshBlob::open(&p, None).unwrap_err().to_string();
        assert!(e.contains("payload checksum"), "{e}");
        // Foreign file.
        std::fs::write(&p, vec![7u8; 200]).unwrap();
        let e = MeshBlob::open(&p, None).unwrap_err().to_string();
        assert!(e.contains("byte 0") && e.contains("magic"), "{e}");
        std::fs::write(&p, b"short").unwrap();
        assert!(MeshBlob::open(&p, None).is_err());
    }
}
