//! The mesh-level BVH: a wide tree over a mesh's distinct triangles, with the triangles laid
//! out in 8-lane blocks (corner and two edges as structures of arrays) for the leaf kernel.

use super::build::{BuildParams, Bvh};
use super::leaves::Leaves;
use super::quant::{QNode8, QuantBvh};
use super::store::Plain;
use super::wide::{counts, cull_limit, own_t, walk_nodes, BoxRay, TreeLeaf, WideBvh, WideNode};
use coray_formats::blob::MeshBlob;
#[cfg(target_arch = "x86_64")]
use coray_geom::mt::{moller_trumbore_in, PretestUv, SimdF32};
use coray_geom::{intersect_triangle_edges, Aabb, Ray, TriHit, Vec3, EDGE_EPS};

/// The mesh tree's traversal: [`walk_nodes`] over `$nodes` (wide or quantised, the tree's root
/// `$root` where it has none) with the closest-hit (or with `$any`, any-hit) leaf, for the
/// portable and the AVX2 paths (a macro so that the box and leaf tests are written in, and
/// compiled with, each caller's target features). Evaluates to `Option<(TriHit, place, prim)>`,
/// the place in the blocks as [`crate::hit::Hit::stored`] gives it.
macro_rules! traverse {
    ($nodes:expr, $root:expr, $ray:expr, $near:expr, $any:expr, $tests:expr,
     |$br:ident, $node:ident, $tmax:ident, $tn:ident| $boxes:expr,
     |$lr:ident, $lbr:ident, $lb:ident, $lh:ident| $leaf:expr, $blocks:expr) => {{
        let ray: &Ray = $ray;
        let leaves: &Leaves = &$blocks;
        let tests: &mut u64 = $tests;
        let near: f32 = $near;
        let br = BoxRay::new(ray);
        let mut r = *ray;
        let mut best: Option<(TriHit, u32, u32)> = None;
        let mut hits = [TriHit { t: 0.0, u: 0.0, v: 0.0 }; LANES];
        let nodes = $nodes;
        walk_nodes(
            nodes.len(),
            $root,
            |i| &nodes[i as usize],
            |i| {
                if let Some(n) = nodes.get(i as usize) {
                    crate::bvh::wide::prefetch_bytes(n as *const _ as *const u8, size_of_val(n));
                }
            },
            $any,
            cull_limit(r.tmax),
            |$node, $tmax, $tn| {
                let $br = &br;
                $boxes
            },
            |leaf, entry, cull| {
                // The hits that count ([`counts`]) from the instance's box. The leaf's always
                // does for a hit placed by its triangle's own box (`own_t`, in the leaf test),
                // which lies inside the leaf's; kept, as it costs nothing.
                let entry = entry.max(near);
                let range = leaf_blocks(leaf);
                let first = range.start;
                let mut scratch = std::mem::MaybeUninit::uninit();
                for (j, i) in range.enumerate() {
                    let b = leaves.get(i, &mut scratch);
                    *tests += LANES as u64;
                    let mut m = {
                        let ($lr, $lbr, $lb, $lh) = (&r, &br, b, &mut hits);
                        $leaf
                    };
                    while m != 0 {
                        let l = m.trailing_zeros() as usize;
                        m &= m - 1;
                        let h = hits[l];
                        if h.t > r.tmax || !counts(h.t, entry) {
                            continue;
                        }
                        if $any {
                            best = Some((h, place(first + j, l), b.prim[l]));
                            return true;
                        }
                        if best.is_none_or(|(bh, _, bp): (TriHit, u32, u32)| {
                            h.t < bh.t || (h.t == bh.t && b.prim[l] < bp)
                        }) {
                            r.tmax = h.t;
                            *cull = cull_limit(h.t);
                            best = Some((h, place(first + j, l), b.prim[l]));
                        }
                    }
                }
                false
            },
            |leaf| leaves.prefetch(leaf_blocks(leaf).start),
        );
        best
    }};
}

