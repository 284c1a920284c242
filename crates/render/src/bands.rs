//! The band loop: an image in bands of rows, per band the camera rays' closest hits, then
//! their shadow rays' blocked flags, then the pixels shaded exactly as the direct tracer shades
//! them ([`crate::shade::prepare`], the same order of additions). The deferred tracer
//! ([`crate::deferred::render`]) runs its bands through a co-processor with it; whatever else
//! traces whole bands (the GPU's device mode, which walks both grid tiers itself) fills the
//! seam [`BandTracer`] and renders with [`render_bands`].
//!
//! [`HostTracer`] fills the seam on the host (the scene's own traversal), so the band loop is
//! tested on every machine: its image is the direct tracer's, bit for bit. With the `gpu`
//! feature, `coray_gpu::device::DeviceScene` fills it too.

use crate::camera::Camera;
use crate::direct::RenderOptions;
use coray_accel::{Hit, Scene};
use coray_coproc::CoprocError;
use coray_formats::hdfb::FloatImage;
use coray_geom::Ray;
use rayon::prelude::*;

/// Memory a band loop reuses from band to band: the camera rays and the shadow rays (tens of
/// megabytes a band at the thesis's setting).
#[derive(Default)]
pub(crate) struct BandBuffers {
    pub(crate) rays: Vec<Ray>,
    pub(crate) shadow: ShadowBuffers,
}

#[derive(Default)]
pub(crate) struct ShadowBuffers {
    /// Each row's shadow rays, and where each sample's start.
    rows: Vec<(Vec<Ray>, Vec<u32>)>,
    /// All of them, in sample order.
    rays: Vec<Ray>,
}

/// Traces a band's camera rays: `(rays, index of the first sample in the image)` to hits.
pub(crate) type PrimaryFn<'a> = dyn FnMut(&[Ray], u64) -> Result<Vec<Option<Hit>>, CoprocError> + 'a;
/// Tells which shadow rays are blocked.
pub(crate) type ShadowFn<'a> = dyn FnMut(&[Ray]) -> Result<Vec<bool>, CoprocError> + 'a;

/// Image rows per band of at most `samples` samples (at least one row).
pub(crate) fn band_rows(cam: &Camera, samples: usize) -> u32 {
    let spp = (cam.samples_per_side * cam.samples_per_side) as usize;
    (samples / (cam.width as usize * spp)).clamp(1, cam.height.max(1) as usize) as u32
}

/// The camera rays of rows `y0..y1` in sample order, and their hits from `primary`.
pub(crate) fn trace_band_primary(
    cam: &Camera,
    y0: u32,
    y1: u32,
    primary: &mut PrimaryFn<'_>,
    rays: &mut Vec<Ray>,
) -> Result<Vec<Option<Hit>>, CoprocError> {
    let (w, n) = (cam.width, cam.samples_per_side);
    // Sample `i` of the band: pixel (x, y), sub-sample (sx, sy); written straight into place.
    let per_row = (w * n * n) as usize;
    rays.clear();
    rays.par_extend((0..(y1 - y0) as usize * per_row).into_par_iter().map(|i| {
        let (y, r) = (y0 + (i / per_row) as u32, (i % per_row) as u32);
        let (x, s) = (r / (n * n), r % (n * n));
        cam.ray(x, y, s % n, s / n)
    }));
    primary(rays, y0 as u64 * w as u64 * (n * n) as u64)
}

