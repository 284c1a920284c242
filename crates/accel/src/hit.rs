//! A ray's closest hit and the rule that orders hits: the one place where "closest" is defined.
//!
//! Every tracer and every co-processor keeps the least hit under [`Hit::precedes`] (by `t`,
//! then instance, then source triangle), so the hit a ray gets does not depend on the order in
//! which triangles, voxels, treelets or instances are visited, nor on a triangle being tested
//! twice. That is why the direct tracer, the deferred tracer and every exact backend give the
//! same image bit for bit. The SIMD leaf tests apply the same order lane by lane, and the GPU's
//! shaders restate it in WGSL (crates/gpu, checked against these tracers by its tests).
//!
//! Where a hit lies is defined once too: Moller-Trumbore puts some hits, through rounding,
//! before their triangle's box (slivers, grazing rays, far away), and such a hit counts where
//! the ray enters its triangle's own box ([`intersect_own`], `bvh::wide::own_t`). The BVH
//! leaves, the grids' voxels, the treelets and the co-processors' answers (checked as they
//! come back, [`crate::walk::Walk::offer`]) all place a hit so, whatever box they met its
//! triangle in. (A grid can still miss a moved hit that lies in voxels its triangle does not
//! overlap: see `bvh::wide::own_t`.)

use crate::bvh::wide::{own_t, BoxRay};
use coray_geom::{intersect_triangle_edges, Ray, TriHit, Vec3};

/// Moller-Trumbore's hit of `ray` on the triangle `abc`, at the distance it counts at
/// (`bvh::wide::own_t`) if that is within the ray's interval: the test of the grids, the
/// treelets, the check of a co-processor's answer and the brute-force reference.
#[inline]
pub fn intersect_own(ray: &Ray, a: Vec3, b: Vec3, c: Vec3) -> Option<TriHit> {
    let (e1, e2) = (b - a, c - a);
    let h = intersect_triangle_edges(ray, a, e1, e2)?;
    let t = own_t(&BoxRay::new(ray), h.t, a.to_array(), e1.to_array(), e2.to_array())?;
    (t <= ray.tmax).then_some(TriHit { t, ..h })
}

/// A ray's closest hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub instance: u32,
    /// Where the structure that found the hit keeps its triangle, for shading: the index of
    /// a stored copy among the mesh blob's triangles (grids, batches, co-processors), or, with
    /// [`IN_BLOCKS`] set, the triangle's place in the mesh BVH's blocks (`block * 8 + lane`).
    /// So it depends on the structure (and the BVH's width and build) where the rest of the hit
    /// does not: compare hits across structures without it.
    pub stored: u32,
    /// The source triangle id (the mesh's id of the triangle `stored` names).
    pub prim: u32,
}

/// The bit of [`Hit::stored`] that says the rest is a place in the mesh BVH's triangle blocks
/// (`block * 8 + lane`) rather than an index into the blob: a mesh BVH keeps no blob indices,
/// its blocks hold the corner and edges the face normal is made of. Both fit below it: a blob
/// holds under 2^32 / 3 stored triangles (its vertex count is a `u32`), a tree under 2^26
/// blocks (its leaf references).
pub const IN_BLOCKS: u32 = 1 << 31;

impl Hit {
    /// The order that makes "closest" a total order: by `t`, then by instance, then by source
    /// triangle. The closest hit is the least hit under it, so it does not depend on the order
    /// in which triangles are tested, nor on a triangle being tested twice: the direct and the
    /// deferred tracers, and every co-processor, find the same hit.
    #[inline]
    pub fn precedes(&self, other: &Hit) -> bool {
        (self.t, self.instance, self.prim) < (other.t, other.instance, other.prim)
    }

    /// Whether this hit is closer than `best` (or there is none yet): [`Hit::precedes`] as the
    /// test every tracer keeps its best hit with.
    #[inline]
    pub fn beats(&self, best: Option<Hit>) -> bool {
        best.is_none_or(|b| self.precedes(&b))
    }
}

/// Whether a hit `(t, triangle)` within one mesh instance (or one batch of triangles, numbered
/// in source-id order) replaces the best so far: the [`Hit::precedes`] order restricted to one
/// instance.
#[inline]
pub fn replaces(t: f32, prim: u32, best: Option<(f32, u32)>) -> bool {
    match best {
        None => true,
        Some((bt, bp)) => t < bt || (t == bt && prim < bp),
    }
}

/// Whether a ray can be traced at all: finite origin and direction, an interval that is not NaN.
/// Any other ray hits nothing, in every tracer.
#[inline]
pub fn ray_is_valid(ray: &Ray) -> bool {
    ray.origin.is_finite() && ray.dir.is_finite() && !ray.tmin.is_nan() && !ray.tmax.is_nan()
}