/// Lanes per triangle block.
pub const LANES: usize = 8;

/// Eight triangles as structures of arrays: corner `a`, edges `e1 = b - a`, `e2 = c - a`
/// (computed as Moller-Trumbore computes them) and the source triangle id: 320 bytes, five
/// cache lines. Unused lanes have zero edges (which never hit) and id `u32::MAX`. Shading
/// finds a hit's triangle here by its place ([`place`]): the face normal is `e1 × e2`, and the
/// shading table ([`crate::surface::Surface`]) holds the rest by source id.
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriBlock {
    pub a: [[f32; LANES]; 3],
    pub e1: [[f32; LANES]; 3],
    pub e2: [[f32; LANES]; 3],
    pub prim: [u32; LANES],
}

/// Lane `lane` of block `block` as a hit names it ([`crate::hit::Hit::stored`]).
#[inline(always)]
pub fn place(block: usize, lane: usize) -> u32 {
    crate::hit::IN_BLOCKS | (block * LANES + lane) as u32
}

// SAFETY: `repr(C)` of `f32` and `u32` arrays.
unsafe impl Plain for TriBlock {}

impl TriBlock {
    /// Lane `l`'s corner `a`.
    #[inline(always)]
    pub fn corner(&self, l: usize) -> [f32; 3] {
        [self.a[0][l], self.a[1][l], self.a[2][l]]
    }

    /// Lane `l`'s first edge `e1 = b - a`.
    #[inline(always)]
    pub fn edge1(&self, l: usize) -> [f32; 3] {
        [self.e1[0][l], self.e1[1][l], self.e1[2][l]]
    }

    /// Lane `l`'s second edge `e2 = c - a`.
    #[inline(always)]
    pub fn edge2(&self, l: usize) -> [f32; 3] {
        [self.e2[0][l], self.e2[1][l], self.e2[2][l]]
    }

    pub(crate) const BLANK: TriBlock = TriBlock {
        a: [[0.0; LANES]; 3],
        e1: [[0.0; LANES]; 3],
        e2: [[0.0; LANES]; 3],
        prim: [u32::MAX; LANES],
    };
}

/// Node width of a mesh BVH.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Width {
    W4,
    W8,
}

impl Width {
    /// 8-wide where AVX2 runs, else 4-wide (SSE).
    pub fn best() -> Width {
        #[cfg(target_arch = "x86_64")]
        if crate::bvh::wide::avx2_level() {
            return Width::W8;
        }
        Width::W4
    }
}

/// Per source triangle id of a blob (its source triangle count of them), the index of its first
/// stored copy, or `u32::MAX` for an id the blob holds no copy of.
pub fn first_copies(blob: &MeshBlob) -> Vec<u32> {
    // The blob's ids are below its source triangle count (checked when it was opened).
    let mut first = vec![u32::MAX; blob.source_triangles() as usize];
    for (k, &id) in blob.prim_ids().iter().enumerate() {
        if first[id as usize] == u32::MAX {
            first[id as usize] = k as u32;
        }
    }
    first
}

/// Each source triangle of a blob once: its id and the index of its first stored copy, in id
/// order.
pub fn distinct_stored(blob: &MeshBlob) -> Vec<(u32, u32)> {
    let first = first_copies(blob);
    first.iter().enumerate().filter(|(_, &k)| k != u32::MAX).map(|(id, &k)| (id as u32, k)).collect()
}

/// [`MeshBvh::build_from`] lets its triangle source drop its pages after this many triangles.
pub const RELEASE_EVERY: usize = 1 << 16;

/// A leaf payload: the first block (26 bits) and the number of blocks less one (5 bits).
const BLOCK_BITS: u32 = 26;