/// Shades rows `y0..y1` into `band` (their pixels, 3 floats each) from their camera rays and
/// hits, with `shadow_fn` telling which shadow rays are blocked, exactly as the direct tracer.
#[allow(clippy::too_many_arguments)]
pub(crate) fn shade_band(
    scene: &Scene,
    cam: &Camera,
    opts: &RenderOptions,
    y0: u32,
    y1: u32,
    rays: &[Ray],
    hits: &[Option<Hit>],
    shadow_fn: &mut ShadowFn<'_>,
    band: &mut [f32],
    bufs: &mut ShadowBuffers,
) -> Result<(), CoprocError> {
    use crate::shade::prepare;
    use coray_geom::Vec3;
    let w = cam.width;
    let n = cam.samples_per_side;
    let spp = (n * n) as usize;
    let inv = 1.0 / (n * n) as f32;
    let row_len = w as usize * spp;
    // Shadow rays of every lit (sample, light), in sample order, built row by row in parallel
    // (into each row's vectors from the last band).
    let ShadowBuffers { rows: per_row, rays: shadow } = bufs;
    per_row.resize_with((y1 - y0) as usize, Default::default);
    per_row.par_iter_mut().enumerate().for_each(|(r, (shadow, first))| {
        shadow.clear();
        first.clear();
        for i in r * row_len..(r + 1) * row_len {
            first.push(shadow.len() as u32);
            if let (true, Some(hit)) = (opts.shadows, &hits[i]) {
                crate::shade::shadow_rays(scene, &rays[i], hit, opts.shadow_offset_scale, shadow);
            }
        }
    });
    let mut row_base = Vec::with_capacity(per_row.len());
    shadow.clear();
    for (s, _) in per_row.iter() {
        row_base.push(shadow.len());
        shadow.extend_from_slice(s);
    }
    let occluded = shadow_fn(shadow)?;
    let background = crate::shade::background(scene);
    band.par_chunks_mut((w * 3) as usize).enumerate().for_each(|(r, row)| {
        for x in 0..w as usize {
            let mut sum = Vec3::ZERO;
            for smp in 0..spp {
                let i = r * row_len + x * spp + smp;
                if hits[i].is_none() && background != Vec3::ZERO {
                    sum += background;
                }
                if let Some(hit) = &hits[i] {
                    let sp = prepare(scene, &rays[i], hit, opts.shadow_offset_scale);
                    let mut k = row_base[r] + per_row[r].1[x * spp + smp] as usize;
                    sum += sp.finish(|_| {
                        if !opts.shadows {
                            return false;
                        }
                        k += 1;
                        occluded[k - 1]
                    });
                }
            }
            row[3 * x..3 * x + 3].copy_from_slice(&(sum * inv).to_array());
        }
    });
    Ok(())
}

/// What the band loop asks of whatever traces a band: the closest hits of its camera rays and
/// which of its shadow rays are blocked, each a whole batch at once. Implemented on the host by
/// [`HostTracer`] and on the GPU by device mode (`coray_gpu::device::DeviceScene`, with the
/// `gpu` feature).
pub trait BandTracer {
    /// The closest hits of a band's camera rays. `rays` are the host's rays
    /// ([`Camera::ray`] of `cam`, in sample order: pixel by pixel along each row, each pixel's
    /// sub-samples row by row); `first_sample` is the first one's index in the image. A tracer
    /// that makes the rays itself from `cam` and `first_sample` must make these.
    fn primary(
        &mut self,
        cam: &Camera,
        first_sample: u64,
        rays: &[Ray],
    ) -> Result<Vec<Option<Hit>>, CoprocError>;

    /// Whether each ray meets anything within its interval.
    fn occluded(&mut self, rays: &[Ray]) -> Result<Vec<bool>, CoprocError>;

    /// The most samples per band (a band is whole rows, at least one).
    fn band_samples(&self) -> usize;
}

/// Renders the image band after band through `tracer`, the pixels shaded exactly as the direct
/// tracer shades them; `progress(pixels)` is called as bands finish.
pub fn render_bands(
    scene: &Scene,
    cam: &Camera,
    opts: &RenderOptions,
    tracer: &mut dyn BandTracer,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<FloatImage, CoprocError> {
    let (w, h) = (cam.width, cam.height);
    let rows = band_rows(cam, tracer.band_samples());
    let mut image = FloatImage::new(w, h, 3);
    let mut bufs = BandBuffers::default();
    let mut y0 = 0;
    while y0 < h {
        let y1 = (y0 + rows).min(h);
        let mut primary = |rays: &[Ray], first: u64| tracer.primary(cam, first, rays);
        let hits = trace_band_primary(cam, y0, y1, &mut primary, &mut bufs.rays)?;
        let band = &mut image.data[(y0 * w * 3) as usize..(y1 * w * 3) as usize];
        let mut shadow = |rays: &[Ray]| tracer.occluded(rays);
        shade_band(scene, cam, opts, y0, y1, &bufs.rays, &hits, &mut shadow, band, &mut bufs.shadow)?;
        progress(((y1 - y0) * w) as u64);
        y0 = y1;
    }
    Ok(image)
}

/// The band tracer on the host: the scene's own traversal ([`Scene::intersect`],
/// [`Scene::occluded`]) on all cores, in bands of at most `band_samples` samples.
pub struct HostTracer<'a> {
    pub scene: &'a Scene,
    pub band_samples: usize,
}

