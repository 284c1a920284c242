use crate::{mt, Aabb, Ray, Vec3};

/// A ray-triangle hit: the ray parameter and the barycentric coordinates of the hit point
/// (`p = (1 - u - v) a + u b + v c`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
}

/// How far outside a triangle's edges (in barycentric units, so independent of the
/// triangle's size) a hit is still accepted. Moller-Trumbore in `f32` is not watertight: a ray
/// through the shared edge of two triangles can be rejected by both after rounding, leaving
/// pinholes in surfaces (seen on transformed instances). Accepting `u, v >= -EDGE_EPS` and
/// `u + v <= 1 + EDGE_EPS` closes them at the cost of a sliver of overlap.
pub const EDGE_EPS: f32 = 1e-6;

/// Moller-Trumbore ray-triangle intersection, two-sided, accepting hits with
/// `ray.tmin <= t <= ray.tmax` and barycentrics within [`EDGE_EPS`] of the triangle.
/// Degenerate triangles and rays never hit.
///
/// This exact sequence of operations ([`mt::moller_trumbore`] in `f32` lanes) is the reference
/// every backend must match.
#[inline]
pub fn intersect_triangle(ray: &Ray, a: Vec3, b: Vec3, c: Vec3) -> Option<TriHit> {
    intersect_triangle_edges(ray, a, b - a, c - a)
}

/// [`intersect_triangle`] for a triangle given as its first corner and its two edges
/// `e1 = b - a`, `e2 = c - a` (computed in `f32` exactly as `intersect_triangle` computes them, so
/// the two agree to the bit). Structures that store triangles this way (the BVH leaves) call it.
#[inline]
pub fn intersect_triangle_edges(ray: &Ray, a: Vec3, e1: Vec3, e2: Vec3) -> Option<TriHit> {
    let v = |x: Vec3| [x.x, x.y, x.z];
    let (o, d, tmin, tmax) = (v(ray.origin), v(ray.dir), ray.tmin, ray.tmax);
    // SAFETY: `f32` lanes need no processor features.
    let c =
        unsafe { mt::moller_trumbore_in::<f32, mt::Scalar>(&o, &d, &v(a), &v(e1), &v(e2), tmin, tmax, 1) }?;
    c.ok.then_some(TriHit { t: c.t, u: c.u, v: c.v })
}