/// The blocks a leaf reference (with or without [`super::wide::LEAF_BIT`]) names.
#[inline(always)]
pub fn leaf_blocks(payload: u32) -> std::ops::Range<usize> {
    let p = payload & !super::wide::LEAF_BIT;
    let first = (p & ((1 << BLOCK_BITS) - 1)) as usize;
    first..first + (p >> BLOCK_BITS) as usize + 1
}

/// The BVH of one mesh.
#[derive(Clone, Debug)]
pub struct MeshBvh {
    pub width: Width,
    pub nodes8: WideBvh<8>,
    pub nodes4: WideBvh<4>,
    /// The triangles, as blocks or indexed ([`Leaves`]); leaves name blocks by index.
    pub leaves: Leaves,
    /// The 8-wide nodes quantised (`coray bvh --quantised`: 96 bytes a node against 224, the
    /// boxes grown outwards by under a grid step, so the same hits); `nodes8` is then empty.
    pub quant8: Option<QuantBvh>,
    /// Distinct triangles in the tree.
    pub triangles: u32,
    /// Whether this processor runs the AVX2 paths.
    avx2: bool,
    /// The typical size of a leaf's box (the geometric mean of their largest extents;
    /// infinite for a tree that is one leaf): a packet of rays whose beam is wider than this
    /// where it meets the mesh parts ways inside it (`bvh::packet`).
    pub leaf_size: f32,
    /// What shading reads of the mesh's triangles besides the face normal (which the blocks
    /// give): mapped from the stored file, or made from the blob when a built tree is put in
    /// its mesh ([`crate::scene::Mesh::set_bvh`]). Shading then leaves the blob alone.
    pub surface: Option<crate::surface::Surface>,
}

/// One triangle handed to [`MeshBvh::build`].
#[derive(Clone, Copy, Debug)]
pub struct SourceTri {
    pub corners: [Vec3; 3],
    pub prim: u32,
}

/// The box a triangle is filed under: its corners' box grown so that every hit Moller-Trumbore
/// accepts (up to [`EDGE_EPS`] outside the edges, after rounding) lies inside it.
/// A triangle with a non-finite corner (which never hits) gets the empty box, which leaves it out.
pub fn triangle_box(c: &[Vec3; 3]) -> Aabb {
    if !c.iter().all(|p| p.is_finite()) {
        return Aabb::EMPTY;
    }
    let b = Aabb::from_points(c.iter().copied());
    let pad = b.extent().max_elem() * (4.0 * EDGE_EPS) + b.min.abs().max(b.max.abs()).max_elem() * 4e-7;
    b.expanded(pad)
}

impl MeshBvh {
    /// Builds the tree (SAH, in parallel) and its `width` layout.
    pub fn build(tris: &[SourceTri], width: Width) -> MeshBvh {
        Self::build_from(tris.len(), |i| tris[i], || {}, width)
    }

    /// [`MeshBvh::build`] over `n` triangles that `tri(i)` gives on demand (read from a mapped
    /// blob, say), so that no copy of the whole mesh is held while the tree is built. The
    /// builder reads the triangles twice, in order and then leaf by leaf, and calls `release`
    /// every [`RELEASE_EVERY`] triangles: a mapped source can drop its resident pages there, so
    /// that only a window of it is ever in memory.
    pub fn build_from(
        n: usize,
        tri: impl Fn(usize) -> SourceTri + Sync,
        release: impl Fn(),
        width: Width,
    ) -> MeshBvh {
        use rayon::prelude::*;
        let mut boxes: Vec<Aabb> = Vec::with_capacity(n);
        for start in (0..n).step_by(RELEASE_EVERY) {
            let end = (start + RELEASE_EVERY).min(n);
            boxes.par_extend((start..end).into_par_iter().map(|i| triangle_box(&tri(i).corners)));
            release();
        }
        let bin = Bvh::build(&boxes, BuildParams::TRIANGLES);
        drop(boxes);
        Self::from_binary_with(&bin, tri, release, width)
    }

