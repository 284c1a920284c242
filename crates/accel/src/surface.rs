//! What shading reads of a mesh's triangles besides the face normal, by source triangle id: its
//! corners' vertices (normal, and texture coordinates where the mesh has them) in a table of
//! distinct vertices. The values are the blob's, bit for bit, so shading from this table or from
//! the blob gives the same pixels. The face normal `(b - a) × (c - a)` comes from the hit's BVH
//! block, whose edges are `b - a` and `c - a` ([`crate::bvh::mesh::MeshBvh::face_normal`]).
//!
//! The blob holds every triangle once per grid voxel it touches, with its three positions and
//! three normals (114 bytes per distinct triangle on the island): rays that hit a scene's
//! triangles here and there touch nearly every page of it. This table holds what shading needs
//! in 12 bytes per triangle (6 where the mesh has fewer than 65,535 distinct vertices: [`Corners`])
//! and 12 (20 with texture coordinates) per distinct vertex. A stored
//! BVH (`.bvh`, version 3) carries it, so a BVH render reads neither the blob's positions nor
//! its normals.

use crate::bvh::store::Store;
use coray_formats::blob::MeshBlob;
use coray_geom::Vec3;
use std::collections::HashMap;

/// A mesh's shading table (see the module's documentation).
#[derive(Clone, Debug)]
pub struct Surface {
    /// Per source triangle id (the blob's source triangle count of them): its first stored
    /// copy's corners' entries in `normals` (and `texcoords`), or [`ABSENT`] three times.
    pub corners: Corners,
    /// The distinct vertices' normals.
    pub normals: Store<[f32; 3]>,
    /// The distinct vertices' texture coordinates, where the mesh has them.
    pub texcoords: Option<Store<[f32; 2]>>,
}

/// The corners of an id the blob holds no copy of (no ray hits it; lookups find nothing).
pub const ABSENT: u32 = u32::MAX;

/// A table's corner indices: two bytes each where the table has fewer than 65,535 vertices
/// (`u16::MAX` standing for [`ABSENT`]), else four. Half the bytes for most meshes of a large
/// scene: the island's are all below it (meshes are cut into `.3ds` parts, which index their
/// vertices with 16 bits).
#[derive(Clone, Debug)]
pub enum Corners {
    Narrow(Store<[u16; 3]>),
    Wide(Store<[u32; 3]>),
}

impl Corners {
    /// Whether a table of `vertices` vertices indexes them with two bytes.
    pub fn narrow_for(vertices: usize) -> bool {
        vertices < u16::MAX as usize
    }

    /// `c` in the width [`Corners::narrow_for`] picks for `vertices` vertices (every index in
    /// `c` below `vertices`, or [`ABSENT`]).
    pub fn of(c: Vec<[u32; 3]>, vertices: usize) -> Corners {
        if Corners::narrow_for(vertices) {
            let narrow = |i: u32| match i {
                ABSENT => u16::MAX,
                i => u16::try_from(i)
                    .ok()
                    .filter(|&i| (i as usize) < vertices)
                    .expect("a corner names a vertex"),
            };
            Corners::Narrow(c.iter().map(|c| c.map(narrow)).collect::<Vec<_>>().into())
        } else {
            Corners::Wide(c.into())
        }
    }

    /// Source triangle ids in the table.
    pub fn len(&self) -> usize {
        match self {
            Corners::Narrow(c) => c.len(),
            Corners::Wide(c) => c.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The corners of source triangle `id`, if the table has the id.
    #[inline]
    pub fn get(&self, id: usize) -> Option<[u32; 3]> {
        match self {
            Corners::Narrow(c) => c.get(id).map(|c| c.map(|i| if i == u16::MAX { ABSENT } else { i as u32 })),
            Corners::Wide(c) => c.get(id).copied(),
        }
    }

    /// Every id's corners, in id order.
    pub fn iter(&self) -> impl Iterator<Item = [u32; 3]> + '_ {
        (0..self.len()).map(|id| self.get(id).expect("an id below the length"))
    }

    pub fn is_narrow(&self) -> bool {
        matches!(self, Corners::Narrow(_))
    }

    /// Bytes of the indices.
    pub fn bytes(&self) -> usize {
        match self {
            Corners::Narrow(c) => size_of_val(&c[..]),
            Corners::Wide(c) => size_of_val(&c[..]),
        }
    }

    pub fn is_mapped(&self) -> bool {
        match self {
            Corners::Narrow(c) => c.is_mapped(),
            Corners::Wide(c) => c.is_mapped(),
        }
    }
}

/// The unnormalised face normal of a triangle: the one formula every caller shades with.
#[inline]
pub fn face_normal(a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    (b - a).cross(c - a)
}

/// The corner values interpolated at barycentrics `(u, v)`, as shading interpolates them.
#[inline]
pub fn interpolate_normal(n: [[f32; 3]; 3], u: f32, v: f32) -> Vec3 {
    Vec3::from_slice(&n[0]) * (1.0 - u - v) + Vec3::from_slice(&n[1]) * u + Vec3::from_slice(&n[2]) * v
}

/// Texture coordinates interpolated at barycentrics `(u, v)`.
#[inline]
pub fn interpolate_texcoord(t: [[f32; 2]; 3], u: f32, v: f32) -> [f32; 2] {
    let w = 1.0 - u - v;
    [0, 1].map(|k| t[0][k] * w + t[1][k] * u + t[2][k] * v)
}

impl Surface {
    /// The table of `blob`'s triangles: each source id's first stored copy, its corners'
    /// vertices shared where they are bit for bit the same.
    pub fn from_blob(blob: &MeshBlob) -> Surface {
        let stored = crate::bvh::mesh::distinct_stored(blob);
        let ids = blob.source_triangles() as usize;
        let (nrm, uv) = (blob.normals(), blob.texcoords());
        let mut corners = vec![[ABSENT; 3]; ids];
        let mut normals: Vec<[f32; 3]> = Vec::new();
        let mut texcoords: Vec<[f32; 2]> = Vec::new();
        let mut seen: HashMap<[u32; 5], u32> = HashMap::new();
        for &(id, k) in stored.iter().filter(|&&(id, _)| (id as usize) < ids) {
            let k = 3 * k as usize;
            for j in 0..3 {
                let n = nrm[k + j];
                let t = uv.map_or([0.0; 2], |t| t[k + j]);
                let key = [n[0], n[1], n[2], t[0], t[1]].map(f32::to_bits);
                corners[id as usize][j] = *seen.entry(key).or_insert_with(|| {
                    normals.push(n);
                    texcoords.push(t);
                    (normals.len() - 1) as u32
                });
            }
        }
        let corners = Corners::of(corners, normals.len());
        Surface { corners, normals: normals.into(), texcoords: uv.map(|_| texcoords.into()) }
    }

