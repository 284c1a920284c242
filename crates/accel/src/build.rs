//! Building a mesh grid (the work of `meshconv`): the thesis's subdivision formula, exact
//! triangle-voxel insertion, and the blob laid out in voxel order.

use crate::grid::GridGeom;
use coray_formats::blob::BlobData;
use coray_formats::object::{GridCell, GridDef, MAX_MESH_GRID_SIDE, MAX_MESH_GRID_VOXELS};
use coray_geom::{triangle_box_overlap, Aabb, Vec3};
use rayon::prelude::*;

/// The thesis's subdivision guess (appendix C.4):
/// `ceil((n / target)^(1/3) * 3 / (x + y + z) * (x, y, z))` for a box of extent `(x, y, z)`,
/// each at least 1. If the product exceeds the voxel limit the grid is scaled down uniformly.
pub fn suggest_dims(n_triangles: usize, target: f64, extent: Vec3) -> [u32; 3] {
    let e = [extent.x as f64, extent.y as f64, extent.z as f64];
    let sum = e[0] + e[1] + e[2];
    if n_triangles == 0 || !(sum > 0.0) || !sum.is_finite() || !(target > 0.0) {
        return [1, 1, 1];
    }
    let mut k = (n_triangles as f64 / target).cbrt() * 3.0 / sum;
    loop {
        let d = e.map(|x| ((k * x).ceil() as u64).clamp(1, MAX_MESH_GRID_SIDE as u64) as u32);
        let total = d[0] as u64 * d[1] as u64 * d[2] as u64;
        if total <= MAX_MESH_GRID_VOXELS {
            return d;
        }
        k *= 0.9;
    }
}

/// What became of a mesh's triangles.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GridStats {
    pub dims: [u32; 3],
    pub voxels: usize,
    pub empty_voxels: usize,
    /// Over non-empty voxels.
    pub min_per_voxel: usize,
    pub max_per_voxel: usize,
    /// Triangle references (a triangle is counted once per voxel it overlaps).
    pub references: usize,
    /// Distinct triangles stored.
    pub triangles: usize,
    pub skipped_degenerate: usize,
    pub skipped_non_finite: usize,
}

impl GridStats {
    /// Average references per voxel, over all voxels (the thesis's "average").
    pub fn avg_per_voxel(&self) -> f64 {
        self.references as f64 / self.voxels.max(1) as f64
    }

    /// Average references per non-empty voxel.
    pub fn avg_per_nonempty(&self) -> f64 {
        self.references as f64 / (self.voxels - self.empty_voxels).max(1) as f64
    }

    /// The statistics as the thesis's object file prints them.
    pub fn comment(&self) -> String {
        format!(
            "Stats:\n      * voxels: {} ({} empty)\n      * triangles: {} min, {} max, {:.1} average ({:.1} per non-empty voxel)\n      * {} triangles total ({} distinct, {} degenerate and {} non-finite skipped)\n    ",
            self.voxels,
            self.empty_voxels,
            self.min_per_voxel,
            self.max_per_voxel,
            self.avg_per_voxel(),
            self.avg_per_nonempty(),
            self.references,
            self.triangles,
            self.skipped_degenerate,
            self.skipped_non_finite
        )
    }
}

/// A mesh ready to be written: its grid and its blob.
#[derive(Clone, Debug)]
pub struct BuiltMesh {
    pub bounds: Aabb,
    pub sphere: (Vec3, f32),
    pub grid: GridDef,
    pub blob: BlobData,
    pub stats: GridStats,
}

/// The valid triangles of a mesh (finite, non-zero area) with their normals, and the counts of
/// the skipped ones.
pub struct CleanMesh {
    pub corners: Vec<[Vec3; 3]>,
    pub normals: Vec<[Vec3; 3]>,
    /// Per triangle its corners' texture coordinates; empty for a mesh without them.
    pub texcoords: Vec<[[f32; 2]; 3]>,
    /// Per kept triangle, its index in the input's triangle list.
    pub source: Vec<u32>,
    pub skipped_degenerate: usize,
    pub skipped_non_finite: usize,
}