impl BandTracer for HostTracer<'_> {
    fn primary(&mut self, _: &Camera, _: u64, rays: &[Ray]) -> Result<Vec<Option<Hit>>, CoprocError> {
        let scene = self.scene;
        Ok(rays
            .par_iter()
            .map_init(|| coray_accel::TraceCtx::new(scene), |ctx, r| scene.intersect(r, ctx))
            .collect())
    }

    fn occluded(&mut self, rays: &[Ray]) -> Result<Vec<bool>, CoprocError> {
        let scene = self.scene;
        Ok(rays
            .par_iter()
            .map_init(|| coray_accel::TraceCtx::new(scene), |ctx, r| scene.occluded(r, ctx))
            .collect())
    }

    fn band_samples(&self) -> usize {
        self.band_samples
    }
}

/// Device mode: the GPU makes the camera rays itself from the camera's numbers
/// ([`coray_gpu::layout::GpuCamera`], the values [`Camera::ray`] uses) and walks both grid
/// tiers for them and for the shadow rays; the host only shades.
#[cfg(feature = "gpu")]
impl BandTracer for coray_gpu::device::DeviceScene {
    fn primary(
        &mut self,
        cam: &Camera,
        first_sample: u64,
        rays: &[Ray],
    ) -> Result<Vec<Option<Hit>>, CoprocError> {
        let (tan_half, aspect, near) = cam.params();
        let gpu_cam = coray_gpu::layout::GpuCamera::new(
            &cam.world_from_camera,
            [cam.width, cam.height],
            cam.samples_per_side,
            tan_half,
            aspect,
            near,
        );
        coray_gpu::device::DeviceScene::primary(self, &gpu_cam, first_sample, rays.len())
    }

    fn occluded(&mut self, rays: &[Ray]) -> Result<Vec<bool>, CoprocError> {
        coray_gpu::device::DeviceScene::occluded(self, rays)
    }

    fn band_samples(&self) -> usize {
        coray_gpu::device::DISPATCH_RAYS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The band loop on the host tracer gives the direct tracer's image bit for bit, in one
    /// band and in bands of one row and of a few rows (so the last band is short).
    #[test]
    fn host_bands_equal_the_direct_tracer() {
        let dir = tempfile::tempdir().unwrap();
        let g = coray_gen::generate("dragons", dir.path(), 0.02, Some((30, 20, 1))).unwrap();
        let scene = Scene::load(&g.scene).unwrap();
        let cam = Camera::from_view(&coray_formats::view::read_view(&g.view).unwrap());
        let opts = RenderOptions::default();
        let direct = crate::direct::render(&scene, &cam, &opts, &|_| {}).image;
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let lit = direct.data.chunks(3).filter(|p| p.iter().any(|&c| c > 0.0)).count();
        assert!(lit * 10 > direct.data.len() / 3, "a mostly black image would mean little");
        let spp = (cam.samples_per_side * cam.samples_per_side) as usize;
        for band_samples in [1 << 20, cam.width as usize * spp, 7 * cam.width as usize * spp] {
            let pixels = std::sync::atomic::AtomicU64::new(0);
            let progress = |n| {
                pixels.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
            };
            let mut tracer = HostTracer { scene: &scene, band_samples };
            let img = render_bands(&scene, &cam, &opts, &mut tracer, &progress).unwrap();
            assert_eq!(bits(&img.data), bits(&direct.data), "bands of {band_samples} samples");
            assert_eq!(pixels.into_inner(), (cam.width * cam.height) as u64);
        }
    }
}