    /// Checks what traversal's hits will index: every corner a vertex of the table, texture
    /// coordinates for each vertex where there are any, the indices as wide as the vertex
    /// count makes them ([`Corners::narrow_for`]).
    pub fn check(&self) -> Result<(), String> {
        if self.corners.is_narrow() != Corners::narrow_for(self.normals.len()) {
            return Err(format!(
                "{}-byte corner indices for {} vertices",
                if self.corners.is_narrow() { 2 } else { 4 },
                self.normals.len()
            ));
        }
        if let Some(t) = &self.texcoords {
            if t.len() != self.normals.len() {
                return Err(format!(
                    "{} vertex normals but {} texture coordinates",
                    self.normals.len(),
                    t.len()
                ));
            }
        }
        let v = self.normals.len() as u32;
        let bad = |c: &[u32; 3]| *c != [ABSENT; 3] && c.iter().any(|&i| i >= v);
        match self.corners.iter().enumerate().find(|(_, c)| bad(c)) {
            Some((id, c)) => Err(format!("triangle {id}'s corners {c:?}: the table has {v} vertices")),
            None => Ok(()),
        }
    }

    /// Checks the table's values against `blob`: each id the blob holds, its corners' values
    /// are the blob's first copy's, bit for bit; every other id is [`ABSENT`]. (Run after
    /// [`Surface::check`].) So a stored table, whatever its checksums, shades as the blob does.
    pub fn check_against(&self, blob: &MeshBlob) -> Result<(), String> {
        if self.corners.len() != blob.source_triangles() as usize
            || self.texcoords.is_some() != blob.has_texcoords()
        {
            return Err(format!(
                "{} triangles, texture coordinates {}; the blob has {} source triangles, texture coordinates {}",
                self.corners.len(),
                self.texcoords.is_some(),
                blob.source_triangles(),
                blob.has_texcoords()
            ));
        }
        let (nrm, uv) = (blob.normals(), blob.texcoords());
        let bits3 = |v: [f32; 3]| v.map(f32::to_bits);
        let mut held = vec![false; self.corners.len()];
        for (id, k) in crate::bvh::mesh::distinct_stored(blob) {
            let (id, k) = (id as usize, 3 * k as usize);
            held[id] = true;
            let corners = self.corners.get(id).ok_or_else(|| format!("triangle {id} is not in the table"))?;
            for (j, &c) in corners.iter().enumerate() {
                let c = c as usize;
                // An index beyond the table (ABSENT, say) is no vertex, whatever else holds.
                let same_uv = match (&self.texcoords, uv) {
                    (Some(t), Some(b)) => {
                        t.get(c).is_some_and(|t| t.map(f32::to_bits) == b[k + j].map(f32::to_bits))
                    }
                    _ => true,
                };
                let same_n = self.normals.get(c).is_some_and(|&n| bits3(n) == bits3(nrm[k + j]));
                if !same_n || !same_uv {
                    return Err(format!("triangle {id}'s corner {j} is not the blob's"));
                }
            }
        }
        match held.iter().zip(self.corners.iter()).position(|(&h, c)| !h && c != [ABSENT; 3]) {
            Some(id) => Err(format!("triangle {id} is not in the blob but has corners")),
            None => Ok(()),
        }
    }

    /// The interpolated vertex normal of source triangle `prim` at `(u, v)`.
    #[inline]
    pub fn normal(&self, prim: u32, u: f32, v: f32) -> Option<Vec3> {
        let c = self.corners.get(prim as usize)?;
        let n = c.map(|i| self.normals.get(i as usize).copied());
        Some(interpolate_normal([n[0]?, n[1]?, n[2]?], u, v))
    }

    /// The interpolated texture coordinates of source triangle `prim` at `(u, v)`.
    #[inline]
    pub fn texcoord(&self, prim: u32, u: f32, v: f32) -> Option<[f32; 2]> {
        let t = self.texcoords.as_ref()?;
        let c = self.corners.get(prim as usize)?;
        let n = c.map(|i| t.get(i as usize).copied());
        Some(interpolate_texcoord([n[0]?, n[1]?, n[2]?], u, v))
    }

    /// Bytes the table holds (or maps).
    pub fn bytes(&self) -> usize {
        self.corners.bytes()
            + size_of_val(&self.normals[..])
            + self.texcoords.as_ref().map_or(0, |t| size_of_val(&t[..]))
    }

    /// Whether the table is read from a mapped file.
    pub fn is_mapped(&self) -> bool {
        self.corners.is_mapped()
    }
}
