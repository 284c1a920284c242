use coray_geom::{Transform, Vec3};

/// One `<transform>` element of a view or scene file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TransformOp {
    Translate(Vec3),
    /// A right-handed rotation about `axis` (any non-zero length).
    Rotate {
        axis: Vec3,
        degrees: f32,
    },
    /// Not in the thesis; non-zero factors only.
    Scale(Vec3),
    /// Inverts the chain built so far.
    Invert,
    /// An affine matrix, three rows of four (row-major; the fourth column the translation),
    /// applied as `m * p` (not in the thesis; imported scenes' node transforms). Its 3 x 3
    /// part is invertible.
    Matrix([[f32; 4]; 3]),
}

/// A chain of transforms as written in a file, applied in order: the first element is applied
/// to points first. Keeping the elements (not only the product) lets files round-trip exactly.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransformChain {
    pub ops: Vec<TransformOp>,
}

impl TransformChain {
    pub fn new(ops: Vec<TransformOp>) -> TransformChain {
        TransformChain { ops }
    }

    /// The product, or `None` if an `invert` meets a singular chain.
    pub fn matrix(&self) -> Option<Transform> {
        let mut m = Transform::IDENTITY;
        for op in &self.ops {
            m = match *op {
                TransformOp::Translate(t) => Transform::translate(t) * m,
                TransformOp::Rotate { axis, degrees } => Transform::rotate(axis, degrees as f64)? * m,
                TransformOp::Scale(s) => Transform::scale(s) * m,
                TransformOp::Invert => m.inverse()?,
                TransformOp::Matrix(r) => Transform::from_rows(r.map(|row| row.map(f64::from))) * m,
            };
        }
        Some(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn applied_in_order() {
        let chain = TransformChain::new(vec![
            TransformOp::Rotate { axis: Vec3::new(1.0, 0.0, 0.0), degrees: 180.0 },
            TransformOp::Translate(Vec3::new(0.0, -180.0, 0.0)),
        ]);
        let m = chain.matrix().unwrap();
        // (0, 10, 0) rotates to (0, -10, 0), then moves to (0, -190, 0).
        let p = m.apply_point(Vec3::new(0.0, 10.0, 0.0));
        assert!((p - Vec3::new(0.0, -190.0, 0.0)).length() < 1e-3);
        let mut inv = chain.clone();
        inv.ops.push(TransformOp::Invert);
        let q = inv.matrix().unwrap().apply_point(p);
        assert!((q - Vec3::new(0.0, 10.0, 0.0)).length() < 1e-3);
    }
}