    /// Builds the tree of a blob's distinct triangles (each source triangle once, its first
    /// stored copy), reading them from the mapped blob and releasing its pages as it goes
    /// (without a shading table: [`crate::scene::Mesh::set_bvh`] and [`MeshBvh::save`] make it).
    pub fn build_from_blob(blob: &MeshBlob, width: Width) -> MeshBvh {
        let tris = distinct_stored(blob);
        let pos = blob.positions();
        let tri = |i: usize| {
            let (prim, stored) = tris[i];
            let p = &pos[3 * stored as usize..3 * stored as usize + 3];
            SourceTri {
                corners: [Vec3::from_slice(&p[0]), Vec3::from_slice(&p[1]), Vec3::from_slice(&p[2])],
                prim,
            }
        };
        MeshBvh::build_from(tris.len(), tri, || blob.release_pages(), width)
    }

    /// The unnormalised face normal `(b - a) × (c - a)` of the triangle at `place` (a hit's
    /// [`crate::hit::Hit::stored`], [`IN_BLOCKS`](crate::hit::IN_BLOCKS) set), from its
    /// block's edges: the bits [`crate::surface::face_normal`] gives for its corners, since
    /// the edges were computed as it computes them (and a stored tree's are checked to be the
    /// blob's). `None` for anything else (a blob index, a place not in the blocks).
    #[inline]
    pub fn face_normal(&self, place: u32) -> Option<Vec3> {
        if place & crate::hit::IN_BLOCKS == 0 {
            return None;
        }
        let p = (place & !crate::hit::IN_BLOCKS) as usize;
        let (e1, e2) = self.leaves.edges(p / LANES, p % LANES)?;
        Some(Vec3::from(e1).cross(Vec3::from(e2)))
    }

    /// This tree with its triangles indexed ([`Leaves::indexed_from`]; kept as it is where
    /// they are): `corners(prim)` gives source triangle `prim`'s corners, as the tree was built
    /// from them, of the mesh's `source` source triangles (which decide the ids' width). The
    /// same hits, bit for bit, for fewer bytes.
    pub fn indexed(
        mut self,
        source: u32,
        corners: impl Fn(u32) -> Option<[Vec3; 3]>,
    ) -> Result<MeshBvh, String> {
        if !self.leaves.is_indexed() {
            self.leaves = Leaves::indexed_from(&self.leaves, source, corners)?;
        }
        Ok(self)
    }

    /// This tree with its 8-wide nodes quantised ([`MeshBvh::quant8`]; kept as it is where
    /// they are, or where the tree is 4-wide). The same hits, bit for bit, for fewer bytes.
    pub fn quantised(mut self) -> MeshBvh {
        if self.width == Width::W8 && self.quant8.is_none() {
            let q = QuantBvh::quantise(&self.nodes8);
            self = self.with_quant8(q);
        }
        self
    }

    /// This 8-wide tree with `q` as its nodes (`nodes8` emptied); the typical leaf from `q`'s
    /// boxes, as a tree mapped from a file has it.
    pub(crate) fn with_quant8(mut self, q: QuantBvh) -> MeshBvh {
        self.leaf_size = typical_leaf(q.nodes.iter().map(QNode8::decode));
        self.nodes8 = WideBvh::default();
        self.quant8 = Some(q);
        self
    }

    /// Whether the nodes are quantised.
    pub fn is_quantised(&self) -> bool {
        self.quant8.is_some()
    }

