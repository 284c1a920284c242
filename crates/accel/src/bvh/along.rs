//! The next box along a ray, without a traversal stack kept between calls: how a walk that is
//! parked between requests (the deferred tracer's) goes through a binary BVH over boxes
//! (a mesh's treelets, a scene's instances), one box at a time in (entry distance, index)
//! order. Since every box holds every hit Moller-Trumbore accepts in it, and boxes are skipped
//! only beyond the cull limit of the closest hit so far ([`super::wide::cull_limit`]), the
//! closest hit is the one the direct tracers find.

use super::build::{Bvh, MAX_DEPTH};
use super::wide::{BoxRay, FAR_SCALE};
use coray_geom::{Aabb, Ray};

impl Bvh {
    /// The box the ray enters next: the least `(entry distance, index)` above `after` (the
    /// last one it was given; `None` at first) among the boxes it enters within
    /// `[ray.tmin, limit]`. `box_of(k)` is box `k` of the list the tree was built over.
    pub fn next_along(
        &self,
        ray: &Ray,
        box_of: impl Fn(u32) -> Aabb,
        after: Option<(f32, u32)>,
        limit: f32,
    ) -> Option<(f32, u32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let br = BoxRay::new(ray);
        let after_t = after.map_or(f32::NEG_INFINITY, |a| a.0);
        let beyond = |key: (f32, u32)| after.is_none_or(|a| key.0 > a.0 || (key.0 == a.0 && key.1 > a.1));
        // A box's entry is at most that of any box inside it and its exit at least theirs (the
        // slab arithmetic is monotonic in the planes), so a node entered beyond `limit`, left
        // before the last box's entry, or entered after the best candidate so far holds no
        // better box.
        let wanted = |tn: f32, tf: f32| tn <= tf.min(limit) && tf >= after_t;
        let mut best: Option<(f32, u32)> = None;
        let mut stack = [(0u32, 0f32); 2 * MAX_DEPTH + 2];
        let root = self.nodes[0].bounds();
        let (tn, tf) = slab(&br, &root);
        if !wanted(tn, tf) {
            return None;
        }
        stack[0] = (0, tn);
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let (ni, tn) = stack[sp];
            if best.is_some_and(|b| tn > b.0) {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.is_leaf() {
                // Built with leaves of one box (`BuildParams::INSTANCES`), a leaf's box is its
                // one box's.
                for &k in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    let tn = if node.count == 1 { tn } else { slab(&br, &box_of(k)).0 };
                    let key = (tn, k);
                    if beyond(key) && best.is_none_or(|b| key < b) {
                        best = Some(key);
                    }
                }
                continue;
            }
            // Both children, the nearer on top.
            let c = node.first;
            let (a, b) = (self.nodes[c as usize].bounds(), self.nodes[c as usize + 1].bounds());
            let (ta, tb) = (slab(&br, &a), slab(&br, &b));
            let mut kids = [(c, ta), (c + 1, tb)];
            if tb.0 > ta.0 {
                kids.swap(0, 1);
            }
            for (k, (tn, tf)) in kids {
                if wanted(tn, tf) {
                    stack[sp] = (k, tn);
                    sp += 1;
                }
            }
        }
        best
    }
}

/// Entry and (conservatively scaled) exit distances of a box, by the arithmetic of
/// [`BoxRay::test`].
#[inline]
fn slab(br: &BoxRay, b: &Aabb) -> (f32, f32) {
    let plane = |a: usize, row: usize| if row & 1 == 0 { b.min[a] } else { b.max[a] };
    let t = |a: usize, row: usize| (plane(a, row) - br.o[a]) * br.inv[a];
    let tn = t(0, br.near[0]).max(t(1, br.near[1])).max(t(2, br.near[2]).max(br.tmin));
    let tf = t(0, br.far[0]).min(t(1, br.far[1])).min(t(2, br.far[2])) * FAR_SCALE;
    (tn, tf)
}
