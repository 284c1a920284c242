//! The pinhole camera of a view definition.

use coray_formats::view::ViewDef;
use coray_geom::{Ray, Transform, Vec3};

/// Generates primary rays. In camera space the eye is at the origin looking down `-z`, `+y` up,
/// `+x` right; pixel `(0, 0)` is the top-left corner of the image. Ray directions have camera
/// depth 1 (`z = -1` in camera space, not unit length), so `t` is the distance along the view
/// axis and the near plane is simply `tmin = near`.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub world_from_camera: Transform,
    pub width: u32,
    pub height: u32,
    /// Samples along one side of a pixel: 1, 2 or 4.
    pub samples_per_side: u32,
    tan_half: f32,
    aspect: f32,
    near: f32,
}

impl Camera {
    pub fn from_view(v: &ViewDef) -> Camera {
        let camera_from_world = v.camera_from_world();
        let world_from_camera = camera_from_world.inverse().expect("validated camera transform");
        Camera::new(world_from_camera, v.width, v.height, v.fov, v.near, v.samples_per_side())
    }

    pub fn new(
        world_from_camera: Transform,
        width: u32,
        height: u32,
        fov_deg: f32,
        near: f32,
        samples_per_side: u32,
    ) -> Camera {
        Camera {
            world_from_camera,
            width,
            height,
            samples_per_side,
            tan_half: (fov_deg.to_radians() * 0.5).tan(),
            aspect: width as f32 / height as f32,
            near,
        }
    }

    /// `tan(fov / 2)`, the aspect ratio and the near distance, as `ray` uses them.
    pub fn params(&self) -> (f32, f32, f32) {
        (self.tan_half, self.aspect, self.near)
    }

    /// The ray through sub-sample `(sx, sy)` of pixel `(px, py)`: sub-samples sit on a regular
    /// `n x n` grid at the centres of the pixel's cells.
    #[inline]
    pub fn ray(&self, px: u32, py: u32, sx: u32, sy: u32) -> Ray {
        let (fx, fy) = self.film(px, py, self.sample_offset(sx), self.sample_offset(sy));
        self.through(self.world_from_camera.apply_point(Vec3::ZERO), fx, fy)
    }

    /// The rays of the pixels `[x0, x1) x [y0, y1)` appended to `out`, row by row, each pixel's
    /// sub-samples row by row: [`Camera::ray`]'s rays, bit for bit. Only what every ray shares
    /// is computed once: a sample column's share of each direction component (`m[i][0] * x`,
    /// its film position's division included), a sample row's (`m[i][1] * y`) and the view
    /// axis's (`m[i][2] * -1`), which [`Camera::ray`] adds in this order; a ray is then six
    /// additions (the divisions per ray were a twentieth of three dragons' 16-spp render).
    pub fn tile_rays(&self, [x0, y0, x1, y1]: [u32; 4], out: &mut Vec<Ray>) {
        let side = self.samples_per_side as usize;
        if side == 0 {
            return;
        }
        let origin = self.world_from_camera.apply_point(Vec3::ZERO);
        let m = self.world_from_camera.affine().rows;
        let offsets: Vec<f32> = (0..self.samples_per_side).map(|s| self.sample_offset(s)).collect();
        let columns: Vec<[f32; 3]> = (x0..x1)
            .flat_map(|px| offsets.iter().map(move |&ox| (px, ox)))
            .map(|(px, ox)| {
                let x = self.camera_x(self.film(px, 0, ox, 0.0).0);
                [m[0][0] * x, m[1][0] * x, m[2][0] * x]
            })
            .collect();
        // The products `Camera::ray` computes (its direction's z is -1), written as it writes them.
        #[allow(clippy::neg_multiply)]
        let z = [m[0][2] * -1.0, m[1][2] * -1.0, m[2][2] * -1.0];
        out.reserve(columns.len() * y1.saturating_sub(y0) as usize * side);
        let mut rows = Vec::with_capacity(side);
        for py in y0..y1 {
            rows.clear();
            rows.extend(offsets.iter().map(|&oy| {
                let y = self.camera_y(self.film(0, py, 0.0, oy).1);
                [m[0][1] * y, m[1][1] * y, m[2][1] * y]
            }));
            for pixel in columns.chunks_exact(side) {
                for r in &rows {
                    for c in pixel {
                        let dir = Vec3::new(c[0] + r[0] + z[0], c[1] + r[1] + z[1], c[2] + r[2] + z[2]);
                        out.push(Ray::with_interval(origin, dir, self.near, f32::INFINITY));
                    }
                }
            }
        }
    }

    /// Where sub-sample `s` sits within its pixel along one side, in pixels.
    #[inline(always)]
    fn sample_offset(&self, s: u32) -> f32 {
        (s as f32 + 0.5) / self.samples_per_side as f32
    }

    /// The film position (0 to 1 across, 0 to 1 down) of pixel `(px, py)` offset by `(ox, oy)`.
    #[inline(always)]
    fn film(&self, px: u32, py: u32, ox: f32, oy: f32) -> (f32, f32) {
        ((px as f32 + ox) / self.width as f32, (py as f32 + oy) / self.height as f32)
    }

    /// The camera-space direction's x at film position `fx` (its z is -1).
    #[inline(always)]
    fn camera_x(&self, fx: f32) -> f32 {
        (2.0 * fx - 1.0) * self.tan_half * self.aspect
    }

    /// The camera-space direction's y at film position `fy`.
    #[inline(always)]
    fn camera_y(&self, fy: f32) -> f32 {
        (1.0 - 2.0 * fy) * self.tan_half
    }

    /// The ray from the eye at `origin` through film position `(fx, fy)`.
    #[inline(always)]
    fn through(&self, origin: Vec3, fx: f32, fy: f32) -> Ray {
        let d = Vec3::new(self.camera_x(fx), self.camera_y(fy), -1.0);
        Ray::with_interval(origin, self.world_from_camera.apply_vector(d), self.near, f32::INFINITY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tile's rays made at once are each pixel's rays one by one, bit for bit.
    #[test]
    fn tile_rays_are_the_rays_one_by_one() {
        let turn = Transform::rotate(Vec3::new(0.3, 1.0, -0.2), 37.0).expect("a rotation");
        let moved = Transform::translate(Vec3::new(1.5, -0.25, 7.0));
        for (world_from_camera, n) in [(turn, 1), (moved, 2), (turn, 4)] {
            let cam = Camera::new(world_from_camera, 97, 61, 43.0, 0.01, n);
            let tile = [13, 7, 45, 29];
            let mut rays = Vec::new();
            cam.tile_rays(tile, &mut rays);
            let mut k = 0;
            for y in tile[1]..tile[3] {
                for x in tile[0]..tile[2] {
                    for sy in 0..n {
                        for sx in 0..n {
                            let (a, b) = (rays[k], cam.ray(x, y, sx, sy));
                            let bits = |r: Ray| {
                                [
                                    r.origin.x, r.origin.y, r.origin.z, r.dir.x, r.dir.y, r.dir.z, r.tmin,
                                    r.tmax,
                                ]
                                .map(f32::to_bits)
                            };
                            assert_eq!(bits(a), bits(b), "pixel ({x}, {y}) sample ({sx}, {sy})");
                            k += 1;
                        }
                    }
                }
            }
            assert_eq!(k, rays.len());
        }
    }
}