/// Drops zero-area and non-finite triangles; fills in per-vertex normals (given, else smooth),
/// replacing unusable ones by the face normal; keeps texture coordinates where given (one per
/// position; a non-finite one becomes 0).
pub fn clean_mesh(
    positions: &[Vec3],
    normals: Option<&[Vec3]>,
    texcoords: Option<&[[f32; 2]]>,
    triangles: &[[u32; 3]],
) -> CleanMesh {
    let texcoords = texcoords.filter(|t| t.len() == positions.len());
    let smooth;
    let normals = match normals {
        Some(n) if n.len() == positions.len() => n,
        _ => {
            smooth = coray_formats::import::smooth_normals(positions, triangles);
            &smooth
        }
    };
    let mut out = CleanMesh {
        corners: Vec::new(),
        normals: Vec::new(),
        texcoords: Vec::new(),
        source: Vec::new(),
        skipped_degenerate: 0,
        skipped_non_finite: 0,
    };
    for (ti, t) in triangles.iter().enumerate() {
        let p = [positions[t[0] as usize], positions[t[1] as usize], positions[t[2] as usize]];
        if !p.iter().all(|v| v.is_finite()) {
            out.skipped_non_finite += 1;
            continue;
        }
        let fnrm = (p[1] - p[0]).cross(p[2] - p[0]);
        if !(fnrm.length() > 0.0) || !fnrm.is_finite() {
            out.skipped_degenerate += 1;
            continue;
        }
        let face = fnrm.normalized();
        let n = [0, 1, 2].map(|k| {
            let v = normals[t[k] as usize];
            if v.is_finite() && v.length() > 0.0 {
                v.normalized()
            } else {
                face
            }
        });
        out.corners.push(p);
        out.normals.push(n);
        out.source.push(ti as u32);
        if let Some(uv) = texcoords {
            out.texcoords
                .push([0, 1, 2].map(|k| uv[t[k] as usize].map(|c| if c.is_finite() { c } else { 0.0 })));
        }
    }
    out
}

