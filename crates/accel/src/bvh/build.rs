//! The canonical binary BVH and its binned SAH builder.
//!
//! The builder sorts primitives (given only by their boxes) into a binary tree by the surface
//! area heuristic, evaluated on `BINS` bins per axis over the centroids, on all three axes. A leaf
//! costs `ceil(n / block)` intersection steps, so that trees built for the 8-wide leaf kernel
//! fill whole 8-lane blocks. Subtrees of more than [`PARALLEL_MIN`] primitives are built in
//! parallel (rayon). Below depth [`SAH_DEPTH`] splits are by SAH; deeper, by the object median,
//! so the depth never exceeds [`MAX_DEPTH`] whatever the input (a traversal stack of fixed size
//! is then always enough).

use coray_geom::{Aabb, Vec3};

/// Bins per axis.
pub const BINS: usize = 16;
/// Subtrees larger than this are built on two threads.
pub const PARALLEL_MIN: usize = 16 * 1024;
/// Depth from which splits are by median, not SAH.
pub const SAH_DEPTH: usize = 48;
/// No binary BVH is deeper than this (root at depth 0).
pub const MAX_DEPTH: usize = SAH_DEPTH + 33;

/// One node of the canonical binary BVH (32 bytes, the stored layout).
///
/// `count == 0`: an interior node whose children are nodes `first` and `first + 1`.
/// `count > 0`: a leaf holding primitives `order[first..first + count]`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BvhNode {
    pub min: [f32; 3],
    pub first: u32,
    pub max: [f32; 3],
    pub count: u32,
}

impl BvhNode {
    pub fn bounds(&self) -> Aabb {
        Aabb::new(
            Vec3::new(self.min[0], self.min[1], self.min[2]),
            Vec3::new(self.max[0], self.max[1], self.max[2]),
        )
    }

    pub fn is_leaf(&self) -> bool {
        self.count > 0
    }
}

/// Build settings.
#[derive(Clone, Copy, Debug)]
pub struct BuildParams {
    /// Leaves are intersected `block` primitives at a time (8 for the AVX2 leaf kernel).
    pub block: usize,
    /// The largest leaf.
    pub max_leaf: usize,
    /// Cost of one node visit relative to one leaf block.
    pub traversal_cost: f32,
}

impl BuildParams {
    /// For triangle meshes and the 8-wide leaf kernel.
    pub const TRIANGLES: BuildParams = BuildParams { block: 8, max_leaf: 8, traversal_cost: 1.0 };
    /// For instances (one per leaf).
    pub const INSTANCES: BuildParams = BuildParams { block: 1, max_leaf: 1, traversal_cost: 0.3 };
}

/// The canonical binary BVH over a list of primitive boxes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Bvh {
    /// Root first; empty when no primitive was given.
    pub nodes: Vec<BvhNode>,
    /// Primitive indices (into the list the tree was built over) in leaf order. Primitives
    /// whose box is empty or not finite are left out: they can never be hit.
    pub order: Vec<u32>,
}

/// A subtree being built: below [`PARALLEL_MIN`] primitives its nodes in [`emit`]'s order
/// (`Seq`: its own node, and the nodes below it with child indices relative to `body`), above
/// it two halves built on two threads (`Join`), put together once at the end (`emit`). The
/// nodes of the tree are written once and copied once; a tree of boxed nodes took more time
/// in the allocator, and three times the memory, than the build itself (ten million
/// instances: a gigabyte).
enum Part {
    Seq { node: BvhNode, body: Vec<BvhNode> },
    Join { bounds: Aabb, kids: Box<[Part; 2]> },
}

impl Part {
    fn node_count(&self) -> usize {
        match self {
            Part::Seq { body, .. } => 1 + body.len(),
            Part::Join { kids, .. } => 1 + kids[0].node_count() + kids[1].node_count(),
        }
    }
}

/// An interior node over `bounds` whose children are nodes `first` and `first + 1`.
fn inner(bounds: &Aabb, first: usize) -> BvhNode {
    BvhNode { min: bounds.min.to_array(), first: first as u32, max: bounds.max.to_array(), count: 0 }
}

