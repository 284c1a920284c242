//! The ray-query interface behind `coray trace`: many rays in, hits out, in parallel.

use coray_accel::{Scene, TraceCtx, TraceStats};
use coray_geom::{Ray, Vec3};
use rayon::prelude::*;

/// A ray from the query format: origin, tmin, direction, tmax.
#[inline]
pub fn ray_from_row(r: &[f32]) -> Ray {
    Ray::with_interval(Vec3::new(r[0], r[1], r[2]), Vec3::new(r[4], r[5], r[6]), r[3], r[7])
}

/// Closest hits: per ray `(t, u, v)` (`t = inf` on a miss) and `(instance, triangle)` ids
/// (`u32::MAX` on a miss; the triangle is the source triangle id within its mesh).
pub struct ClosestHits {
    pub tuv: Vec<[f32; 3]>,
    pub ids: Vec<[u32; 2]>,
    pub stats: TraceStats,
}

const CHUNK: usize = 4096;
/// The largest packet.
const PACKET: usize = 16;

/// Calls `f(k, rays)` for the rays `[base + k, base + k + size)` of `[base, base + len)`, in
/// groups of `size` neighbours (the last group may be shorter; `size <= 16`): the packets the
/// scene traces together where it has a packet path.
fn for_each_packet(rows: &[f32], base: usize, len: usize, size: usize, mut f: impl FnMut(usize, &[Ray])) {
    let mut k = 0;
    while k < len {
        let m = (len - k).min(size);
        let group: [Ray; PACKET] =
            std::array::from_fn(|j| ray_from_row(&rows[8 * (base + k + j.min(m - 1))..][..8]));
        f(k, &group[..m]);
        k += m;
    }
}

/// Closest hits of the rays (rows of 8 floats), in packets of [`Scene::packet_size`] rays.
pub fn trace_closest(scene: &Scene, rays: &[f32]) -> ClosestHits {
    trace_closest_with(scene, rays, scene.packet_size())
}

/// [`trace_closest`] in packets of at most `packet` rays (1: ray by ray).
pub fn trace_closest_with(scene: &Scene, rays: &[f32], packet: usize) -> ClosestHits {
    let n = rays.len() / 8;
    let size = packet.min(scene.packet_size()).clamp(1, PACKET);
    let mut tuv = vec![[f32::INFINITY, 0.0, 0.0]; n];
    let mut ids = vec![[u32::MAX; 2]; n];
    let stats = tuv
        .par_chunks_mut(CHUNK)
        .zip(ids.par_chunks_mut(CHUNK))
        .enumerate()
        .map_init(
            || TraceCtx::new(scene),
            |ctx, (ci, (tuv, ids))| {
                let before = ctx.stats[0];
                for_each_packet(rays, ci * CHUNK, tuv.len(), size, |k, group| {
                    let mut hits = [None; PACKET];
                    if size == 1 || !scene.intersect_packet(group, &mut hits, ctx) {
                        for (h, r) in hits.iter_mut().zip(group) {
                            *h = scene.intersect(r, ctx);
                        }
                    }
                    for (j, h) in hits[..group.len()].iter().enumerate() {
                        if let Some(h) = h {
                            tuv[k + j] = [h.t, h.u, h.v];
                            ids[k + j] = [h.instance, h.prim];
                        }
                    }
                });
                ctx.stats[0].since(&before)
            },
        )
        .reduce(TraceStats::default, |mut a, b| {
            a.add(&b);
            a
        });
    ClosestHits { tuv, ids, stats }
}

/// Occlusion: 1 where something lies within the ray's interval, else 0.
pub fn trace_occluded(scene: &Scene, rays: &[f32]) -> (Vec<u8>, TraceStats) {
    trace_occluded_with(scene, rays, scene.packet_size())
}

/// [`trace_occluded`] in packets of at most `packet` rays (1: ray by ray).
pub fn trace_occluded_with(scene: &Scene, rays: &[f32], packet: usize) -> (Vec<u8>, TraceStats) {
    let n = rays.len() / 8;
    let size = packet.min(scene.packet_size()).clamp(1, PACKET);
    let mut out = vec![0u8; n];
    let stats = out
        .par_chunks_mut(CHUNK)
        .enumerate()
        .map_init(
            || TraceCtx::new(scene),
            |ctx, (ci, chunk)| {
                let before = ctx.stats[0];
                for_each_packet(rays, ci * CHUNK, chunk.len(), size, |k, group| {
                    let mut hits = [None; PACKET];
                    if size > 1 && scene.occluded_packet(group, &mut hits, ctx) {
                        for (o, h) in chunk[k..].iter_mut().zip(&hits[..group.len()]) {
                            *o = h.is_some() as u8;
                        }
                    } else {
                        for (o, r) in chunk[k..].iter_mut().zip(group) {
                            *o = scene.occluded(r, ctx) as u8;
                        }
                    }
                });
                ctx.stats[0].since(&before)
            },
        )
        .reduce(TraceStats::default, |mut a, b| {
            a.add(&b);
            a
        });
    (out, stats)
}
