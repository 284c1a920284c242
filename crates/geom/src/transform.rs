use crate::{Aabb, Ray, Vec3};
use std::ops::Mul;

/// An affine transform of 3-space: a 4x4 matrix whose last row is `0 0 0 1`.
///
/// The matrix is kept in `f64` (products and inverses are exact to `f64` rounding) and in
/// `f32` for applying it to points, directions and rays. Name values destination-from-source:
/// `world_from_object.apply_point(p_object)` is a world-space point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    m: [[f64; 4]; 3],
    f: Affine,
}

/// The `f32` half of a [`Transform`]: the top three rows of its matrix, which is all that
/// applying it takes (48 bytes, as a scene keeps one per instance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine {
    pub rows: [[f32; 4]; 3],
}

impl Affine {
    #[inline]
    pub fn apply_point(&self, p: Vec3) -> Vec3 {
        let f = &self.rows;
        Vec3::new(
            f[0][0] * p.x + f[0][1] * p.y + f[0][2] * p.z + f[0][3],
            f[1][0] * p.x + f[1][1] * p.y + f[1][2] * p.z + f[1][3],
            f[2][0] * p.x + f[2][1] * p.y + f[2][2] * p.z + f[2][3],
        )
    }

    #[inline]
    pub fn apply_vector(&self, v: Vec3) -> Vec3 {
        linear(|i, j| self.rows[i][j], v)
    }

    /// Transforms a normal of the source space into the destination space, given this
    /// transform's inverse (`n' = inverse^T n`). The result is not normalised.
    #[inline]
    pub fn apply_normal_with_inverse(inverse: &Affine, n: Vec3) -> Vec3 {
        linear(|i, j| inverse.rows[j][i], n)
    }

    /// The ray in the destination space. The direction is not renormalised, so `t` keeps
    /// its meaning and the interval carries over unchanged.
    #[inline]
    pub fn apply_ray(&self, r: &Ray) -> Ray {
        Ray { origin: self.apply_point(r.origin), dir: self.apply_vector(r.dir), tmin: r.tmin, tmax: r.tmax }
    }

    /// The axis-aligned bounds of a transformed box (the box of its eight transformed corners).
    pub fn apply_aabb(&self, b: &Aabb) -> Aabb {
        if b.is_empty() {
            return Aabb::EMPTY;
        }
        Aabb::from_points(b.corners().iter().map(|&c| self.apply_point(c)))
    }

    /// The transform of these rows, its `f64` matrix their exact values.
    pub fn to_transform(&self) -> Transform {
        Transform::from_rows(self.rows.map(|r| r.map(f64::from)))
    }
}

impl Default for Transform {
    fn default() -> Self {
        Transform::IDENTITY
    }
}

impl Transform {
    pub const IDENTITY: Transform = Transform {
        m: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
        f: Affine { rows: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]] },
    };

    /// From the top three rows of a row-major 4x4 matrix.
    pub fn from_rows(m: [[f64; 4]; 3]) -> Transform {
        let mut f = [[0f32; 4]; 3];
        for r in 0..3 {
            for c in 0..4 {
                f[r][c] = m[r][c] as f32;
            }
        }
        Transform { m, f: Affine { rows: f } }
    }

    /// The top three rows in `f32`, as points and vectors are transformed with them.
    pub fn rows_f32(&self) -> [[f32; 4]; 3] {
        self.f.rows
    }

    /// The `f32` matrix that applying this transform uses.
    pub fn affine(&self) -> Affine {
        self.f
    }

    /// The top three rows of the row-major 4x4 matrix.
    pub fn rows(&self) -> [[f64; 4]; 3] {
        self.m
    }

    pub fn translate(t: Vec3) -> Transform {
        Transform::from_rows([
            [1.0, 0.0, 0.0, t.x as f64],
            [0.0, 1.0, 0.0, t.y as f64],
            [0.0, 0.0, 1.0, t.z as f64],
        ])
    }

    pub fn scale(s: Vec3) -> Transform {
        Transform::from_rows([
            [s.x as f64, 0.0, 0.0, 0.0],
            [0.0, s.y as f64, 0.0, 0.0],
            [0.0, 0.0, s.z as f64, 0.0],
        ])
    }

    /// A right-handed rotation by `degrees` about `axis` (which need not be unit length).
    /// Returns `None` for a zero or non-finite axis.
    pub fn rotate(axis: Vec3, degrees: f64) -> Option<Transform> {
        let (x, y, z) = (axis.x as f64, axis.y as f64, axis.z as f64);
        let len = (x * x + y * y + z * z).sqrt();
        if !(len > 0.0 && len.is_finite() && degrees.is_finite()) {
            return None;
        }
        let (x, y, z) = (x / len, y / len, z / len);
        let (s, c) = degrees.to_radians().sin_cos();
        let t = 1.0 - c;
        Some(Transform::from_rows([
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y, 0.0],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x, 0.0],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c, 0.0],
        ]))
    }

    /// The inverse, or `None` if the matrix is singular or not finite.
    pub fn inverse(&self) -> Option<Transform> {
        let m = &self.m;
        let a = [[m[0][0], m[0][1], m[0][2]], [m[1][0], m[1][1], m[1][2]], [m[2][0], m[2][1], m[2][2]]];
        let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
        if !(det.abs() > 1e-300) || !det.is_finite() {
            return None;
        }
        let inv_det = 1.0 / det;
        let mut r = [[0f64; 3]; 3];
        r[0][0] = (a[1][1] * a[2][2] - a[1][2] * a[2][1]) * inv_det;
        r[0][1] = (a[0][2] * a[2][1] - a[0][1] * a[2][2]) * inv_det;
        r[0][2] = (a[0][1] * a[1][2] - a[0][2] * a[1][1]) * inv_det;
        r[1][0] = (a[1][2] * a[2][0] - a[1][0] * a[2][2]) * inv_det;
        r[1][1] = (a[0][0] * a[2][2] - a[0][2] * a[2][0]) * inv_det;
        r[1][2] = (a[0][2] * a[1][0] - a[0][0] * a[1][2]) * inv_det;
        r[2][0] = (a[1][0] * a[2][1] - a[1][1] * a[2][0]) * inv_det;
        r[2][1] = (a[0][1] * a[2][0] - a[0][0] * a[2][1]) * inv_det;
        r[2][2] = (a[0][0] * a[1][1] - a[0][1] * a[1][0]) * inv_det;
        let t = [m[0][3], m[1][3], m[2][3]];
        let mut out = [[0f64; 4]; 3];
        for i in 0..3 {
            out[i][..3].copy_from_slice(&r[i]);
            out[i][3] = -(r[i][0] * t[0] + r[i][1] * t[1] + r[i][2] * t[2]);
        }
        Some(Transform::from_rows(out))
    }

    #[inline]
    pub fn apply_point(&self, p: Vec3) -> Vec3 {
        self.f.apply_point(p)
    }

    #[inline]
    pub fn apply_vector(&self, v: Vec3) -> Vec3 {
        self.f.apply_vector(v)
    }

    /// Transforms a normal of the source space into the destination space, given this
    /// transform's inverse (`n' = inverse^T n`). The result is not normalised.
    #[inline]
    pub fn apply_normal_with_inverse(inverse: &Transform, n: Vec3) -> Vec3 {
        Affine::apply_normal_with_inverse(&inverse.f, n)
    }

    /// The ray in the destination space (see [`Affine::apply_ray`]).
    #[inline]
    pub fn apply_ray(&self, r: &Ray) -> Ray {
        self.f.apply_ray(r)
    }

    /// The axis-aligned bounds of a transformed box (the box of its eight transformed corners).
    pub fn apply_aabb(&self, b: &Aabb) -> Aabb {
        self.f.apply_aabb(b)
    }

    /// Whether every matrix entry is finite.
    pub fn is_finite(&self) -> bool {
        self.m.iter().flatten().all(|v| v.is_finite())
    }
}

