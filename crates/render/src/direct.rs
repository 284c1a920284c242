//! The direct (reference) tracer, the thesis's `rt`: every sample's primary ray and shadow rays
//! traced through the scene's two tiers at once (in packets where the scene has a packet path),
//! in parallel over image tiles.

use crate::camera::Camera;
use crate::profile::Profile;
use crate::shade::{prepare_many, Terms};
use coray_accel::{clock, Hit, Scene, TraceCtx, TraceStats, PRIMARY, SHADOW};
use coray_formats::hdfb::FloatImage;
use coray_formats::object::Material;
use coray_geom::{Ray, Vec3};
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
    /// Trace in packets where the scene has a packet path (the same image; off: ray by ray).
    pub packets: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { profile: false, shadows: true, tile: 16, shadow_offset_scale: 1.0, packets: true }
    }
}

/// One finished tile: its rectangle, pixels, ray statistics and time.
type TileResult = (Rect, Vec<Vec3>, [TraceStats; 2], u64);

/// A finished render.
pub struct RenderOutput {
    pub image: FloatImage,
    pub stats: [TraceStats; 2],
    pub profile: Profile,
}

/// Renders the scene. `progress(pixels)` is called as tiles finish (from worker threads). The
/// image does not depend on the number of threads: each pixel is computed the same way
/// whatever thread computes it, and samples are averaged in a fixed order.
///
/// Each tile is traced in stages: its camera rays, then their closest hits, then every
/// shadow ray of those hits light by light, then the shading. Where the scene has a packet
/// path ([`Scene::packet_size`]: both BVH tiers on an AVX2 or AVX-512 processor), the rays of
/// each stage go through it in packets of neighbours (a pixel's samples, or neighbouring
/// pixels; the shadow rays of neighbouring samples towards one light); the packets' hits are
/// the one-ray hits bit for bit, so that the image is the same either way (tested on the
/// dragons and the island). With `opts.profile` (which times each ray) or `!opts.packets`,
/// every ray is traced alone.
pub fn render(
    scene: &Scene,
    cam: &Camera,
    opts: &RenderOptions,
    progress: &(dyn Fn(u64) + Sync),
) -> RenderOutput {
    render_region(scene, cam, opts, [0, 0, cam.width, cam.height], &|_| false, progress, &|_, _| {})
}

/// A rectangle of pixels `[x0, y0, x1, y1)`.
pub type Rect = [u32; 4];

/// The tiles of `region`: the whole image's tiles of side `tile` (from its top-left corner),
/// cut to the region, row by row.
pub fn region_tiles(region: Rect, tile: u32) -> Vec<Rect> {
    let [x0, y0, x1, y1] = region;
    let ts = tile.max(1);
    if x0 >= x1 || y0 >= y1 {
        return Vec::new();
    }
    (y0 / ts..=(y1 - 1) / ts)
        .flat_map(|ty| {
            (x0 / ts..=(x1 - 1) / ts).map(move |tx| {
                [(tx * ts).max(x0), (ty * ts).max(y0), ((tx + 1) * ts).min(x1), ((ty + 1) * ts).min(y1)]
            })
        })
        .collect()
}

