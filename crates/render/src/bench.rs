//! `coray bench`'s measurements: rays per second for primary and for shadow rays, and
//! intersection tests per second, on a scene and view.

use crate::camera::Camera;
use crate::query::{trace_closest, trace_occluded};
use coray_accel::Scene;
use std::time::Instant;

/// One benchmark run.
#[derive(Clone, Debug, Default)]
pub struct BenchResult {
    pub primary_rays: u64,
    pub primary_seconds: f64,
    pub primary_tests: u64,
    /// Primary rays that hit something.
    pub primary_hits: u64,
    pub shadow_rays: u64,
    pub shadow_seconds: f64,
    pub shadow_tests: u64,
}

impl BenchResult {
    pub fn primary_rays_per_second(&self) -> f64 {
        self.primary_rays as f64 / self.primary_seconds
    }
    pub fn shadow_rays_per_second(&self) -> f64 {
        self.shadow_rays as f64 / self.shadow_seconds
    }
    pub fn tests_per_second(&self) -> f64 {
        (self.primary_tests + self.shadow_tests) as f64 / (self.primary_seconds + self.shadow_seconds)
    }
}

/// The camera's rays for every sample, in the query layout (8 floats per ray).
pub fn camera_rays(cam: &Camera) -> Vec<f32> {
    let n = cam.samples_per_side;
    let mut rays = Vec::with_capacity((cam.width * cam.height * n * n * 8) as usize);
    for y in 0..cam.height {
        for x in 0..cam.width {
            for sy in 0..n {
                for sx in 0..n {
                    let r = cam.ray(x, y, sx, sy);
                    rays.extend_from_slice(&[
                        r.origin.x, r.origin.y, r.origin.z, r.tmin, r.dir.x, r.dir.y, r.dir.z, r.tmax,
                    ]);
                }
            }
        }
    }
    rays
}

/// Shadow rays from each primary hit point to each light, offset from the surface the way the
/// renderer offsets them.
pub fn shadow_rays(scene: &Scene, primary: &[f32], tuv: &[[f32; 3]]) -> Vec<f32> {
    let mut out = Vec::new();

    for (i, h) in tuv.iter().enumerate() {
        if !h[0].is_finite() {
            continue;
        }
        let r = crate::query::ray_from_row(&primary[8 * i..8 * i + 8]);
        let p = r.at(h[0]);
        let eps = crate::shade::shadow_offset(scene, p, 1.0);
        let o = p - r.dir.normalized() * eps;
        for l in &scene.lights {
            if let Some((d, _)) = crate::shade::to_light(scene, l, o) {
                out.extend_from_slice(&[o.x, o.y, o.z, 0.0, d.x, d.y, d.z, 1.0 - 1e-5]);
            }
        }
    }
    out
}

/// Traces the camera's rays, then the shadow rays of their hits, timing each.
pub fn run(scene: &Scene, cam: &Camera) -> BenchResult {
    let rays = camera_rays(cam);
    let t0 = Instant::now();
    let hits = trace_closest(scene, &rays);
    let primary_seconds = t0.elapsed().as_secs_f64();
    let srays = shadow_rays(scene, &rays, &hits.tuv);
    let t1 = Instant::now();
    let (_, sstats) = trace_occluded(scene, &srays);
    let shadow_seconds = t1.elapsed().as_secs_f64();
    BenchResult {
        primary_rays: (rays.len() / 8) as u64,
        primary_seconds,
        primary_tests: hits.stats.tests,
        primary_hits: hits.stats.hits,
        shadow_rays: (srays.len() / 8) as u64,
        shadow_seconds,
        shadow_tests: sstats.tests,
    }
}