impl Mul for Transform {
    type Output = Transform;
    /// `a_from_c = a_from_b * b_from_c`: the right-hand transform is applied first.
    fn mul(self, o: Transform) -> Transform {
        let (a, b) = (&self.m, &o.m);
        let mut r = [[0f64; 4]; 3];
        for i in 0..3 {
            for j in 0..4 {
                let mut s = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
                if j == 3 {
                    s += a[i][3];
                }
                r[i][j] = s;
            }
        }
        Transform::from_rows(r)
    }
}

/// The 3x3 matrix `m(row, column)` times `v`, each row summed left to right.
#[inline(always)]
fn linear(m: impl Fn(usize, usize) -> f32, v: Vec3) -> Vec3 {
    let row = |i| m(i, 0) * v.x + m(i, 1) * v.y + m(i, 2) * v.z;
    Vec3::new(row(0), row(1), row(2))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).length() < 1e-4
    }

    #[test]
    fn rotate_is_right_handed() {
        let r = Transform::rotate(Vec3::new(0.0, 0.0, 1.0), 90.0).unwrap();
        assert!(close(r.apply_point(Vec3::new(1.0, 0.0, 0.0)), Vec3::new(0.0, 1.0, 0.0)));
        let rx = Transform::rotate(Vec3::new(2.0, 0.0, 0.0), 180.0).unwrap();
        assert!(close(rx.apply_point(Vec3::new(0.0, 1.0, 0.0)), Vec3::new(0.0, -1.0, 0.0)));
        assert!(Transform::rotate(Vec3::ZERO, 10.0).is_none());
    }

    #[test]
    fn product_applies_right_first_and_inverse_undoes() {
        let t = Transform::translate(Vec3::new(1.0, 2.0, 3.0));
        let r = Transform::rotate(Vec3::new(0.3, 1.0, -0.2), 37.0).unwrap();
        let m = t * r;
        let p = Vec3::new(0.5, -4.0, 2.0);
        assert!(close(m.apply_point(p), t.apply_point(r.apply_point(p))));
        let inv = m.inverse().unwrap();
        assert!(close(inv.apply_point(m.apply_point(p)), p));
        assert!(Transform::scale(Vec3::new(1.0, 0.0, 1.0)).inverse().is_none());
    }

    #[test]
    fn normals_stay_perpendicular_under_scale() {
        let m = Transform::scale(Vec3::new(2.0, 1.0, 1.0));
        let inv = m.inverse().unwrap();
        // Plane x + y = 0: tangent (1, -1, 0), normal (1, 1, 0).
        let tangent = m.apply_vector(Vec3::new(1.0, -1.0, 0.0));
        let n = Transform::apply_normal_with_inverse(&inv, Vec3::new(1.0, 1.0, 0.0));
        assert!(tangent.dot(n).abs() < 1e-6);
    }
}