    /// The 8-wide nodes as [`WideNode`]s: the tree's, or its quantised ones decoded.
    pub fn wide8(&self) -> std::borrow::Cow<'_, WideBvh<8>> {
        match &self.quant8 {
            None => std::borrow::Cow::Borrowed(&self.nodes8),
            Some(q) => std::borrow::Cow::Owned(WideBvh {
                nodes: q.nodes.iter().map(QNode8::decode).collect::<Vec<_>>().into(),
                root_leaf: q.root_leaf,
            }),
        }
    }

    /// [`MeshBvh::indexed`] for a tree built from `blob` (each source triangle's first copy).
    pub fn indexed_from_blob(self, blob: &MeshBlob) -> Result<MeshBvh, String> {
        let first = first_copies(blob);
        let pos = blob.positions();
        self.indexed(blob.source_triangles(), |prim| {
            let k = *first.get(prim as usize).filter(|&&k| k != u32::MAX)? as usize;
            Some([0, 1, 2].map(|j| Vec3::from_slice(&pos[3 * k + j])))
        })
    }

    /// The wide layout of a binary tree built over `tris` (leaves of at most 8 triangles each
    /// become one block).
    pub fn from_binary(bin: &Bvh, tris: &[SourceTri], width: Width) -> MeshBvh {
        Self::from_binary_with(bin, |i| tris[i], || {}, width)
    }

    fn from_binary_with(
        bin: &Bvh,
        tri: impl Fn(usize) -> SourceTri,
        release: impl Fn(),
        width: Width,
    ) -> MeshBvh {
        let mut blocks: Vec<TriBlock> = Vec::with_capacity(bin.leaf_count());
        let mut read = 0usize;
        let mut leaf = |first: u32, count: u32| {
            read += count as usize;
            if read >= RELEASE_EVERY {
                release();
                read = 0;
            }
            let at = blocks.len() as u32;
            let idx = &bin.order[first as usize..(first + count) as usize];
            for chunk in idx.chunks(LANES) {
                let mut b = TriBlock::BLANK;
                for (l, &ti) in chunk.iter().enumerate() {
                    let t = &tri(ti as usize);
                    let [a, p, q] = t.corners;
                    let (e1, e2) = (p - a, q - a);
                    for ax in 0..3 {
                        b.a[ax][l] = a[ax];
                        b.e1[ax][l] = e1[ax];
                        b.e2[ax][l] = e2[ax];
                    }
                    b.prim[l] = t.prim;
                }
                blocks.push(b);
            }
            let n = blocks.len() as u32 - at;
            assert!(at < 1 << BLOCK_BITS && (1..=32).contains(&n), "too many triangle blocks");
            at | (n - 1) << BLOCK_BITS
        };
        let (nodes8, nodes4) = match width {
            Width::W8 => (WideBvh::collapse(bin, &mut leaf), WideBvh::default()),
            Width::W4 => (WideBvh::default(), WideBvh::collapse(bin, &mut leaf)),
        };
        release();
        blocks.shrink_to_fit();
        MeshBvh::assemble(width, nodes8, nodes4, Leaves::Blocks(blocks.into()), bin.order.len() as u32)
    }

    /// A tree from its parts (built, or mapped from a file by [`MeshBvh::load`]), with the
    /// AVX2 paths on where the processor has them.
    pub(crate) fn assemble(
        width: Width,
        nodes8: WideBvh<8>,
        nodes4: WideBvh<4>,
        leaves: Leaves,
        triangles: u32,
    ) -> MeshBvh {
        #[cfg(target_arch = "x86_64")]
        let avx2 = crate::bvh::wide::avx2_level();
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        let leaf_size = match width {
            Width::W8 => typical_leaf(nodes8.nodes.iter().copied()),
            Width::W4 => typical_leaf(nodes4.nodes.iter().copied()),
        };
        MeshBvh { width, nodes8, nodes4, leaves, quant8: None, triangles, avx2, leaf_size, surface: None }
    }

    /// Turns the AVX2 paths off (for tests of the portable paths) or on (where available).
    pub fn set_simd(&mut self, on: bool) {
        #[cfg(target_arch = "x86_64")]
        {
            self.avx2 = on && crate::bvh::wide::avx2_level();
        }
        if let Leaves::Indexed(x) = &mut self.leaves {
            x.set_simd(on);
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = on;
        }
    }

    /// The nodes' invariants ([`WideBvh::validate`], [`QuantBvh::validate`]): the leaves, each
    /// with the box its triangles must lie in.
    pub(crate) fn tree_leaves(&self) -> Result<Vec<TreeLeaf>, String> {
        match (self.width, &self.quant8) {
            (Width::W8, Some(q)) => q.validate(),
            (Width::W8, None) => self.nodes8.validate(),
            (Width::W4, None) => self.nodes4.validate(),
            (Width::W4, Some(_)) => Err("a 4-wide tree with quantised nodes".into()),
        }
    }

    /// Checks the layout: every block reached from exactly one leaf, and lane contents sane.
    pub fn validate(&self) -> Result<(), String> {
        self.validate_blocks().map(drop)
    }

    /// [`MeshBvh::validate`], returning per block the box its triangles must lie in (its
    /// leaf's [`TreeLeaf::bounds`]), which [`MeshBvh::check_against`] checks them against.
    pub(crate) fn validate_blocks(&self) -> Result<Vec<Aabb>, String> {
        let leaves = self.tree_leaves()?;
        self.leaves.validate()?;
        let blocks = self.leaves.len();
        let mut within = vec![Aabb::EMPTY; blocks];
        let mut seen = vec![false; blocks];
        let mut lanes = 0u32;
        for TreeLeaf { leaf: p, bounds } in leaves {
            let r = leaf_blocks(p);
            let (first, n) = (r.start, r.len());
            if first + n > blocks {
                return Err(format!("leaf blocks {first}..{} beyond {blocks} blocks", first + n));
            }
            for (b, s) in seen[first..first + n].iter_mut().enumerate() {
                if std::mem::replace(s, true) {
                    return Err(format!("block {} belongs to two leaves", first + b));
                }
                within[first + b] = bounds;
                lanes += self.leaves.prims(first + b).iter().filter(|&&p| p != u32::MAX).count() as u32;
            }
        }
        if let Some(b) = seen.iter().position(|s| !s) {
            return Err(format!("block {b} belongs to no leaf"));
        }
        if lanes != self.triangles {
            return Err(format!("blocks hold {lanes} triangles, the tree {}", self.triangles));
        }
        Ok(within)
    }

    /// Closest (or with `ANY`, first) hit of an object-space ray: the hit, its triangle's place
    /// in the blocks ([`place`]) and the source id. `tests` counts ray-triangle tests (lanes of the blocks visited).
    #[inline]
    pub fn intersect<const ANY: bool>(&self, ray: &Ray, tests: &mut u64) -> Option<(TriHit, u32, u32)> {
        self.intersect_in::<ANY>(ray, f32::NEG_INFINITY, tests)
    }

    /// [`MeshBvh::intersect`] for the mesh of an instance whose box the world ray enters at
    /// `near` (the instance BVH's entry distance): hits that do not count from that box
    /// ([`super::wide::counts`]) are left out, as from the leaves' boxes.
    #[inline]
    pub fn intersect_in<const ANY: bool>(
        &self,
        ray: &Ray,
        near: f32,
        tests: &mut u64,
    ) -> Option<(TriHit, u32, u32)> {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 && self.width == Width::W8 {
            // SAFETY: `avx2` is only set where the processor has AVX2.
            return unsafe { self.intersect8_avx2::<ANY>(ray, near, tests) };
        }
        match (self.width, &self.quant8) {
            (_, Some(q)) => self.intersect_quantised::<ANY>(q, ray, near, tests),
            (Width::W8, None) => self.intersect_portable::<8, ANY>(&self.nodes8, ray, near, tests),
            (Width::W4, None) => self.intersect_portable::<4, ANY>(&self.nodes4, ray, near, tests),
        }
    }

    fn intersect_quantised<const ANY: bool>(
        &self,
        q: &QuantBvh,
        ray: &Ray,
        near: f32,
        tests: &mut u64,
    ) -> Option<(TriHit, u32, u32)> {
        traverse!(
            &q.nodes[..],
            q.root_leaf,
            ray,
            near,
            ANY,
            tests,
            |br, n, tmax, tn| br.test(&n.decode(), tmax, tn),
            |r, br, b, hits| leaf_portable(r, br, b, hits),
            self.leaves
        )
    }

    fn intersect_portable<const W: usize, const ANY: bool>(
        &self,
        tree: &WideBvh<W>,
        ray: &Ray,
        near: f32,
        tests: &mut u64,
    ) -> Option<(TriHit, u32, u32)> {
        #[cfg(target_arch = "x86_64")]
        let sse = W == 4;
        #[cfg(not(target_arch = "x86_64"))]
        let sse = false;
        traverse!(
            &tree.nodes[..],
            tree.root_leaf,
            ray,
            near,
            ANY,
            tests,
            |br, n, tmax, tn| box_portable::<W>(sse, br, n, tmax, tn),
            |r, br, b, hits| leaf_portable(r, br, b, hits),
            self.leaves
        )
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
    unsafe fn intersect8_avx2<const ANY: bool>(
        &self,
        ray: &Ray,
        near: f32,
        tests: &mut u64,
    ) -> Option<(TriHit, u32, u32)> {
        if let Some(q) = &self.quant8 {
            return traverse!(
                &q.nodes[..],
                q.root_leaf,
                ray,
                near,
                ANY,
                tests,
                |br, n, tmax, tn| super::quant::qbox8_avx2!(br, n, tmax, tn),
                |r, br, b, hits| leaf_avx2(r, br, b, hits),
                self.leaves
            );
        }
        let tree = &self.nodes8;
        traverse!(
            &tree.nodes[..],
            tree.root_leaf,
            ray,
            near,
            ANY,
            tests,
            |br, n, tmax, tn| super::wide::box8_avx2!(br, n, tmax, tn),
            |r, br, b, hits| leaf_avx2(r, br, b, hits),
            self.leaves
        )
    }
}

