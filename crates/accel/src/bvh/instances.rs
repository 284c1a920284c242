//! The instance-level BVH: a wide tree over mesh instances' world bounds, so a scene of many
//! instances pays for the instances a ray meets, not for empty scene voxels.

use super::build::{BuildParams, Bvh};
use super::quant::{QNode8, QuantBvh};
use super::store::Store;
use super::wide::{cull_limit, prefetch_bytes, walk_nodes, BoxRay, WideBvh, WideNode};
use coray_geom::{Aabb, Ray};

/// The tree over the instances, its nodes quantised ([`super::quant`]: 96 bytes a node where a
/// [`super::wide::WideNode`] takes 224). A leaf names a run of up to [`MAX_LEAF_INSTANCES`]
/// instances ([`leaf_payload`]). The tree a scene builds has one instance per leaf, named by
/// its index: each instance's own box is tested before a ray enters it. A compact tree
/// ([`InstanceBvh::build_grouped`], `coray bvh --compact`) makes each subtree of the binary
/// tree with up to [`COMPACT_LEAF`] instances one leaf, whose instances a ray that enters its
/// box visits in turn without a box test each, and names them as places in a leaf order kept
/// beside the nodes: about half the bytes per instance, for slower rays (the island at scale
/// 1, docs/benchmarks.md).
#[derive(Clone, Debug)]
pub struct InstanceBvh {
    pub tree: QuantBvh,
    /// The instances in leaf order, which a compact tree's runs index; `None` where runs name
    /// the instances themselves (one-instance leaves).
    pub leaves: Option<Store<u32>>,
    /// A small tree's nodes decoded ([`QNode8::decode`], the same planes), which its walks
    /// read instead: a scene of a few instances traces every ray through them, and decoding
    /// costs each ray's first box test its latency (up to [`DECODED_NODES`] nodes).
    pub decoded: Option<Vec<WideNode<8>>>,
    /// The binary tree over the instances, one per leaf (the plain wide tree was collapsed
    /// from it, a compact one from it coarsened), which the resumable walk ([`crate::walk`])
    /// steps through: dropped after the build (it is as large as the wide tree) and built
    /// again, the same tree, the first time a walk asks for it (for a compact tree too: the
    /// deferred tracer does not save its bytes).
    binary: std::sync::OnceLock<Bvh>,
    avx2: bool,
}

/// Bits of a leaf's payload that hold its instance count less one; the rest hold the run's
/// first instance (or place in the leaf order).
pub const LEAF_COUNT_BITS: u32 = 2;
/// The most instances a scene holds: a leaf's run starts below this.
pub const MAX_INSTANCES: usize = 1 << (31 - LEAF_COUNT_BITS);
/// The most instances a leaf names.
pub const MAX_LEAF_INSTANCES: u32 = 1 << LEAF_COUNT_BITS;
/// The largest subtree a compact tree makes one leaf of. On the island at scale 1 (AMD EPYC,
/// AVX2, 2 threads, docs/benchmarks.md): 11.2 bytes an instance with its leaf order against
/// 21.2, its camera and shadow rays traced 1.1 and 1.3 times slower and its render 1.1; 2
/// would take 16.9 bytes, 8 would take 7.8 and render about 1.35 times slower.
pub const COMPACT_LEAF: u32 = 4;
const _: () = assert!(COMPACT_LEAF <= MAX_LEAF_INSTANCES);

/// The leaf payload of the run of `count` instances from `first`.
#[inline]
pub fn leaf_payload(first: u32, count: u32) -> u32 {
    assert!(
        (1..=MAX_LEAF_INSTANCES).contains(&count) && (first as usize) < MAX_INSTANCES,
        "a leaf of {count} instances from {first} does not fit a payload"
    );
    first << LEAF_COUNT_BITS | (count - 1)
}

/// A leaf payload's run: its first instance (or place in the leaf order) and its count.
#[inline(always)]
pub fn leaf_run(payload: u32) -> (u32, u32) {
    let p = payload & !super::wide::LEAF_BIT;
    (p >> LEAF_COUNT_BITS, (p & (MAX_LEAF_INSTANCES - 1)) + 1)
}

/// The most nodes an instance BVH keeps decoded as well ([`InstanceBvh::decoded`]): 224 KB.
pub const DECODED_NODES: usize = 1024;

impl InstanceBvh {
    pub fn build(world_bounds: &[Aabb]) -> InstanceBvh {
        InstanceBvh::build_with(world_bounds.len(), |i| world_bounds[i])
    }

    /// The tree over the `n` boxes `world_bounds(0..n)`, one instance per leaf.
    pub fn build_with(n: usize, world_bounds: impl Fn(usize) -> Aabb + Sync) -> InstanceBvh {
        InstanceBvh::build_grouped(n, world_bounds, 1)
    }

    /// [`InstanceBvh::build_with`] with leaves of up to `group` instances (at most
    /// [`MAX_LEAF_INSTANCES`]): each subtree of the binary tree with that many or fewer, named
    /// through a leaf order where `group` is above 1.
    pub fn build_grouped(n: usize, world_bounds: impl Fn(usize) -> Aabb + Sync, group: u32) -> InstanceBvh {
        assert!((1..=MAX_LEAF_INSTANCES).contains(&group));
        let binary = Bvh::build_with(n, world_bounds, BuildParams::INSTANCES).coarsened(group);
        if group == 1 {
            let tree = WideBvh::collapse(&binary, |first, count| {
                debug_assert_eq!(count, 1);
                leaf_payload(binary.order[first as usize], 1)
            });
            return InstanceBvh::from_tree(QuantBvh::quantise(&tree), None);
        }
        let tree = WideBvh::collapse(&binary, leaf_payload);
        InstanceBvh::from_tree(QuantBvh::quantise(&tree), Some(binary.order.into()))
    }

