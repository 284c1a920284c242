//! The instance-level BVH: a wide tree over mesh instances' world bounds, so a scene of many
//! instances pays for the instances a ray meets, not for empty scene voxels.

use super::build::{BuildParams, Bvh};
use super::wide::{cull_limit, push_sorted, BoxRay, Stack, WideBvh, EMPTY, LEAF_BIT};
use coray_geom::{Aabb, Ray};

/// The tree over the instances (one per leaf).
#[derive(Clone, Debug)]
pub struct InstanceBvh {
    pub tree: WideBvh<8>,
    pub binary: Bvh,
    avx2: bool,
}

impl InstanceBvh {
    pub fn build(world_bounds: &[Aabb]) -> InstanceBvh {
        let binary = Bvh::build(world_bounds, BuildParams::INSTANCES);
        let tree = WideBvh::collapse(&binary, |first, count| {
            debug_assert_eq!(count, 1);
            binary.order[first as usize]
        });
        #[cfg(target_arch = "x86_64")]
        let avx2 = crate::bvh::wide::avx2_level();
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        InstanceBvh { tree, binary, avx2 }
    }

    /// Walks the instances whose boxes the ray enters within `[ray.tmin, tmax]`, nearest box
    /// first. `visit(instance, &mut tmax)` may lower `tmax` (a closer hit was found), which culls
    /// boxes beyond it, and returns `true` to stop the walk.
    pub fn walk(&self, ray: &Ray, tmax: f32, visit: impl FnMut(u32, &mut f32) -> bool) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is only set where the processor has AVX2.
            return unsafe { self.walk_avx2(ray, tmax, visit) };
        }
        walk_body!(self, ray, tmax, visit, |br, node, t, tn| br.test(node, t, tn))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
    unsafe fn walk_avx2(&self, ray: &Ray, tmax: f32, visit: impl FnMut(u32, &mut f32) -> bool) {
        walk_body!(self, ray, tmax, visit, |br, node, t, tn| super::wide::box8_avx2!(br, node, t, tn))
    }
}

/// The walk's loop, expanded once per target (see the `box8_avx2!` macro).
macro_rules! walk_body {
    ($self:expr, $ray:expr, $tmax:expr, $visit:expr, |$br:ident, $node:ident, $t:ident, $tn:ident| $test:expr) => {{
        let tree = &$self.tree;
        let mut visit = $visit;
        let mut tmax: f32 = $tmax;
        let br = BoxRay::new($ray);
        let mut stack = Stack::new();
        let mut cur = if tree.nodes.is_empty() { tree.root_leaf } else { 0 };
        let mut tn = [0f32; 8];
        loop {
            if cur == EMPTY {
                return;
            }
            if cur & LEAF_BIT == 0 {
                let node = &tree.nodes[cur as usize];
                let mask = {
                    let ($br, $node, $t, $tn) = (&br, node, cull_limit(tmax), &mut tn);
                    $test
                };
                match mask.count_ones() {
                    0 => {}
                    1 => {
                        cur = node.child[mask.trailing_zeros() as usize];
                        continue;
                    }
                    _ => {
                        cur = push_sorted(node, mask, &tn, &mut stack);
                        continue;
                    }
                }
            } else if visit(cur & !LEAF_BIT, &mut tmax) {
                return;
            }
            loop {
                let Some((c, t)) = stack.pop() else { return };
                if t <= cull_limit(tmax) {
                    cur = c;
                    break;
                }
            }
        }
    }};
}
use walk_body;
