//! The ray-query interface behind `coray trace`: many rays in, hits out, in parallel.

use coray_accel::bvh::{PacketHits, PacketRays, MAX_PACKET};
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

/// How many packets ahead [`for_each_packet`] asks for the rows it will read.
const AHEAD: usize = 4;

/// Calls `f(k, rows)` for the rays `[base + k, base + k + size)` of `[base, base + len)` (rows
/// of 8 floats), in groups of `size` neighbours (the last group may be shorter; `size <= 16`):
/// the packets the scene traces together where it has a packet path.
#[inline(always)]
fn for_each_packet(rows: &[f32], base: usize, len: usize, size: usize, mut f: impl FnMut(usize, &[f32])) {
    let mut k = 0;
    while k < len {
        let m = (len - k).min(size);
        // The rows AHEAD packets on (of those this call reads) start on their way from memory
        // now: the walk's own fetches keep the hardware's stream prefetch from keeping up.
        let (ahead, end) = (8 * (base + k + AHEAD * size), 8 * (base + len));
        if ahead < end {
            let floats = (8 * size).min(end - ahead);
            coray_accel::bvh::wide::prefetch_bytes(rows[ahead..].as_ptr() as *const u8, 4 * floats);
        }
        f(k, &rows[8 * (base + k)..8 * (base + k + m)]);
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
    let (mut tuv, mut ids) = (answers::<[f32; 3]>(n), answers::<[u32; 2]>(n));
    let stats = trace_closest_into(scene, rays, packet, &mut tuv, &mut ids);
    ClosestHits { tuv, ids, stats }
}

/// [`trace_closest_with`] into the caller's arrays (one entry per ray, every entry written,
/// misses included), so that a caller streaming blocks of rays reuses them: fresh arrays of
/// this size fault in a page at a time (about a tenth of a miss-heavy trace's time).
pub fn trace_closest_into(
    scene: &Scene,
    rays: &[f32],
    packet: usize,
    tuv: &mut [[f32; 3]],
    ids: &mut [[u32; 2]],
) -> TraceStats {
    let n = rays.len() / 8;
    assert!(tuv.len() == n && ids.len() == n, "{n} rays, {} and {} answers", tuv.len(), ids.len());
    let size = packet.min(scene.packet_size()).clamp(1, MAX_PACKET);
    tuv.par_chunks_mut(CHUNK)
        .zip(ids.par_chunks_mut(CHUNK))
        .enumerate()
        .map_init(
            || TraceCtx::new(scene),
            |ctx, (ci, (tuv, ids))| {
                let before = ctx.stats[0];
                let (mut packet, mut hits) = (PacketRays::empty(), PacketHits::MISS);
                for_each_packet(rays, ci * CHUNK, tuv.len(), size, |k, group| {
                    let (tuv, ids) = (&mut tuv[k..k + group.len() / 8], &mut ids[k..k + group.len() / 8]);
                    if size > 1 && {
                        packet.load_rows(group);
                        scene.intersect_packet_soa(&packet, &mut hits, ctx)
                    } {
                        hits.write_closest(tuv, ids);
                    } else {
                        for (j, row) in group.chunks_exact(8).enumerate() {
                            (tuv[j], ids[j]) = match scene.intersect(&ray_from_row(row), ctx) {
                                Some(h) => ([h.t, h.u, h.v], [h.instance, h.prim]),
                                None => MISS,
                            };
                        }
                    }
                });
                ctx.stats[0].since(&before)
            },
        )
        .reduce(TraceStats::default, |mut a, b| {
            a.add(&b);
            a
        })
}

/// A zeroed array for `n` answers, which the tracing threads fault in as they write. A large
/// one is asked to live on huge pages (Linux, where transparent huge pages are on `madvise`): a
/// fresh array is otherwise faulted in 4 KiB at a time, which took about a third of the time of
/// tracing 7.7 M coherent rays into new arrays (the Python package's queries, which return new
/// arrays every call).
fn answers<T: Clone + Default>(n: usize) -> Vec<T> {
    // `vec!` of zeroes is `calloc`: fresh pages from the kernel, not touched here.
    let v = vec![T::default(); n];
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let (start, len) = (v.as_ptr() as usize, std::mem::size_of_val(&v[..]));
        let first = start.next_multiple_of(HUGE);
        if len >= 4 * HUGE && first < start + len {
            // SAFETY: the range lies inside the vector's allocation; MADV_HUGEPAGE changes only
            // how the kernel backs the pages, never their contents.
            unsafe {
                libc::madvise(
                    first as *mut libc::c_void,
                    (start + len - first) / HUGE * HUGE,
                    libc::MADV_HUGEPAGE,
                )
            };
        }
    }
    v
}