/// The geometric mean of the largest extents of the tree's leaf boxes (infinite without any).
fn typical_leaf<const W: usize>(nodes: impl Iterator<Item = WideNode<W>>) -> f32 {
    let (mut sum, mut n) = (0f64, 0u64);
    for node in nodes {
        for k in 0..W {
            let c = node.child[k];
            if c != super::wide::EMPTY && c & super::wide::LEAF_BIT != 0 {
                let e = (0..3).map(|a| node.b[2 * a + 1][k] - node.b[2 * a][k]).fold(0f32, f32::max);
                sum += f64::from(e.max(1e-30)).ln();
                n += 1;
            }
        }
    }
    if n == 0 {
        f32::INFINITY
    } else {
        (sum / n as f64).exp() as f32
    }
}

/// The portable box test, or SSE for 4-wide nodes where `sse` says so.
#[inline(always)]
fn box_portable<const W: usize>(
    sse: bool,
    br: &BoxRay,
    n: &WideNode<W>,
    tmax: f32,
    tn: &mut [f32; W],
) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if sse && W == 4 {
        // SAFETY: W == 4, so the casts are between identical types.
        let n4 = unsafe { &*(n as *const WideNode<W> as *const WideNode<4>) };
        let tn4 = unsafe { &mut *(tn as *mut [f32; W] as *mut [f32; 4]) };
        return br.test4_sse(n4, tmax, tn4);
    }
    let _ = sse;
    br.test(n, tmax, tn)
}

