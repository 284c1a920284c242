//! Treelets: a mesh's triangles cut into spatially compact groups of at most a given size (the
//! subtrees of its BVH), the batch unit of the deferred tracer when it batches by BVH instead of
//! by grid voxel. Each treelet's triangles form one contiguous slice of [`Treelets::tris`],
//! in source-id order (so that a co-processor's tie-break by index within a batch is the
//! tracers' tie-break by triangle id), and a binary BVH over the treelets' boxes answers "the
//! next treelet along this ray", so a ray waiting between waves keeps only the last treelet it
//! was sent to, not a traversal stack.
//!
//! Treelets are visited in ascending (entry distance, id) and skipped beyond the cull limit of
//! the ray's closest hit so far ([`super::wide::cull_limit`]); since every treelet's box holds
//! its triangles' boxes (see [`super::mesh::triangle_box`]), which hold every hit where it
//! counts ([`super::wide::own_t`], applied to a batch's answers as they come back), the closest
//! hit is the one the direct tracers find.

use super::build::{BuildParams, Bvh};
use super::mesh::{leaf_blocks, triangle_box, MeshBvh, Width, LANES};
use super::wide::{WideBvh, EMPTY, LEAF_BIT};
use coray_formats::blob::MeshBlob;
use coray_geom::{Aabb, Ray, Vec3};

/// A mesh cut into treelets.
#[derive(Clone, Debug, Default)]
pub struct Treelets {
    /// The stored triangle indices (into the blob) of every treelet, treelet after treelet,
    /// each treelet's in ascending source id.
    pub tris: Vec<u32>,
    /// Treelet `k`'s triangles are `tris[start[k]..start[k + 1]]`.
    pub start: Vec<u32>,
    /// Treelet boxes (each the union of its triangles' boxes).
    pub boxes: Vec<Aabb>,
    /// The tree over the boxes (one treelet per leaf).
    pub tree: Bvh,
    /// The size the treelets were cut to.
    pub max_tris: u32,
}

impl Treelets {
    /// Bytes held.
    pub fn bytes(&self) -> usize {
        use std::mem::size_of_val;
        size_of_val(&self.tris[..])
            + size_of_val(&self.start[..])
            + size_of_val(&self.boxes[..])
            + size_of_val(&self.tree.nodes[..])
            + size_of_val(&self.tree.order[..])
    }
}

impl Treelets {
    /// Cuts the mesh's BVH into treelets of at most `max_tris` triangles: the largest subtrees
    /// that fit (a leaf larger than that, at most 256 triangles, is a treelet of its own).
    pub fn build(bvh: &MeshBvh, blob: &MeshBlob, max_tris: u32) -> Treelets {
        let max_tris = max_tris.max(1);
        // The blocks name source triangles; a treelet lists their first stored copies.
        let first = super::mesh::first_copies(blob);
        let groups = match bvh.width {
            Width::W8 => cut(&bvh.wide8(), bvh, &first, max_tris),
            Width::W4 => cut(&bvh.nodes4, bvh, &first, max_tris),
        };
        let ids = blob.prim_ids();
        let pos = blob.positions();
        let mut t = Treelets { max_tris, ..Default::default() };
        t.start.push(0);
        for mut g in groups {
            g.sort_unstable_by_key(|&s| (ids[s as usize], s));
            let b = g.iter().fold(Aabb::EMPTY, |b, &s| {
                let p = &pos[3 * s as usize..3 * s as usize + 3];
                b.union(&triangle_box(&[
                    Vec3::from_slice(&p[0]),
                    Vec3::from_slice(&p[1]),
                    Vec3::from_slice(&p[2]),
                ]))
            });
            t.tris.extend_from_slice(&g);
            t.start.push(t.tris.len() as u32);
            t.boxes.push(b);
        }
        t.tree = Bvh::build(&t.boxes, BuildParams::INSTANCES);
        t
    }

    /// Number of treelets.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }

    /// Treelet `k`'s stored triangles.
    pub fn triangles(&self, k: u32) -> &[u32] {
        &self.tris[self.start[k as usize] as usize..self.start[k as usize + 1] as usize]
    }

    /// The treelet the ray (object space) enters next: the least `(entry distance, id)` above
    /// `after` (the last treelet it was sent to; `None` at first) among the treelets it enters
    /// within `[ray.tmin, limit]` ([`Bvh::next_along`]).
    pub fn next(&self, ray: &Ray, after: Option<(f32, u32)>, limit: f32) -> Option<(f32, u32)> {
        self.tree.next_along(ray, |k| self.boxes[k as usize], after, limit)
    }
}

/// The stored triangles of each treelet (`first`: each source triangle's first stored copy),
/// cut from a wide tree.
fn cut<const W: usize>(tree: &WideBvh<W>, bvh: &MeshBvh, first: &[u32], max_tris: u32) -> Vec<Vec<u32>> {
    let leaf_tris = |payload: u32, out: &mut Vec<u32>| {
        for i in leaf_blocks(payload) {
            let prim = bvh.leaves.prims(i);
            out.extend((0..LANES).filter(|&l| prim[l] != u32::MAX).map(|l| first[prim[l] as usize]));
        }
    };
    let mut groups = Vec::new();
    if tree.nodes.is_empty() {
        if tree.root_leaf != EMPTY {
            let mut g = Vec::new();
            leaf_tris(tree.root_leaf, &mut g);
            groups.push(g);
        }
        return groups;
    }
    // Triangles under each node: children come after their parents, so a backward pass.
    let leaf_count = |payload: u32| {
        leaf_blocks(payload)
            .map(|i| bvh.leaves.prims(i).iter().filter(|&&x| x != u32::MAX).count() as u64)
            .sum()
    };
    let mut count = vec![0u64; tree.nodes.len()];
    for i in (0..tree.nodes.len()).rev() {
        count[i] = tree.nodes[i]
            .child
            .iter()
            .filter(|&&c| c != EMPTY)
            .map(|&c| if c & LEAF_BIT != 0 { leaf_count(c) } else { count[c as usize] })
            .sum();
    }
    // Collects a whole subtree.
    let gather = |root: u32, out: &mut Vec<u32>| {
        let mut stack = vec![root];
        while let Some(c) = stack.pop() {
            if c & LEAF_BIT != 0 {
                leaf_tris(c, out);
            } else {
                stack.extend(tree.nodes[c as usize].child.iter().rev().filter(|&&k| k != EMPTY));
            }
        }
    };
    let mut todo = vec![0u32];
    if count[0] <= max_tris as u64 {
        let mut g = Vec::new();
        gather(0, &mut g);
        return vec![g];
    }
    while let Some(i) = todo.pop() {
        for &c in tree.nodes[i as usize].child.iter().filter(|&&c| c != EMPTY) {
            let n = if c & LEAF_BIT != 0 { leaf_count(c) } else { count[c as usize] };
            if c & LEAF_BIT != 0 || n <= max_tris as u64 {
                let mut g = Vec::new();
                gather(c, &mut g);
                groups.push(g);
            } else {
                todo.push(c);
            }
        }
    }
    groups
}