/// Rows of 8 floats grouped by the octant of their direction (the signs of x, y, z), keeping
/// their order within each: `order[j]` is the row that lands at place `j` of `sorted`.
fn by_octant(rows: &[f32], order: &mut Vec<u32>, sorted: &mut Vec<f32>) {
    let n = rows.len() / 8;
    let octant = |r: &[f32]| {
        (r[4].is_sign_negative() as usize)
            | (r[5].is_sign_negative() as usize) << 1
            | (r[6].is_sign_negative() as usize) << 2
    };
    let mut start = [0u32; 9];
    for r in rows.chunks_exact(8) {
        start[octant(r) + 1] += 1;
    }
    for k in 0..8 {
        start[k + 1] += start[k];
    }
    order.resize(n, 0);
    for (i, r) in rows.chunks_exact(8).enumerate() {
        let o = octant(r);
        order[start[o] as usize] = i as u32;
        start[o] += 1;
    }
    sorted.resize(rows.len(), 0.0);
    for (j, &i) in order.iter().enumerate() {
        sorted[8 * j..8 * j + 8].copy_from_slice(&rows[8 * i as usize..8 * i as usize + 8]);
    }
}

/// What a miss writes: `t = inf`, ids `u32::MAX`.
const MISS: ([f32; 3], [u32; 2]) = ([f32::INFINITY, 0.0, 0.0], [u32::MAX; 2]);

/// Occlusion: 1 where something lies within the ray's interval, else 0.
pub fn trace_occluded(scene: &Scene, rays: &[f32]) -> (Vec<u8>, TraceStats) {
    trace_occluded_with(scene, rays, scene.packet_size())
}

/// [`trace_occluded`] in packets of at most `packet` rays (1: ray by ray).
pub fn trace_occluded_with(scene: &Scene, rays: &[f32], packet: usize) -> (Vec<u8>, TraceStats) {
    let mut out = answers::<u8>(rays.len() / 8);
    let stats = trace_occluded_into(scene, rays, packet, &mut out);
    (out, stats)
}

/// [`trace_occluded_with`] into the caller's array (one entry per ray, every entry written).
pub fn trace_occluded_into(scene: &Scene, rays: &[f32], packet: usize, out: &mut [u8]) -> TraceStats {
    let n = rays.len() / 8;
    assert!(out.len() == n, "{n} rays, {} answers", out.len());
    let size = packet.min(scene.packet_size()).clamp(1, MAX_PACKET);
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .map_init(
            || (TraceCtx::new(scene), (Vec::new(), Vec::new())),
            |(ctx, local), (ci, chunk)| {
                let before = ctx.stats[0];
                let (mut packet, mut hits) = (PacketRays::empty(), PacketHits::MISS);
                // The chunk's rays grouped by direction octant (in order within each): shadow
                // rays of neighbouring points towards different lights come interleaved, and a
                // packet of one octant's rays walks the tree together. Each ray's answer goes
                // back to its own place, so the order never shows.
                let base = ci * CHUNK;
                let (order, sorted) = (&mut local.0, &mut local.1);
                by_octant(&rays[8 * base..8 * (base + chunk.len())], order, sorted);
                let mut sorted_out = [0u8; CHUNK];
                for_each_packet(sorted, 0, chunk.len(), size, |k, group| {
                    let out = &mut sorted_out[k..k + group.len() / 8];
                    if size > 1 && {
                        packet.load_rows(group);
                        scene.occluded_packet_soa(&packet, &mut hits, ctx)
                    } {
                        for (j, o) in out.iter_mut().enumerate() {
                            *o = hits.is_hit(j) as u8;
                        }
                    } else {
                        for (o, row) in out.iter_mut().zip(group.chunks_exact(8)) {
                            *o = scene.occluded(&ray_from_row(row), ctx) as u8;
                        }
                    }
                });
                for (j, &i) in order.iter().enumerate() {
                    chunk[i as usize] = sorted_out[j];
                }
                ctx.stats[0].since(&before)
            },
        )
        .reduce(TraceStats::default, |mut a, b| {
            a.add(&b);
            a
        })
}

/// One hit of [`trace_all`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AllHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub instance: u32,
    /// The source triangle id within its mesh.
    pub prim: u32,
}

/// Every hit along each ray (rows of 8 floats), nearest first, at most `max_hits` per ray:
/// closest-hit queries one after another, each starting just past the last hit's `t` (the next
/// float up). Triangles hit at exactly the same `t` (a ray through a shared edge or vertex, or
/// coincident faces) give one hit, the one the tie rule picks, so a ray through an edge of a
/// closed mesh counts one crossing there where both triangles round to the same `t`.
pub fn trace_all(scene: &Scene, rays: &[f32], max_hits: usize) -> Vec<Vec<AllHit>> {
    rays.par_chunks(8 * 1024)
        .map_init(
            || TraceCtx::new(scene),
            |ctx, chunk| {
                chunk
                    .chunks_exact(8)
                    .map(|row| {
                        let mut ray = ray_from_row(row);
                        let mut out = Vec::new();
                        while out.len() < max_hits {
                            let Some(h) = scene.intersect(&ray, ctx) else { break };
                            out.push(AllHit { t: h.t, u: h.u, v: h.v, instance: h.instance, prim: h.prim });
                            ray.tmin = h.t.next_up();
                            if !(ray.tmin <= ray.tmax) {
                                break;
                            }
                        }
                        out
                    })
                    .collect::<Vec<_>>()
            },
        )
        .flatten()
        .collect()
}