/// One ray (`br`, its box test's view) against a block's eight triangles, portable: a bit mask
/// of the lanes that hit, their hits in `hits`, each where it counts (`wide::own_t`, which
/// may put it beyond the ray's interval).
#[inline(always)]
fn leaf_portable(r: &Ray, br: &BoxRay, b: &TriBlock, hits: &mut [TriHit; LANES]) -> u32 {
    let mut m = 0;
    for (l, hit) in hits.iter_mut().enumerate() {
        let (a, e1, e2) = (b.corner(l), b.edge1(l), b.edge2(l));
        if let Some(h) = intersect_triangle_edges(r, Vec3::from(a), Vec3::from(e1), Vec3::from(e2)) {
            if let Some(t) = own_t(br, h.t, a, e1, e2) {
                *hit = TriHit { t, ..h };
                m |= 1 << l;
            }
        }
    }
    m
}

/// [`leaf_portable`] with AVX2: Moller-Trumbore in eight lanes (`coray_geom::mt`), the same IEEE
/// operations in the same order (no fused multiply-add, a true division), so the same bits;
/// it leaves after the conservative pre-test ([`PretestUv`]) when no triangle can be hit.
///
/// # Safety
/// The processor must have AVX2; the caller is compiled with it (this is inlined into it, as a
/// `target_feature` function would not reliably be).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn leaf_avx2(r: &Ray, br: &BoxRay, b: &TriBlock, hits: &mut [TriHit; LANES]) -> u32 {
    use std::arch::x86_64::*;
    // Macros, not closures: a closure is not compiled with the caller's AVX2 (and this
    // function, inlined into AVX2 callers, has no features of its own).
    macro_rules! ld3 {
        ($x:expr) => {
            [_mm256_load_ps($x[0].as_ptr()), _mm256_load_ps($x[1].as_ptr()), _mm256_load_ps($x[2].as_ptr())]
        };
    }
    macro_rules! s3 {
        ($v:expr) => {
            [_mm256_set1_ps($v.x), _mm256_set1_ps($v.y), _mm256_set1_ps($v.z)]
        };
    }
    let (tmin, tmax) = (_mm256_set1_ps(r.tmin), _mm256_set1_ps(r.tmax));
    let (o, d) = (s3!(r.origin), s3!(r.dir));
    let (a, e1, e2) = (ld3!(b.a), ld3!(b.e1), ld3!(b.e2));
    let Some(c) = moller_trumbore_in::<__m256, PretestUv>(&o, &d, &a, &e1, &e2, tmin, tmax, 0xff) else {
        return 0;
    };
    let m = __m256::bits(c.ok);
    if m == 0 {
        return 0;
    }
    leaf_hits_avx2(br, [&a, &e1, &e2], tmin, &c, m, hits)
}

