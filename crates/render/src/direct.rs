//! The direct (reference) tracer, the thesis's `rt`: every sample's primary ray and shadow rays
//! are traced one at a time through the two-tier grid, in parallel over image tiles.

use crate::camera::Camera;
use crate::profile::Profile;
use crate::shade::shade;
use coray_accel::{clock, Scene, TraceCtx, TraceStats, PRIMARY};
use coray_formats::hdfb::FloatImage;
use coray_geom::Vec3;
use rayon::prelude::*;

/// Options for a render.
#[derive(Clone, Copy, Debug)]
pub struct RenderOptions {
    /// Time grid traversal and intersection separately (costs a little).
    pub profile: bool,
    /// Trace shadow rays (off: every light is visible).
    pub shadows: bool,
    /// Side of the square tiles the image is split into for the threads.
    pub tile: u32,
    /// Multiplies the shadow rays' offset from the surface ([`crate::shade::shadow_offset`]):
    /// 1 for `f32` hits; the deferred tracer raises it for a reduced-precision co-processor
    /// ([`crate::shade::offset_scale`]).
    pub shadow_offset_scale: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { profile: false, shadows: true, tile: 16, shadow_offset_scale: 1.0 }
    }
}

/// One finished tile: its corner, pixels, ray statistics and time.
type TileResult = (u32, u32, Vec<Vec3>, [TraceStats; 2], u64);

/// A finished render.
pub struct RenderOutput {
    pub image: FloatImage,
    pub stats: [TraceStats; 2],
    pub profile: Profile,
}

/// Renders the scene. `progress(pixels)` is called as tiles finish (from worker threads). The
/// image does not depend on the number of threads: each pixel is computed the same way
/// whatever thread computes it, and samples are averaged in a fixed order.
pub fn render(
    scene: &Scene,
    cam: &Camera,
    opts: &RenderOptions,
    progress: &(dyn Fn(u64) + Sync),
) -> RenderOutput {
    let wall = std::time::Instant::now();
    let (w, h, ts) = (cam.width, cam.height, opts.tile.max(1));
    let tiles: Vec<(u32, u32)> =
        (0..h.div_ceil(ts)).flat_map(|ty| (0..w.div_ceil(ts)).map(move |tx| (tx * ts, ty * ts))).collect();
    let n = cam.samples_per_side;
    let inv = 1.0 / (n * n) as f32;
    let results: Vec<TileResult> = tiles
        .par_iter()
        .map_init(
            || {
                let mut c = TraceCtx::new(scene);
                c.profile = opts.profile;
                c
            },
            |ctx, &(x0, y0)| {
                let c0 = if opts.profile { clock::ticks() } else { 0 };
                let before = ctx.stats;
                let (x1, y1) = ((x0 + ts).min(w), (y0 + ts).min(h));
                let mut px = Vec::with_capacity(((x1 - x0) * (y1 - y0)) as usize);
                for y in y0..y1 {
                    for x in x0..x1 {
                        let mut sum = Vec3::ZERO;
                        for sy in 0..n {
                            for sx in 0..n {
                                let ray = cam.ray(x, y, sx, sy);
                                ctx.class = PRIMARY;
                                if let Some(hit) = scene.intersect(&ray, ctx) {
                                    sum += shade(scene, &ray, &hit, ctx, opts);
                                }
                            }
                        }
                        px.push(sum * inv);
                    }
                }
                progress(px.len() as u64);
                let mut delta = ctx.stats;
                for k in 0..2 {
                    delta[k] = ctx.stats[k].since(&before[k]);
                }
                let ticks = if opts.profile { clock::ticks().wrapping_sub(c0) } else { 0 };
                (x0, y0, px, delta, ticks)
            },
        )
        .collect();
    let mut image = FloatImage::new(w, h, 3);
    let mut stats = [TraceStats::default(); 2];
    let mut tile_ticks = 0u64;
    for (x0, y0, px, st, ticks) in results {
        let tw = (x0 + ts).min(w) - x0;
        for (i, c) in px.iter().enumerate() {
            let (x, y) = (x0 + i as u32 % tw, y0 + i as u32 / tw);
            let o = ((y * w + x) * 3) as usize;
            image.data[o..o + 3].copy_from_slice(&c.to_array());
        }
        stats[0].add(&st[0]);
        stats[1].add(&st[1]);
        tile_ticks += ticks;
    }
    let profile =
        Profile::new(scene.load_seconds, wall.elapsed().as_secs_f64(), tile_ticks, &stats, opts.profile);
    RenderOutput { image, stats, profile }
}