/// Writes `part`'s node at `at` and the nodes below it at the end of `nodes`: the layout of a
/// preorder walk in which each node's two children lie side by side (root first, then its
/// children, then the first child's subtree, then the second's).
fn emit(part: Part, at: usize, nodes: &mut Vec<BvhNode>) {
    match part {
        Part::Seq { mut node, body } => {
            let base = nodes.len() as u32;
            if !node.is_leaf() {
                node.first += base;
            }
            nodes[at] = node;
            nodes.extend(body.iter().map(|n| {
                if n.is_leaf() {
                    *n
                } else {
                    BvhNode { first: n.first + base, ..*n }
                }
            }));
        }
        Part::Join { bounds, kids } => {
            let c = nodes.len();
            nodes[at] = inner(&bounds, c);
            nodes.extend([nodes[at]; 2]);
            let [a, b] = *kids;
            emit(a, c, nodes);
            emit(b, c + 1, nodes);
        }
    }
}

fn leaf_cost(n: usize, block: usize) -> f32 {
    n.div_ceil(block) as f32
}

pub(super) fn usable(b: &Aabb) -> bool {
    b.min.is_finite() && b.max.is_finite() && b.min.x <= b.max.x && b.min.y <= b.max.y && b.min.z <= b.max.z
}

impl Bvh {
    /// Builds the tree over `boxes`.
    pub fn build(boxes: &[Aabb], params: BuildParams) -> Bvh {
        Bvh::build_with(boxes.len(), |i| boxes[i], params)
    }

    /// Builds the tree over the `n` boxes `box_of(0..n)` (for boxes that live elsewhere, such
    /// as in the instances: no copy of them all is made).
    pub fn build_with(n: usize, box_of: impl Fn(usize) -> Aabb + Sync, params: BuildParams) -> Bvh {
        use rayon::prelude::*;
        assert!(params.block >= 1 && params.max_leaf >= 1);
        // The primitives with their boxes, partitioned in place as the tree is built, so that
        // each pass reads them in order (indices into `boxes` would miss the cache at every
        // primitive: ten million instances took 40 s instead of a few).
        let prim = |i: usize| Some(box_of(i)).filter(usable).map(|b| Prim { b, idx: i as u32 });
        let mut prims: Vec<Prim> = if n > 4 * PARALLEL_MIN {
            (0..n).into_par_iter().filter_map(prim).collect()
        } else {
            (0..n).filter_map(prim).collect()
        };
        if prims.is_empty() {
            return Bvh::default();
        }
        let ctx = Ctx { params };
        let root = ctx.build(&mut prims, 0, 0);
        let order: Vec<u32> = prims.iter().map(|p| p.idx).collect();
        drop(prims);
        let mut nodes = Vec::with_capacity(root.node_count());
        nodes.push(BvhNode { min: [0.0; 3], first: 0, max: [0.0; 3], count: 0 });
        emit(root, 0, &mut nodes);
        if n >= 1 << 20 {
            // The subtrees' nodes, copied into `nodes` and freed: ten million instances' worth
            // is 700 MB, which would otherwise stay held through what follows (the wide tree).
            crate::release_free_memory();
        }
        Bvh { nodes, order }
    }

    /// The tree with each subtree of at most `max_leaf` primitives made one leaf of them (a
    /// subtree's primitives lie side by side in `order`, as the builder lays them out): fewer
    /// nodes, and each such leaf's primitives visited together. `max_leaf` 1 keeps the tree.
    pub fn coarsened(self, max_leaf: u32) -> Bvh {
        if max_leaf <= 1 || self.nodes.is_empty() {
            return self;
        }
        let n = self.nodes.len();
        // The first primitive under each node and their count (children after parents); a
        // subtree whose halves are not side by side (no build makes one) is never one leaf.
        let mut under = vec![(0u32, 0u32); n];
        for i in (0..n).rev() {
            let node = &self.nodes[i];
            under[i] = if node.is_leaf() {
                (node.first, node.count)
            } else {
                let (a, b) = (under[node.first as usize], under[node.first as usize + 1]);
                let count =
                    if a.0.checked_add(a.1) == Some(b.0) { a.1.saturating_add(b.1) } else { u32::MAX };
                (a.0, count)
            };
        }
        let mut nodes = vec![self.nodes[0]];
        let mut work = vec![(0usize, 0usize)];
        while let Some((old, at)) = work.pop() {
            let node = self.nodes[old];
            let (first, count) = under[old];
            if node.is_leaf() || count <= max_leaf {
                nodes[at] = BvhNode { first, count, ..node };
                continue;
            }
            let (k, c) = (node.first as usize, nodes.len());
            nodes.extend([self.nodes[k], self.nodes[k + 1]]);
            nodes[at] = BvhNode { first: c as u32, ..node };
            work.push((k + 1, c + 1));
            work.push((k, c));
        }
        Bvh { nodes, order: self.order }
    }

