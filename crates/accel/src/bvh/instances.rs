//! The instance-level BVH: a wide tree over mesh instances' world bounds, so a scene of many
//! instances pays for the instances a ray meets, not for empty scene voxels.

use super::build::{BuildParams, Bvh};
use super::quant::{QNode8, QuantBvh};
use super::wide::{cull_limit, prefetch_bytes, walk_nodes, BoxRay, WideBvh, WideNode};
use coray_geom::{Aabb, Ray};

/// The tree over the instances (one per leaf), its nodes quantised ([`super::quant`]: 96
/// bytes a node where a [`super::wide::WideNode`] takes 224; the island at scale 1 holds 2.4
/// million).
#[derive(Clone, Debug)]
pub struct InstanceBvh {
    pub tree: QuantBvh,
    /// A small tree's nodes decoded ([`QNode8::decode`], the same planes), which its walks
    /// read instead: a scene of a few instances traces every ray through them, and decoding
    /// costs each ray's first box test its latency (up to [`DECODED_NODES`] nodes).
    pub decoded: Option<Vec<WideNode<8>>>,
    /// The binary tree the wide one was collapsed from, which the resumable walk
    /// ([`crate::walk`]) steps through: dropped after the build (it is as large as the wide tree
    /// size) and built again, the same tree, the first time a walk asks for it.
    binary: std::sync::OnceLock<Bvh>,
    avx2: bool,
}

/// The most nodes an instance BVH keeps decoded as well ([`InstanceBvh::decoded`]): 224 KB.
pub const DECODED_NODES: usize = 1024;

impl InstanceBvh {
    pub fn build(world_bounds: &[Aabb]) -> InstanceBvh {
        InstanceBvh::build_with(world_bounds.len(), |i| world_bounds[i])
    }

    /// The tree over the `n` boxes `world_bounds(0..n)`.
    pub fn build_with(n: usize, world_bounds: impl Fn(usize) -> Aabb + Sync) -> InstanceBvh {
        let binary = Bvh::build_with(n, world_bounds, BuildParams::INSTANCES);
        let tree = WideBvh::collapse(&binary, |first, count| {
            debug_assert_eq!(count, 1);
            binary.order[first as usize]
        });
        InstanceBvh::from_tree(QuantBvh::quantise(&tree))
    }

    /// The instance BVH of a tree (built, or mapped from a stored file).
    pub(crate) fn from_tree(tree: QuantBvh) -> InstanceBvh {
        #[cfg(target_arch = "x86_64")]
        let avx2 = crate::bvh::wide::avx2_level();
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        let decoded =
            (tree.nodes.len() <= DECODED_NODES).then(|| tree.nodes.iter().map(QNode8::decode).collect());
        InstanceBvh { tree, decoded, binary: std::sync::OnceLock::new(), avx2 }
    }

    /// Whether the tree was mapped from a stored file.
    pub fn is_stored(&self) -> bool {
        self.tree.nodes.is_mapped()
    }

    /// The binary tree over the same `n` boxes (`world_bounds` gives them again where it has to
    /// be rebuilt).
    pub fn binary(&self, n: usize, world_bounds: impl Fn(usize) -> Aabb + Sync) -> &Bvh {
        self.binary.get_or_init(|| Bvh::build_with(n, world_bounds, BuildParams::INSTANCES))
    }

    /// Bytes of the tree (held, or mapped where [`InstanceBvh::is_stored`]), and of its decoded
    /// nodes where it keeps them.
    pub fn bytes(&self) -> usize {
        self.tree.bytes() + self.decoded.as_ref().map_or(0, |d| std::mem::size_of_val(&d[..]))
    }

    /// Bytes held for the binary tree, where a walk has built it.
    pub fn binary_bytes(&self) -> usize {
        use std::mem::size_of_val;
        self.binary.get().map_or(0, |b| size_of_val(&b.nodes[..]) + size_of_val(&b.order[..]))
    }

    /// Walks the instances whose boxes the ray enters within `[ray.tmin, tmax]`, nearest box
    /// first. `visit(instance, entry, &mut tmax)`, given where the ray enters the instance's
    /// box, may lower `tmax` (a closer hit was found), which culls boxes beyond it, and returns
    /// `true` to stop the walk.
    pub fn walk(&self, ray: &Ray, tmax: f32, mut visit: impl FnMut(u32, f32, &mut f32) -> bool) {
        if self.tree.nodes.is_empty() {
            // One instance (or none): visited without a box test, as `walk` would, but without
            // preparing the ray for box tests first.
            let (root, mut tmax) = (self.tree.root_leaf, tmax);
            if root != super::wide::EMPTY {
                visit(root & !super::wide::LEAF_BIT, f32::NEG_INFINITY, &mut tmax);
            }
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is only set where the processor has AVX2.
            return unsafe { self.walk_avx2(ray, tmax, visit) };
        }
        let br = BoxRay::new(ray);
        if let Some(d) = &self.decoded {
            return walk_with(d, self.tree.root_leaf, tmax, |node, t, tn| br.test(node, t, tn), visit);
        }
        walk_with(
            &self.tree.nodes,
            self.tree.root_leaf,
            tmax,
            |node, t, tn| br.test(&node.decode(), t, tn),
            visit,
        )
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
    unsafe fn walk_avx2(&self, ray: &Ray, tmax: f32, visit: impl FnMut(u32, f32, &mut f32) -> bool) {
        let br = BoxRay::new(ray);
        if let Some(d) = &self.decoded {
            let boxes = |node: &WideNode<8>, t, tn: &mut [f32; 8]| super::wide::box8_avx2!(&br, node, t, tn);
            return walk_with(d, self.tree.root_leaf, tmax, boxes, visit);
        }
        let boxes = |node: &QNode8, t, tn: &mut [f32; 8]| super::quant::qbox8_avx2!(&br, node, t, tn);
        walk_with(&self.tree.nodes, self.tree.root_leaf, tmax, boxes, visit)
    }
}

/// [`walk_nodes`] over `nodes` (quantised or decoded) with the instance visitor: the cull limit
/// follows the `tmax` it lowers.
#[inline(always)]
fn walk_with<T: super::wide::Children>(
    nodes: &[T],
    root_leaf: u32,
    mut tmax: f32,
    boxes: impl FnMut(&T, f32, &mut [f32; 8]) -> u32,
    mut visit: impl FnMut(u32, f32, &mut f32) -> bool,
) {
    walk_nodes(
        nodes.len(),
        root_leaf,
        |i| &nodes[i as usize],
        |i| {
            if let Some(n) = nodes.get(i as usize) {
                prefetch_bytes(n as *const T as *const u8, size_of::<T>());
            }
        },
        false,
        cull_limit(tmax),
        boxes,
        |inst, entry, cull| {
            let stop = visit(inst, entry, &mut tmax);
            *cull = cull_limit(tmax);
            stop
        },
        |_| {},
    )
}