/// Whether the closed triangle `abc` and the closed box overlap: the separating-axis test of
/// Akenine-Moller, "Fast 3D triangle-box overlap testing" (2001). The 13 axes are the box
/// normals, the triangle normal and the nine edge cross products. Degenerate (zero-area)
/// triangles are handled: their normal axis is skipped, the edge axes still separate.
pub fn triangle_box_overlap(bx: &Aabb, a: Vec3, b: Vec3, c: Vec3) -> bool {
    let center = bx.center();
    let h = bx.extent() * 0.5;
    let v = [a - center, b - center, c - center];
    // Box normals: bounding-box overlap.
    for ax in 0..3 {
        let mn = v[0][ax].min(v[1][ax]).min(v[2][ax]);
        let mx = v[0][ax].max(v[1][ax]).max(v[2][ax]);
        if mn > h[ax] || mx < -h[ax] {
            return false;
        }
    }
    let e = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
    // The nine cross-product axes: unit box axis x edge.
    let units = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 0.0, 1.0)];
    for u in units {
        for ed in e {
            let axis = u.cross(ed);
            if axis == Vec3::ZERO {
                continue;
            }
            let p0 = v[0].dot(axis);
            let p1 = v[1].dot(axis);
            let p2 = v[2].dot(axis);
            let r = h.x * axis.x.abs() + h.y * axis.y.abs() + h.z * axis.z.abs();
            if p0.min(p1).min(p2) > r || p0.max(p1).max(p2) < -r {
                return false;
            }
        }
    }
    // Triangle normal: plane-box overlap.
    let n = e[0].cross(e[1]);
    if n != Vec3::ZERO {
        let d = n.dot(v[0]);
        let r = h.x * n.x.abs() + h.y * n.y.abs() + h.z * n.z.abs();
        if d.abs() > r {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moller_trumbore_basic() {
        let (a, b, c) = (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
        let r = Ray::new(Vec3::new(0.25, 0.25, 1.0), Vec3::new(0.0, 0.0, -2.0));
        let h = intersect_triangle(&r, a, b, c).unwrap();
        assert!((h.t - 0.5).abs() < 1e-6 && (h.u - 0.25).abs() < 1e-6 && (h.v - 0.25).abs() < 1e-6);
        // Back side hits too.
        let back = Ray::new(Vec3::new(0.25, 0.25, -1.0), Vec3::new(0.0, 0.0, 1.0));
        assert!(intersect_triangle(&back, a, b, c).is_some());
        // Outside the triangle, behind the origin, parallel, degenerate, NaN.
        assert!(intersect_triangle(&Ray::new(Vec3::new(0.8, 0.8, 1.0), Vec3::new(0.0, 0.0, -1.0)), a, b, c)
            .is_none());
        assert!(intersect_triangle(&Ray::new(Vec3::new(0.2, 0.2, 1.0), Vec3::new(0.0, 0.0, 1.0)), a, b, c)
            .is_none());
        assert!(intersect_triangle(&Ray::new(Vec3::new(0.2, 0.2, 1.0), Vec3::new(1.0, 0.0, 0.0)), a, b, c)
            .is_none());
        assert!(intersect_triangle(&r, a, b, b).is_none());
        assert!(intersect_triangle(&r, a, b, Vec3::new(f32::NAN, 0.0, 0.0)).is_none());
    }

    #[test]
    fn tri_box_exact_not_bbox() {
        let bx = Aabb::new(Vec3::ZERO, Vec3::ONE);
        let overlaps = |a: [f32; 3], b: [f32; 3], c: [f32; 3]| {
            triangle_box_overlap(&bx, Vec3::from(a), Vec3::from(b), Vec3::from(c))
        };
        // A diagonal triangle whose bounding box covers the unit box corner, but which passes
        // beside it.
        assert!(!overlaps([1.5, -0.6, 0.5], [2.6, 0.5, 0.5], [2.0, -0.5, 0.6]));
        // Through the middle.
        assert!(overlaps([-1.0, 0.5, -1.0], [2.0, 0.5, -1.0], [0.5, 0.5, 3.0]));
        // Touching a face counts.
        assert!(overlaps([1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 1.0, 0.0]));
        // Plane misses the box although the bounding boxes overlap.
        assert!(!overlaps([3.5, 0.0, 0.0], [0.0, 3.5, 0.0], [0.0, 0.0, 3.5]));
        assert!(overlaps([2.9, 0.0, 0.0], [0.0, 2.9, 0.0], [0.0, 0.0, 2.9]));
        // Degenerate triangle (a segment) crossing the box.
        assert!(overlaps([-1.0, 0.5, 0.5], [2.0, 0.5, 0.5], [2.0, 0.5, 0.5]));
    }

    /// Compare with a sampling reference: a triangle that overlaps the box must have a sample
    /// point inside it (up to sampling density), and a sampled point inside means overlap.
    #[test]
    fn tri_box_agrees_with_sampling() {
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 33) as f32) / (1u64 << 31) as f32 * 3.0 - 1.0
        };
        let bx = Aabb::new(Vec3::ZERO, Vec3::ONE);
        for _ in 0..2000 {
            let a = Vec3::new(rnd(), rnd(), rnd());
            let b = Vec3::new(rnd(), rnd(), rnd());
            let c = Vec3::new(rnd(), rnd(), rnd());
            let exact = triangle_box_overlap(&bx, a, b, c);
            let n = 60;
            let mut sampled = false;
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
                    let p = a * (1.0 - u - v) + b * u + c * v;
                    if p.x >= 0.0 && p.x <= 1.0 && p.y >= 0.0 && p.y <= 1.0 && p.z >= 0.0 && p.z <= 1.0 {
                        sampled = true;
                    }
                }
            }
            if sampled {
                assert!(exact, "sampled point inside but SAT says no overlap: {a:?} {b:?} {c:?}");
            }
            if exact && !sampled {
                // Must be a near miss of the sampling: the triangle then overlaps a slightly
                // larger box under sampling.
                let big = bx.expanded(0.1);
                let mut near = false;
                for i in 0..=n {
                    for j in 0..=(n - i) {
                        let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
                        let p = a * (1.0 - u - v) + b * u + c * v;
                        if p.x >= big.min.x
                            && p.x <= big.max.x
                            && p.y >= big.min.y
                            && p.y <= big.max.y
                            && p.z >= big.min.z
                            && p.z <= big.max.z
                        {
                            near = true;
                        }
                    }
                }
                assert!(near, "SAT overlap far from any sample: {a:?} {b:?} {c:?}");
            }
        }
    }
}