/// Builds the grid of a cleaned mesh. `dims` overrides the subdivision formula.
pub fn build_mesh_grid(mesh: &CleanMesh, target: f64, dims: Option<[u32; 3]>) -> BuiltMesh {
    let mut bounds = Aabb::from_points(mesh.corners.iter().flatten().copied());
    if bounds.is_empty() {
        bounds = Aabb::new(Vec3::ZERO, Vec3::ZERO);
    }
    // A flat mesh still needs a grid with volume: pad zero-extent axes.
    let e = bounds.extent();
    let pad = (e.max_elem() * 1e-3).max(bounds.min.abs().max(bounds.max.abs()).max_elem() * 1e-6).max(1e-6);
    for a in 0..3 {
        if e[a] <= pad * 1e-3 {
            let (mut mn, mut mx) = (bounds.min, bounds.max);
            match a {
                0 => (mn.x, mx.x) = (mn.x - pad, mx.x + pad),
                1 => (mn.y, mx.y) = (mn.y - pad, mx.y + pad),
                _ => (mn.z, mx.z) = (mn.z - pad, mx.z + pad),
            }
            bounds = Aabb::new(mn, mx);
        }
    }
    let dims = dims.unwrap_or_else(|| suggest_dims(mesh.corners.len(), target, bounds.extent()));
    let geom = GridGeom::new(bounds, dims);
    // Insertion boxes are grown by a hair so that hit points rounded onto a voxel face still
    // find their triangle in both voxels.
    let eps = bounds.extent().max_elem() * 1e-5;
    let mut pairs: Vec<u64> = mesh
        .corners
        .par_iter()
        .enumerate()
        .flat_map_iter(|(ti, c)| {
            let tb = Aabb::from_points(c.iter().copied()).expanded(eps);
            let mut out = Vec::new();
            if let Some((lo, hi)) = geom.voxel_range(&tb) {
                for k in lo[2]..=hi[2] {
                    for j in lo[1]..=hi[1] {
                        for i in lo[0]..=hi[0] {
                            let vb = geom.voxel_bounds([i, j, k]).expanded(eps);
                            if triangle_box_overlap(&vb, c[0], c[1], c[2]) {
                                out.push(((geom.index([i, j, k]) as u64) << 32) | ti as u64);
                            }
                        }
                    }
                }
            }
            out.into_iter()
        })
        .collect();
    pairs.par_sort_unstable();
    let nvox = geom.voxel_count();
    let mut cells = vec![GridCell::default(); nvox];
    let mut blob = BlobData {
        positions: Vec::with_capacity(pairs.len() * 3),
        normals: Vec::with_capacity(pairs.len() * 3),
        texcoords: Vec::with_capacity(if mesh.texcoords.is_empty() { 0 } else { pairs.len() * 3 }),
        prim_ids: Vec::with_capacity(pairs.len()),
        source_triangles: mesh.corners.len() as u32,
    };
    let mut p = 0usize;
    for (vi, cell) in cells.iter_mut().enumerate() {
        let first = blob.positions.len() as u32;
        while p < pairs.len() && (pairs[p] >> 32) as usize == vi {
            let ti = (pairs[p] & 0xffff_ffff) as usize;
            for k in 0..3 {
                blob.positions.push(mesh.corners[ti][k].to_array());
                blob.normals.push(mesh.normals[ti][k].to_array());
                if let Some(t) = mesh.texcoords.get(ti) {
                    blob.texcoords.push(t[k]);
                }
            }
            blob.prim_ids.push(ti as u32);
            p += 1;
        }
        *cell = GridCell { first, count: blob.positions.len() as u32 - first };
    }
    let counts: Vec<usize> = cells.iter().map(|c| c.count as usize / 3).collect();
    let nonempty: Vec<usize> = counts.iter().copied().filter(|&c| c > 0).collect();
    let stats = GridStats {
        dims,
        voxels: nvox,
        empty_voxels: nvox - nonempty.len(),
        min_per_voxel: nonempty.iter().copied().min().unwrap_or(0),
        max_per_voxel: nonempty.iter().copied().max().unwrap_or(0),
        references: pairs.len(),
        triangles: mesh.corners.len(),
        skipped_degenerate: mesh.skipped_degenerate,
        skipped_non_finite: mesh.skipped_non_finite,
    };
    // Bounding sphere: centre of the box, radius to the farthest vertex.
    let c = bounds.center();
    let r = mesh.corners.iter().flatten().map(|v| (*v - c).length()).fold(0.0f32, f32::max);
    BuiltMesh { bounds, sphere: (c, r), grid: GridDef { dims, cells }, blob, stats }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formula_matches_the_thesis() {
        // The thesis sample's box is 146.13 x 164.5 x 145.81. (n / 10)^(1/3) * 3 / 456.44 times
        // the sides: for n = 54677, 16.9, 19.0, 16.9.
        let e = Vec3::new(146.13, 164.5, 145.81);
        assert_eq!(suggest_dims(54677, 10.0, e), [17, 20, 17]);
        // The sample's 16 x 18 x 16 grid comes out for its distinct triangles (the 54677 it
        // prints counts a triangle once per voxel): any n from about 38900 to 46100.
        assert_eq!(suggest_dims(42000, 10.0, e), [16, 18, 16]);
        assert_eq!(suggest_dims(0, 10.0, Vec3::ONE), [1, 1, 1]);
        assert_eq!(suggest_dims(1000, 10.0, Vec3::new(1.0, 0.0, 0.0))[1], 1);
    }

    #[test]
    fn degenerate_and_nan_triangles_are_skipped_and_counted() {
        let p = vec![
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(f32::NAN, 0.0, 0.0),
        ];
        let t = vec![[0, 1, 2], [0, 1, 3], [0, 1, 4], [2, 2, 2]];
        let m = clean_mesh(&p, None, None, &t);
        assert_eq!((m.corners.len(), m.skipped_degenerate, m.skipped_non_finite), (1, 2, 1));
        let b = build_mesh_grid(&m, 10.0, None);
        assert_eq!(b.stats.references, 1);
        assert_eq!(b.grid.cells.len(), 1);
        // Flat mesh: the z axis was padded.
        assert!(b.bounds.extent().z > 0.0);
    }

    #[test]
    fn empty_mesh_builds_an_empty_grid() {
        let m = clean_mesh(&[], None, None, &[]);
        let b = build_mesh_grid(&m, 10.0, None);
        assert_eq!(b.grid.dims, [1, 1, 1]);
        assert_eq!(b.stats.references, 0);
        assert!(b.blob.positions.is_empty());
    }
}