    /// Number of leaves.
    pub fn leaf_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.is_leaf()).count()
    }

    /// Depth of the tree (a lone root leaf has depth 0); 0 for an empty tree.
    pub fn depth(&self) -> usize {
        let mut best = 0;
        let mut stack = vec![(0usize, 0usize)];
        if self.nodes.is_empty() {
            return 0;
        }
        while let Some((i, d)) = stack.pop() {
            best = best.max(d);
            let n = &self.nodes[i];
            if !n.is_leaf() {
                stack.push((n.first as usize, d + 1));
                stack.push((n.first as usize + 1, d + 1));
            }
        }
        best
    }

    /// The SAH cost of the tree (with the build's unit costs), for comparing builds.
    pub fn sah_cost(&self, params: BuildParams) -> f64 {
        let Some(root) = self.nodes.first() else { return 0.0 };
        let ra = root.bounds().surface_area().max(f32::MIN_POSITIVE) as f64;
        self.nodes
            .iter()
            .map(|n| {
                let a = n.bounds().surface_area() as f64 / ra;
                if n.is_leaf() {
                    a * leaf_cost(n.count as usize, params.block) as f64
                } else {
                    a * params.traversal_cost as f64
                }
            })
            .sum()
    }

    /// Checks every invariant against the boxes the tree was built over: children come after
    /// their parent and every node is reached exactly once from the root; each node's box holds
    /// its children's boxes and its leaf primitives' boxes; leaves partition `order`, which
    /// holds each usable primitive exactly once and no other; no leaf is larger than
    /// `max_leaf`; the depth is at most [`MAX_DEPTH`].
    pub fn validate(&self, boxes: &[Aabb], params: BuildParams) -> Result<(), String> {
        let expected = boxes.iter().filter(|b| usable(b)).count();
        if self.nodes.is_empty() {
            return if self.order.is_empty() && expected == 0 {
                Ok(())
            } else {
                Err(format!(
                    "empty tree, but {} usable primitives and {} in order",
                    expected,
                    self.order.len()
                ))
            };
        }
        if self.order.len() != expected {
            return Err(format!("order holds {} primitives, {} are usable", self.order.len(), expected));
        }
        let mut seen_prim = vec![false; boxes.len()];
        for &p in &self.order {
            let p = p as usize;
            if p >= boxes.len() || !usable(&boxes[p]) || std::mem::replace(&mut seen_prim[p], true) {
                return Err(format!("primitive {p} is out of range, unusable or listed twice"));
            }
        }
        let mut reached = vec![false; self.nodes.len()];
        let mut covered = vec![false; self.order.len()];
        let mut stack = vec![(0usize, 0usize)];
        reached[0] = true;
        while let Some((i, depth)) = stack.pop() {
            if depth > MAX_DEPTH {
                return Err(format!("node {i} lies at depth {depth}, deeper than {MAX_DEPTH}"));
            }
            let n = &self.nodes[i];
            let nb = n.bounds();
            if !usable(&nb) {
                return Err(format!("node {i} has an empty or non-finite box"));
            }
            if n.is_leaf() {
                let (a, c) = (n.first as usize, n.count as usize);
                if c > params.max_leaf || a + c > self.order.len() {
                    return Err(format!("leaf {i} holds {c} primitives from {a}: too many or out of range"));
                }
                for (k, cov) in covered[a..a + c].iter_mut().enumerate() {
                    if std::mem::replace(cov, true) {
                        return Err(format!("leaf {i} overlaps another leaf at order index {}", a + k));
                    }
                    let pb = &boxes[self.order[a + k] as usize];
                    if !contains(&nb, pb) {
                        return Err(format!("leaf {i}'s box does not hold primitive {}", self.order[a + k]));
                    }
                }
            } else {
                let c = n.first as usize;
                if c <= i || c + 1 >= self.nodes.len() {
                    return Err(format!("node {i}'s children {c} and {} are out of order or range", c + 1));
                }
                for k in [c, c + 1] {
                    if std::mem::replace(&mut reached[k], true) {
                        return Err(format!("node {k} is reached twice"));
                    }
                    if !contains(&nb, &self.nodes[k].bounds()) {
                        return Err(format!("node {i}'s box does not hold its child {k}'s"));
                    }
                    stack.push((k, depth + 1));
                }
            }
        }
        if let Some(k) = reached.iter().position(|r| !r) {
            return Err(format!("node {k} is not reached from the root"));
        }
        if let Some(k) = covered.iter().position(|c| !c) {
            return Err(format!("order index {k} is in no leaf"));
        }
        Ok(())
    }
}