/// [`render`] of the pixels in `region` (inside the camera's image) only, into an image of the
/// region's size: each pixel is the whole render's, bit for bit, since a pixel is computed the
/// same way whatever tile or thread computes it. The tiles are the whole image's
/// ([`region_tiles`]); a tile for which `skip` holds when its turn comes is not rendered (its
/// pixels stay zero: a caller that has them, from a checkpoint, fills them in; a caller that
/// cancels the render makes `skip` hold for the rest), and `on_tile(rect, pixels)` sees
/// every rendered tile's pixels, row by row, as it finishes (from worker threads).
pub fn render_region(
    scene: &Scene,
    cam: &Camera,
    opts: &RenderOptions,
    region: Rect,
    skip: &(dyn Fn(Rect) -> bool + Sync),
    progress: &(dyn Fn(u64) + Sync),
    on_tile: &(dyn Fn(Rect, &[Vec3]) + Sync),
) -> RenderOutput {
    let wall = std::time::Instant::now();
    let [rx0, ry0, rx1, ry1] = region;
    assert!(
        rx0 < rx1 && ry0 < ry1 && rx1 <= cam.width && ry1 <= cam.height,
        "region {region:?} is not a non-empty part of the {}x{} image",
        cam.width,
        cam.height
    );
    let tiles = region_tiles(region, opts.tile);
    let packet = if opts.profile || !opts.packets { 1 } else { scene.packet_size().max(1) };
    let results: Vec<TileResult> = tiles
        .par_iter()
        .filter(|&&t| !skip(t))
        .map_init(
            || {
                let mut c = TraceCtx::new(scene);
                c.profile = opts.profile;
                (c, TileBuffers::default())
            },
            |(ctx, bufs), &rect| {
                let c0 = if opts.profile { clock::ticks() } else { 0 };
                let before = ctx.stats;
                let px = bufs.tile(scene, cam, opts, packet, rect, ctx);
                on_tile(rect, &px);
                progress(px.len() as u64);
                let mut delta = ctx.stats;
                for k in 0..2 {
                    delta[k] = ctx.stats[k].since(&before[k]);
                }
                let ticks = if opts.profile { clock::ticks().wrapping_sub(c0) } else { 0 };
                (rect, px, delta, ticks)
            },
        )
        .collect();
    let (w, h) = (rx1 - rx0, ry1 - ry0);
    let mut image = FloatImage::new(w, h, 3);
    let mut stats = [TraceStats::default(); 2];
    let mut tile_ticks = 0u64;
    for ([x0, y0, x1, _], px, st, ticks) in results {
        let tw = x1 - x0;
        for (i, c) in px.iter().enumerate() {
            let (x, y) = (x0 - rx0 + i as u32 % tw, y0 - ry0 + i as u32 / tw);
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

/// A fingerprint of what a render computes: the scene as loaded (every mesh's blob by its
/// checksum and counts, the instances' transforms, materials, textures' pixels, lights, the
/// structures), the camera, the options that change pixels and coray's version. Renders with the same
/// fingerprint give the same pixels; `coray merge` and `--checkpoint` refuse parts whose
/// fingerprints differ.
pub fn fingerprint(scene: &Scene, cam: &Camera, opts: &RenderOptions) -> u64 {
    // FNV-1a, 64 bits, over a textual description (Debug of f32/f64 prints every bit), and the
    // instances' bits.
    let mut h: u64 = FNV_OFFSET;
    let mut eat = |bytes: &[u8]| h = fnv1a(h, bytes);
    // The version too: another coray may compute other pixels from the same inputs (tag 4:
    // hits placed by their own triangle's box, instance boxes that hold those boxes).
    eat(concat!("coray-fingerprint 4 ", env!("CARGO_PKG_VERSION"), "\n").as_bytes());
    // Each mesh with its box's bits (from the object file, not the blob): the instances' world
    // boxes, and so the scene's bounds and the shadow offset, follow from it.
    for m in &scene.meshes {
        let b = m.grid.bounds;
        let bits: Vec<u32> = [b.min, b.max].iter().flat_map(|v| v.to_array()).map(f32::to_bits).collect();
        eat(format!(
            "mesh {} {} {:08x} {bits:08x?}\n",
            m.blob.vertex_count(),
            m.blob.source_triangles(),
            m.blob.payload_crc()
        )
        .as_bytes());
    }
    // The instances as their bits (mesh, material, rows: their world boxes follow from these
    // and the meshes), in chunks hashed in parallel and then in order: the island's eleven
    // million took 10 s as text.
    const CHUNK: usize = 1 << 16;
    let chunks: Vec<u64> = scene
        .instances
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(k, c)| {
            let mut bytes = Vec::with_capacity(c.len() * 56);
            for (j, i) in c.iter().enumerate() {
                bytes.extend_from_slice(&i.mesh.to_le_bytes());
                bytes.extend_from_slice(&scene.material_of((k * CHUNK + j) as u32).to_le_bytes());
                i.object_from_world
                    .rows
                    .iter()
                    .flatten()
                    .for_each(|f| bytes.extend_from_slice(&f.to_bits().to_le_bytes()));
            }
            fnv1a(FNV_OFFSET, &bytes)
        })
        .collect();
    eat(format!("instances {}\n", scene.instances.len()).as_bytes());
    chunks.iter().for_each(|c| eat(&c.to_le_bytes()));
    // Materials without their textures' paths (the texels' checksums stand for them), so that
    // copies of a scene at other paths agree.
    let materials: Vec<_> = scene.materials.iter().map(|m| Material { texture: None, ..m.clone() }).collect();
    eat(format!("{materials:?}\n{:?}\n{:?}\n", scene.material_textures, scene.lights).as_bytes());
    for t in &scene.textures {
        eat(format!("texture {}x{} {:08x}\n", t.width(), t.height(), t.checksum()).as_bytes());
    }
    let (tan, aspect, near) = cam.params();
    eat(format!(
        "camera {:?} {} {} {} {tan:?} {aspect:?} {near:?}\n",
        cam.world_from_camera.rows(),
        cam.width,
        cam.height,
        cam.samples_per_side
    )
    .as_bytes());
    eat(format!("options {} {} {:?}\n", scene.accel.name(), opts.shadows, opts.shadow_offset_scale)
        .as_bytes());
    h
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a, 64 bits, of `bytes` from state `h`.
fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// What a thread reuses from tile to tile: a tile's samples in order (pixel by pixel along each
/// row, each pixel's sub-samples row by row), their hits and shading terms, the shadow rays.
#[derive(Default)]
struct TileBuffers {
    rays: Vec<Ray>,
    hits: Vec<Option<Hit>>,
    /// Per hit (in sample order) its emission and light terms, one per light, and per light
    /// its shadow rays.
    terms: Terms,
    /// Per light term, whether its shadow ray is blocked.
    occluded: Vec<bool>,
}

impl TileBuffers {
    /// The pixels of the tile `[x0, y0, x1, y1)`, row by row.
    fn tile(
        &mut self,
        scene: &Scene,
        cam: &Camera,
        opts: &RenderOptions,
        packet: usize,
        [x0, y0, x1, y1]: [u32; 4],
        ctx: &mut TraceCtx,
    ) -> Vec<Vec3> {
        let n = cam.samples_per_side;
        let spp = (n * n) as usize;
        self.rays.clear();
        cam.tile_rays([x0, y0, x1, y1], &mut self.rays);
        ctx.class = PRIMARY;
        self.hits.clear();
        self.hits.resize(self.rays.len(), None);
        for (rays, hits) in self.rays.chunks(packet).zip(self.hits.chunks_mut(packet)) {
            if packet == 1 || !scene.intersect_packet(rays, hits, ctx) {
                for (r, h) in rays.iter().zip(hits) {
                    *h = scene.intersect(r, ctx);
                }
            }
        }
        let lights = scene.lights.len();
        prepare_many(scene, &self.rays, &self.hits, opts.shadow_offset_scale, &mut self.terms);
        ctx.class = SHADOW;
        self.occluded.clear();
        self.occluded.resize(self.terms.hits() * lights, false);
        let mut answers = [None; coray_accel::bvh::MAX_PACKET];
        // Light by light, each light's shadow rays in hit order.
        for l in 0..lights * opts.shadows as usize {
            let (shadow, entries) = self.terms.shadow(l);
            for (rays, entries) in shadow.chunks(packet).zip(entries.chunks(packet)) {
                if packet > 1 && scene.occluded_packet(rays, &mut answers, ctx) {
                    for (&e, a) in entries.iter().zip(&answers) {
                        self.occluded[e as usize] = a.is_some();
                    }
                } else {
                    for (r, &e) in rays.iter().zip(entries) {
                        self.occluded[e as usize] = scene.occluded(r, ctx);
                    }
                }
            }
        }
        ctx.class = PRIMARY;
        // Samples are summed in order, misses adding the background (nothing without an
        // environment light), as one ray at a time would.
        let inv = 1.0 / spp as f32;
        let background = crate::shade::background(scene);
        let mut point = 0;
        let mut px = Vec::with_capacity(self.rays.len() / spp);
        for hits in self.hits.chunks(spp) {
            let mut sum = Vec3::ZERO;
            for h in hits {
                if h.is_none() {
                    if background != Vec3::ZERO {
                        sum += background;
                    }
                    continue;
                }
                let occluded = &self.occluded[point * lights..(point + 1) * lights];
                sum += self.terms.finish(point, |l| occluded[l]);
                point += 1;
            }
            px.push(sum * inv);
        }
        px
    }
}