/// The hits `m` of [`leaf_avx2`]'s candidates `c`, each where it counts (`wide::own_t`, in the
/// eight lanes), into `hits`; returns the lanes whose ray meets their triangle's box.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
unsafe fn leaf_hits_avx2(
    br: &BoxRay,
    tri: [&[std::arch::x86_64::__m256; 3]; 3],
    tmin: std::arch::x86_64::__m256,
    c: &coray_geom::mt::Candidate<std::arch::x86_64::__m256>,
    mut m: u32,
    hits: &mut [TriHit; LANES],
) -> u32 {
    use std::arch::x86_64::*;
    let o = [_mm256_set1_ps(br.o[0]), _mm256_set1_ps(br.o[1]), _mm256_set1_ps(br.o[2])];
    let inv = [_mm256_set1_ps(br.inv[0]), _mm256_set1_ps(br.inv[1]), _mm256_set1_ps(br.inv[2])];
    let (t, met) = super::packet::own_t_in(&o, &inv, tmin, tri, c.t);
    m &= __m256::bits(met);
    let mut tt = [0f32; LANES];
    let mut uu = [0f32; LANES];
    let mut vv = [0f32; LANES];
    _mm256_storeu_ps(tt.as_mut_ptr(), t);
    _mm256_storeu_ps(uu.as_mut_ptr(), c.u);
    _mm256_storeu_ps(vv.as_mut_ptr(), c.v);
    let mut mm = m;
    while mm != 0 {
        let l = mm.trailing_zeros() as usize;
        mm &= mm - 1;
        hits[l] = TriHit { t: tt[l], u: uu[l], v: vv[l] };
    }
    m
}
