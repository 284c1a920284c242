//! Geometry for coray: vectors, axis-aligned boxes, rays, affine transforms and the two
//! triangle tests the ray tracer is built on.
//!
//! Design choices:
//!
//! - Everything is `f32`, as in the thesis and on the co-processor wire. Transform products and
//!   inverses are computed in `f64` and rounded once, so chains of transforms do not drift.
//! - Transforms are named destination-from-source (`world_from_object`), so that products read
//!   left to right: `a_from_c = a_from_b * b_from_c`.
//! - Ray directions are never renormalised when a ray moves between spaces: the same `t` names
//!   the same point in world and in object space, so closest hits from different mesh instances
//!   compare directly.
//! - [`intersect_triangle`] is Moller-Trumbore (Moller and Trumbore 1997, the thesis's reference 32),
//!   written once in [`mt`], generic over the lane width (1, 8 or 16) and the arithmetic (exact
//!   `f32`, fused multiply-adds, the FPGA's [`narrow`] format), and used by every backend;
//!   [`triangle_box_overlap`] is the separating-axis test of Akenine-Moller (2001), used to
//!   insert a triangle into exactly the voxels it overlaps.
//!
//! ```
//! use coray_geom::{Vec3, Ray, Transform, intersect_triangle};
//! let world_from_object = Transform::translate(Vec3::new(0.0, 0.0, -5.0));
//! let ray = Ray::new(Vec3::ZERO, Vec3::new(0.0, 0.0, -1.0));
//! // Move the ray into object space and hit a triangle lying in the z = 0 plane there.
//! let r = world_from_object.inverse().unwrap().apply_ray(&ray);
//! let (a, b, c) = (Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
//! let hit = intersect_triangle(&r, a, b, c).unwrap();
//! assert!((hit.t - 5.0).abs() < 1e-5);
//! ```

mod aabb;
pub mod mt;
pub mod narrow;
mod transform;
mod triangle;
mod vec3;

pub use aabb::Aabb;
pub use transform::{Affine, Transform};
pub use triangle::{intersect_triangle, intersect_triangle_edges, triangle_box_overlap, TriHit, EDGE_EPS};
pub use vec3::Vec3;

/// A ray with a parametric interval: points `origin + t * dir` for `t` in `[tmin, tmax]`.
///
/// `dir` need not be unit length; `t` is measured in multiples of `dir`. Laid out as eight
/// `f32`s in this order (packets transpose sixteen at a time).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
    pub tmin: f32,
    pub tmax: f32,
}

impl Ray {
    /// A ray over `[0, inf)`.
    pub fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray { origin, dir, tmin: 0.0, tmax: f32::INFINITY }
    }

    /// A ray over `[tmin, tmax]`.
    pub fn with_interval(origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Ray {
        Ray { origin, dir, tmin, tmax }
    }

    /// The point at parameter `t`.
    #[inline]
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}