pub(super) fn contains(outer: &Aabb, inner: &Aabb) -> bool {
    (0..3).all(|a| outer.min[a] <= inner.min[a] && inner.max[a] <= outer.max[a])
}

struct Ctx {
    params: BuildParams,
}

/// A primitive being sorted into the tree: its box and its index in the input.
#[derive(Clone, Copy)]
struct Prim {
    b: Aabb,
    idx: u32,
}

impl Prim {
    #[inline(always)]
    fn centroid(&self) -> Vec3 {
        self.b.center()
    }
}

#[derive(Clone, Copy)]
struct Bin {
    bounds: Aabb,
    count: usize,
}

impl Ctx {
    /// Builds the subtree over `prims`, which start at index `offset` of the final order: on
    /// two threads while it is large, then on one ([`Ctx::build_seq`]).
    fn build(&self, prims: &mut [Prim], offset: usize, depth: usize) -> Part {
        if prims.len() <= PARALLEL_MIN {
            let mut body = Vec::new();
            let node = self.build_seq(prims, offset, depth, &mut body);
            return Part::Seq { node, body };
        }
        let (bounds, split) = self.split(prims, depth);
        let Some(mid) = split else {
            let leaf = BvhNode { first: offset as u32, count: prims.len() as u32, ..inner(&bounds, 0) };
            return Part::Seq { node: leaf, body: Vec::new() };
        };
        let (l, r) = prims.split_at_mut(mid);
        let (a, b) =
            rayon::join(|| self.build(l, offset, depth + 1), || self.build(r, offset + mid, depth + 1));
        Part::Join { bounds, kids: Box::new([a, b]) }
    }

    /// Builds the subtree over `prims` on this thread: returns its node and appends the nodes
    /// below it to `nodes` (child indices into `nodes`), in [`emit`]'s order.
    fn build_seq(
        &self,
        prims: &mut [Prim],
        offset: usize,
        depth: usize,
        nodes: &mut Vec<BvhNode>,
    ) -> BvhNode {
        let (bounds, split) = self.split(prims, depth);
        let Some(mid) = split else {
            return BvhNode { first: offset as u32, count: prims.len() as u32, ..inner(&bounds, 0) };
        };
        let (l, r) = prims.split_at_mut(mid);
        let c = nodes.len();
        let node = inner(&bounds, c);
        nodes.extend([node; 2]);
        nodes[c] = self.build_seq(l, offset, depth + 1, nodes);
        nodes[c + 1] = self.build_seq(r, offset + mid, depth + 1, nodes);
        node
    }

    /// The bounds of `prims`' boxes, and where they split (`None`: they make a leaf), having
    /// partitioned them so: by SAH down to [`SAH_DEPTH`], then by object median.
    fn split(&self, prims: &mut [Prim], depth: usize) -> (Aabb, Option<usize>) {
        let n = prims.len();
        let (bounds, cb) = bounds_of(prims);
        let p = self.params;
        if n <= 1 {
            return (bounds, None);
        }
        let mid = if depth < SAH_DEPTH {
            match self.sah_split(prims, &bounds, &cb) {
                Some((cost, axis, bin)) => {
                    if cost >= leaf_cost(n, p.block) && n <= p.max_leaf {
                        return (bounds, None);
                    }
                    let (lo, ext) = (cb.min[axis], cb.extent()[axis]);
                    let k = BINS as f32 / ext;
                    let m = partition(prims, |q| bin_of(q.centroid()[axis], lo, k) < bin);
                    if m == 0 || m == n {
                        n / 2
                    } else {
                        m
                    }
                }
                None if n <= p.max_leaf => return (bounds, None),
                None => n / 2,
            }
        } else if n <= p.max_leaf {
            return (bounds, None);
        } else {
            // Object median on the widest centroid axis.
            let e = cb.extent();
            let axis = if e.x >= e.y && e.x >= e.z {
                0
            } else if e.y >= e.z {
                1
            } else {
                2
            };
            prims.select_nth_unstable_by(n / 2, |a, b| a.centroid()[axis].total_cmp(&b.centroid()[axis]));
            n / 2
        };
        (bounds, Some(mid))
    }

