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

enum Tmp {
    Leaf { bounds: Aabb, first: u32, count: u32 },
    Inner { bounds: Aabb, kids: Box<[Tmp; 2]> },
}

impl Tmp {
    fn bounds(&self) -> Aabb {
        match self {
            Tmp::Leaf { bounds, .. } | Tmp::Inner { bounds, .. } => *bounds,
        }
    }

    fn node_count(&self) -> usize {
        match self {
            Tmp::Leaf { .. } => 1,
            Tmp::Inner { kids, .. } => 1 + kids[0].node_count() + kids[1].node_count(),
        }
    }
}

fn leaf_cost(n: usize, block: usize) -> f32 {
    n.div_ceil(block) as f32
}

fn usable(b: &Aabb) -> bool {
    b.min.is_finite() && b.max.is_finite() && b.min.x <= b.max.x && b.min.y <= b.max.y && b.min.z <= b.max.z
}

impl Bvh {
    /// Builds the tree over `boxes`.
    pub fn build(boxes: &[Aabb], params: BuildParams) -> Bvh {
        assert!(params.block >= 1 && params.max_leaf >= 1);
        // The primitives with their boxes, partitioned in place as the tree is built, so that
        // each pass reads them in order (indices into `boxes` would miss the cache at every
        // primitive: ten million instances took 40 s instead of a few).
        let mut prims: Vec<Prim> = (0..boxes.len() as u32)
            .filter(|&i| usable(&boxes[i as usize]))
            .map(|i| Prim { b: boxes[i as usize], idx: i })
            .collect();
        if prims.is_empty() {
            return Bvh::default();
        }
        let ctx = Ctx { params };
        let root = ctx.build(&mut prims, 0, 0);
        let order: Vec<u32> = prims.iter().map(|p| p.idx).collect();
        drop(prims);
        let mut nodes = Vec::with_capacity(root.node_count());
        nodes.push(BvhNode { min: [0.0; 3], first: 0, max: [0.0; 3], count: 0 });
        flatten(&root, 0, &mut nodes);
        Bvh { nodes, order }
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

fn contains(outer: &Aabb, inner: &Aabb) -> bool {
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
    /// Builds the subtree over `prims`, which start at index `offset` of the final order.
    fn build(&self, prims: &mut [Prim], offset: usize, depth: usize) -> Tmp {
        let n = prims.len();
        let (bounds, cb) = bounds_of(prims);
        let leaf = || Tmp::Leaf { bounds, first: offset as u32, count: n as u32 };
        let p = self.params;
        if n <= 1 {
            return leaf();
        }
        let mid = if depth < SAH_DEPTH {
            match self.sah_split(prims, &bounds, &cb) {
                Some((cost, axis, bin)) => {
                    if cost >= leaf_cost(n, p.block) && n <= p.max_leaf {
                        return leaf();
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
                None if n <= p.max_leaf => return leaf(),
                None => n / 2,
            }
        } else if n <= p.max_leaf {
            return leaf();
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
        let (l, r) = prims.split_at_mut(mid);
        let (a, b) = if n > PARALLEL_MIN {
            rayon::join(|| self.build(l, offset, depth + 1), || self.build(r, offset + mid, depth + 1))
        } else {
            (self.build(l, offset, depth + 1), self.build(r, offset + mid, depth + 1))
        };
        Tmp::Inner { bounds, kids: Box::new([a, b]) }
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

fn flatten(t: &Tmp, at: usize, nodes: &mut Vec<BvhNode>) {
    let b = t.bounds();
    let (min, max) = (b.min.to_array(), b.max.to_array());
    match t {
        Tmp::Leaf { first, count, .. } => nodes[at] = BvhNode { min, first: *first, max, count: *count },
        Tmp::Inner { kids, .. } => {
            let c = nodes.len();
            nodes[at] = BvhNode { min, first: c as u32, max, count: 0 };
            let blank = nodes[at];
            nodes.push(blank);
            nodes.push(blank);
            flatten(&kids[0], c, nodes);
            flatten(&kids[1], c + 1, nodes);
        }
    }
}