    /// The instance BVH of a tree (built, or mapped from a stored file) whose leaves index
    /// `leaves` (`None`: the instances themselves).
    pub(crate) fn from_tree(tree: QuantBvh, leaves: Option<Store<u32>>) -> InstanceBvh {
        #[cfg(target_arch = "x86_64")]
        let avx2 = crate::bvh::wide::avx2_level();
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        let decoded =
            (tree.nodes.len() <= DECODED_NODES).then(|| tree.nodes.iter().map(QNode8::decode).collect());
        InstanceBvh { tree, leaves, decoded, binary: std::sync::OnceLock::new(), avx2 }
    }

    /// The instance a run's `j` names: place `j` of the leaf order, or instance `j` itself.
    #[inline(always)]
    pub fn instance_at(&self, j: u32) -> u32 {
        match &self.leaves {
            Some(order) => order[j as usize],
            None => j,
        }
    }

    /// The instances a leaf's payload names, in its order.
    #[inline(always)]
    pub fn leaf_instances(&self, payload: u32) -> impl Iterator<Item = u32> + '_ {
        let (first, count) = leaf_run(payload);
        (first..first + count).map(|j| self.instance_at(j))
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

    /// Bytes of the tree and its leaf order (held, or mapped where [`InstanceBvh::is_stored`]),
    /// and of its decoded nodes where it keeps them.
    pub fn bytes(&self) -> usize {
        use std::mem::size_of_val;
        let leaves = self.leaves.as_ref().map_or(0, |l| size_of_val(&l[..]));
        self.tree.bytes() + leaves + self.decoded.as_ref().map_or(0, |d| size_of_val(&d[..]))
    }

    /// Bytes held for the binary tree, where a walk has built it.
    pub fn binary_bytes(&self) -> usize {
        use std::mem::size_of_val;
        self.binary.get().map_or(0, |b| size_of_val(&b.nodes[..]) + size_of_val(&b.order[..]))
    }

    /// Walks the instances whose leaves' boxes the ray enters within `[ray.tmin, tmax]`,
    /// nearest box first (a compact tree's leaf's instances in its order).
    /// `visit(instance, entry, &mut tmax)`, given where the ray enters the leaf's box (the
    /// instance's, in a plain tree), may lower `tmax` (a closer hit was found), which culls
    /// boxes beyond it, and returns `true` to stop the walk.
    pub fn walk(&self, ray: &Ray, tmax: f32, mut visit: impl FnMut(u32, f32, &mut f32) -> bool) {
        if self.tree.nodes.is_empty() {
            // One leaf (or none): its instances visited without a box test, as `walk` would,
            // but without preparing the ray for box tests first.
            let (root, mut tmax) = (self.tree.root_leaf, tmax);
            if root != super::wide::EMPTY {
                self.visit_leaf(root, f32::NEG_INFINITY, &mut tmax, &mut visit);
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
            return self.walk_with(d, tmax, |node, t, tn| br.test(node, t, tn), visit);
        }
        self.walk_with(&self.tree.nodes, tmax, |node, t, tn| br.test(&node.decode(), t, tn), visit)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
    unsafe fn walk_avx2(&self, ray: &Ray, tmax: f32, visit: impl FnMut(u32, f32, &mut f32) -> bool) {
        let br = BoxRay::new(ray);
        if let Some(d) = &self.decoded {
            let boxes = |node: &WideNode<8>, t, tn: &mut [f32; 8]| super::wide::box8_avx2!(&br, node, t, tn);
            return self.walk_with(d, tmax, boxes, visit);
        }
        let boxes = |node: &QNode8, t, tn: &mut [f32; 8]| super::quant::qbox8_avx2!(&br, node, t, tn);
        self.walk_with(&self.tree.nodes, tmax, boxes, visit)
    }

    /// [`walk_nodes`] over `nodes` (this tree's, quantised or decoded) with the instance
    /// visitor, each leaf's instances in turn (all at the leaf box's entry): the cull limit
    /// follows the `tmax` it lowers.
    #[inline(always)]
    fn walk_with<T: super::wide::Children>(
        &self,
        nodes: &[T],
        mut tmax: f32,
        boxes: impl FnMut(&T, f32, &mut [f32; 8]) -> u32,
        mut visit: impl FnMut(u32, f32, &mut f32) -> bool,
    ) {
        walk_nodes(
            nodes.len(),
            self.tree.root_leaf,
            |i| &nodes[i as usize],
            |i| {
                if let Some(n) = nodes.get(i as usize) {
                    prefetch_bytes(n as *const T as *const u8, size_of::<T>());
                }
            },
            false,
            cull_limit(tmax),
            boxes,
            |leaf, entry, cull| {
                let stop = self.visit_leaf(leaf, entry, &mut tmax, &mut visit);
                *cull = cull_limit(tmax);
                stop
            },
            |_| {},
        )
    }

    /// `visit` of each instance the leaf `payload` names, in turn, all at the leaf box's
    /// `entry`, until one returns `true` (and so does this).
    #[inline(always)]
    fn visit_leaf(
        &self,
        payload: u32,
        entry: f32,
        tmax: &mut f32,
        visit: &mut impl FnMut(u32, f32, &mut f32) -> bool,
    ) -> bool {
        self.leaf_instances(payload).any(|ii| visit(ii, entry, tmax))
    }
}