    /// The best SAH split: (cost, axis, first bin of the right side), or `None` when all
    /// centroids coincide.
    fn sah_split(&self, prims: &[Prim], bounds: &Aabb, cb: &Aabb) -> Option<(f32, usize, usize)> {
        let ext = cb.extent();
        let area = bounds.surface_area().max(f32::MIN_POSITIVE);
        let mut best: Option<(f32, usize, usize)> = None;
        let all = bin_all(prims, cb);
        for (axis, bins) in all.iter().enumerate() {
            if !(ext[axis] > 0.0) {
                continue;
            }
            // Right-to-left sweep: areas and counts of bins[i..].
            let mut right = [(0.0f32, 0usize); BINS];
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0;
            for i in (1..BINS).rev() {
                acc = acc.union(&bins[i].bounds);
                cnt += bins[i].count;
                right[i] = (acc.surface_area(), cnt);
            }
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0;
            for i in 1..BINS {
                acc = acc.union(&bins[i - 1].bounds);
                cnt += bins[i - 1].count;
                let (ra, rc) = right[i];
                if cnt == 0 || rc == 0 {
                    continue;
                }
                let cost = self.params.traversal_cost
                    + (acc.surface_area() * leaf_cost(cnt, self.params.block)
                        + ra * leaf_cost(rc, self.params.block))
                        / area;
                if best.is_none_or(|(c, _, _)| cost < c) {
                    best = Some((cost, axis, i));
                }
            }
        }
        best
    }
}

/// The primitives' bins on the three axes (those of zero centroid extent left empty), in one
/// pass, on several threads for many primitives: the bins' boxes are unions and their counts
/// sums, so any split of the work gives the same bins.
fn bin_all(prims: &[Prim], cb: &Aabb) -> [[Bin; BINS]; 3] {
    use rayon::prelude::*;
    let ext = cb.extent();
    let scale: [f32; 3] = std::array::from_fn(|a| if ext[a] > 0.0 { BINS as f32 / ext[a] } else { 0.0 });
    let blank = || [[Bin { bounds: Aabb::EMPTY, count: 0 }; BINS]; 3];
    let fill = |mut bins: [[Bin; BINS]; 3], chunk: &[Prim]| {
        for p in chunk {
            let c = p.centroid();
            for a in 0..3 {
                if scale[a] > 0.0 {
                    let b = &mut bins[a][bin_of(c[a], cb.min[a], scale[a])];
                    b.bounds = b.bounds.union(&p.b);
                    b.count += 1;
                }
            }
        }
        bins
    };
    let merge = |mut x: [[Bin; BINS]; 3], y: [[Bin; BINS]; 3]| {
        for (xa, ya) in x.iter_mut().zip(&y) {
            for (xb, yb) in xa.iter_mut().zip(ya) {
                xb.bounds = xb.bounds.union(&yb.bounds);
                xb.count += yb.count;
            }
        }
        x
    };
    if prims.len() > 4 * PARALLEL_MIN {
        prims.par_chunks(PARALLEL_MIN).fold(blank, fill).reduce(blank, merge)
    } else {
        fill(blank(), prims)
    }
}

/// The bounds of the primitives' boxes and of their centroids, on several threads for many.
fn bounds_of(prims: &[Prim]) -> (Aabb, Aabb) {
    use rayon::prelude::*;
    let one = |(mut b, mut c): (Aabb, Aabb), chunk: &[Prim]| {
        for p in chunk {
            b = b.union(&p.b);
            c.extend(p.centroid());
        }
        (b, c)
    };
    let empty = || (Aabb::EMPTY, Aabb::EMPTY);
    if prims.len() > 4 * PARALLEL_MIN {
        prims
            .par_chunks(PARALLEL_MIN)
            .fold(empty, one)
            .reduce(empty, |x, y| (x.0.union(&y.0), x.1.union(&y.1)))
    } else {
        one(empty(), prims)
    }
}

#[inline]
fn bin_of(c: f32, lo: f32, k: f32) -> usize {
    let b = ((c - lo) * k) as isize;
    b.clamp(0, BINS as isize - 1) as usize
}

/// Moves the items for which `left` holds to the front; returns how many there are.
fn partition<T>(items: &mut [T], left: impl Fn(&T) -> bool) -> usize {
    let mut m = 0;
    for i in 0..items.len() {
        if left(&items[i]) {
            items.swap(i, m);
            m += 1;
        }
    }
    m
}
