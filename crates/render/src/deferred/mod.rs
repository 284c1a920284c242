//! The deferred tracer (the thesis's `rt_def`, which here renders): rays are walked through the
//! scene tier (the scene grid, or the instance BVH) and the mesh grids (or treelets) until they
//! reach a non-empty mesh voxel; rays waiting on the same mesh voxel (from any instance of the
//! mesh) form a batch with that voxel's triangles; batches are packed into tasks of at most
//! `task_bytes` and sent to a co-processor. When a task's results come back, its rays move on to
//! their next non-empty voxel, wave after wave, until every ray has hit or left the scene.
//!
//! The walk is the direct tracer's own ([`coray_accel::walk::Walk`], parked between waves): the
//! same voxels with the same intervals, the same stopping rule (a hit before the current voxel's
//! exit is final), the same instance mailbox, and the closest hit is the same total order
//! ([`Hit::precedes`]).
//!
//! The parts: [`stats`] (what it measured), `waves` (a wave's requests sorted by unit, cut into
//! batches and packed into tasks), `pass` (one pass of rays: the first walk, then wave after
//! wave of dispatch and merging). So with a co-processor whose kernel
//! is bit-exact (the CPU one is), every ray gets the same hit as in the direct tracer and the
//! image is identical bit for bit.
//!
//! Overlap (the thesis's ping-pong buffers, 3.2.2): the backend holds two or more tasks at
//! once, so it has the next task while the host merges the answers of the last one; and
//! [`render`] traces its bands of samples in `lanes` host threads sharing the co-processor
//! ([`coray_coproc::lanes`]), so while one band's batches are intersected the host walks
//! another band's rays to their next voxels, sorts and packs them.

use crate::bands::{band_rows, shade_band, trace_band_primary, BandBuffers};
use coray_accel::hit::replaces;
use coray_accel::walk::{Driver, Walk, Walked};
use coray_accel::{Hit, Scene};
use coray_coproc::protocol::{
    encode_task_from, task_batch_bytes, Bundles, Program, TriSource, WireHit, WireRay, BATCH_WORDS,
    HEADER_WORDS, RAY_WORDS, TRI_WORDS,
};
use coray_coproc::{CoprocError, Coprocessor};
use coray_geom::Ray;
use rayon::prelude::*;
use std::time::Instant;

mod pass;
pub mod stats;
mod waves;

use pass::trace_pass;
pub use pass::Scratch;
pub use stats::{BatchRecord, DeferredStats, HostPhases, TaskRecord};
use waves::{plan_wave, sort_requests, Req};

/// Settings of the deferred tracer.
#[derive(Clone, Copy, Debug)]
pub struct DeferredOptions {
    /// The size of a task buffer (the thesis's 8 MB).
    pub task_bytes: usize,
    /// Rays traced together: [`render`] keeps at most this many samples in flight, in `lanes`
    /// bands of at most `pass_rays / lanes` each (on a co-processor that runs on the host's
    /// cores with two or more lanes, smaller where that would leave a lane fewer than two
    /// bands); [`trace`] goes through its rays in passes of this many.
    pub pass_rays: usize,
    /// Host threads of [`render`], each tracing its own bands through the shared co-processor
    /// (1: one band after another, nothing overlapping the co-processor but merging).
    pub lanes: usize,
    /// Let a co-processor that can hold the scene's triangles hold them ([`hold_scene`]), so
    /// that tasks carry only rays (protocol version 2); otherwise every task carries its
    /// batches' triangles (version 1).
    pub hold: bool,
}

impl Default for DeferredOptions {
    fn default() -> Self {
        DeferredOptions { task_bytes: 8 << 20, pass_rays: 1 << 20, lanes: 2, hold: true }
    }
}

/// Each mesh's vertex positions as one slice (9 floats per stored triangle).
fn mesh_positions(scene: &Scene) -> Vec<&[f32]> {
    scene.meshes.iter().map(|m| bytemuck::cast_slice::<[f32; 3], f32>(m.blob.positions())).collect()
}

/// Gives `co` the scene's triangles to hold (mesh `m` of the scene as held mesh `m`), unless it
/// holds them already; returns whether it holds them. Scenes whose meshes are batched by
/// treelet are not held (a treelet's triangles do not lie together in the blob). Call it
/// with no task in flight, before `co` is shared by lanes.
pub fn hold_scene(scene: &Scene, co: &mut dyn Coprocessor) -> bool {
    if scene.meshes.is_empty() || scene.meshes.iter().any(|m| m.treelets.is_some()) {
        return false;
    }
    if holds_scene(scene, co) {
        return true;
    }
    let meshes: Vec<coray_coproc::protocol::HeldMesh> =
        scene.meshes.iter().map(|m| std::sync::Arc::new(m.blob.shared_positions()) as _).collect();
    co.hold(coray_coproc::protocol::Held::new(meshes))
}

/// Whether `co` holds exactly this scene's triangles.
fn holds_scene(scene: &Scene, co: &dyn Coprocessor) -> bool {
    co.held().is_some_and(|h| h.is(&mesh_positions(scene)))
}

/// Traces `rays` (world space) through the scene with the co-processor: closest hits, or with
/// `Program::AnyHit` any hit (occlusion). Returns one answer per ray, and adds to `stats`.
pub fn trace(
    scene: &Scene,
    rays: &[Ray],
    program: Program,
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
) -> Result<Vec<Option<Hit>>, CoprocError> {
    let mut t = Tracer::new(scene, co, opts);
    let hits = t.trace(rays, program);
    stats.absorb(std::mem::take(&mut t.stats));
    hits
}

/// The deferred tracer of one lane: a scene, the co-processor it sends tasks to, its settings,
/// what it measured so far, and the memory it reuses from pass to pass.
pub struct Tracer<'a> {
    pub scene: &'a Scene,
    pub co: &'a mut dyn Coprocessor,
    pub opts: &'a DeferredOptions,
    pub stats: DeferredStats,
    pub scratch: Scratch,
}

impl<'a> Tracer<'a> {
    pub fn new(scene: &'a Scene, co: &'a mut dyn Coprocessor, opts: &'a DeferredOptions) -> Tracer<'a> {
        Tracer { scene, co, opts, stats: DeferredStats::default(), scratch: Scratch::default() }
    }

    /// Closest hits (or with `Program::AnyHit` any hit) of `rays`, one answer per ray.
    pub fn trace(&mut self, rays: &[Ray], program: Program) -> Result<Vec<Option<Hit>>, CoprocError> {
        self.passes(rays, program, (false, |s| &mut s.results))
    }

    /// Which of `rays` are blocked (any hit), as one flag per ray rather than a hit (a byte where
    /// a hit takes 28: shadow rays are the most numerous, and their answers fresh memory in
    /// every band).
    pub fn occluded(&mut self, rays: &[Ray]) -> Result<Vec<bool>, CoprocError> {
        self.passes(rays, Program::AnyHit, (true, |s| &mut s.blocked))
    }

    /// Traces `rays` in passes of `pass_rays`, the answers of each pass left by [`trace_pass`]
    /// (with `flags` as given) in `answers(scratch)`, and returns them all, counting the host's
    /// time.
    fn passes<T: Copy>(
        &mut self,
        rays: &[Ray],
        program: Program,
        (flags, answers): (bool, fn(&mut Scratch) -> &mut Vec<T>),
    ) -> Result<Vec<T>, CoprocError> {
        let t_host = Instant::now();
        let wait_before = self.stats.wait_seconds;
        let mut out = Vec::new();
        for chunk in rays.chunks(self.opts.pass_rays.max(1)) {
            trace_pass(self, chunk, program, flags)?;
            if rays.len() == chunk.len() {
                // One pass: its answers are the answers (no copy into fresh memory).
                out = std::mem::take(answers(&mut self.scratch));
            } else {
                out.reserve_exact(rays.len());
                out.extend_from_slice(answers(&mut self.scratch));
            }
        }
        self.stats.host_seconds += t_host.elapsed().as_secs_f64() - (self.stats.wait_seconds - wait_before);
        Ok(out)
    }
}

/// Renders with the deferred tracer: the image in bands of at most `pass_rays / lanes` samples
/// (on the CPU co-processor with two or more lanes, at least two per lane); per band the
/// primary rays, then all their shadow rays, each traced deferred through `co`. Band `b` goes to lane `b mod lanes`; the lanes run at once on host threads of their own,
/// sharing `co` ([`coray_coproc::lanes`]), and their statistics are joined in lane order, so
/// the image and the figures do not depend on how the lanes' work interleaves. Shading uses the
/// same terms ([`crate::shade::prepare`]) and the same order of additions as the direct tracer,
/// so with a bit-exact co-processor the image is identical. With `dopts.hold`, a co-processor
/// that can hold the scene's triangles is given them first ([`hold_scene`]).
pub fn render(
    scene: &Scene,
    cam: &crate::camera::Camera,
    opts: &crate::direct::RenderOptions,
    dopts: &DeferredOptions,
    co: &mut dyn Coprocessor,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<(coray_formats::hdfb::FloatImage, DeferredStats), CoprocError> {
    // The resumable walk's binary instance tree, built here before the passes' threads walk it
    // (built lazily by the first walk inside them, it would wait on the pool it runs on).
    scene.prepare_walk();
    if dopts.hold {
        hold_scene(scene, co);
    }
    // A reduced-precision co-processor's hits lie less exactly on their surfaces: the shadow
    // rays start further off them.
    let opts = &crate::direct::RenderOptions {
        shadow_offset_scale: opts.shadow_offset_scale.max(crate::shade::offset_scale(co.fraction_bits())),
        ..*opts
    };
    // Bands of at most `pass_rays / lanes` samples, and for a co-processor on the host's own
    // cores with two or more lanes at least two per lane: a lane's later bands reuse its first
    // band's memory, and the lanes' bands overlap from the start. (Smaller bands make smaller
    // batches, which a co-processor across a bus pays for; there a small image stays one band,
    // as the thesis batched the whole image.)
    let lanes = dopts.lanes.max(1);
    let samples =
        cam.width as usize * cam.height as usize * (cam.samples_per_side * cam.samples_per_side) as usize;
    let least = if lanes > 1 && co.runs_on_host() { samples.div_ceil(2 * lanes) } else { usize::MAX };
    let rows = band_rows(cam, (dopts.pass_rays / lanes).min(least));
    let mut image = coray_formats::hdfb::FloatImage::new(cam.width, cam.height, 3);
    let row_len = (cam.width * 3) as usize;
    let bands: Vec<(u32, &mut [f32])> = image
        .data
        .chunks_mut(rows as usize * row_len)
        .enumerate()
        .map(|(b, band)| (b as u32 * rows, band))
        .collect();
    let lanes = dopts.lanes.clamp(1, bands.len().max(1));
    let mut per_lane: Vec<Vec<(u32, &mut [f32])>> = (0..lanes).map(|_| Vec::new()).collect();
    for (b, band) in bands.into_iter().enumerate() {
        per_lane[b % lanes].push(band);
    }
    // One lane's bands, traced through `co`.
    let lane = |co: &mut dyn Coprocessor, bands: Vec<(u32, &mut [f32])>| {
        let mut t = Tracer::new(scene, co, dopts);
        t.stats.lanes = 1;
        let mut bufs = BandBuffers::default();
        for (y0, band) in bands {
            let y1 = y0 + (band.len() / row_len) as u32;
            let mut primary = |rays: &[Ray], _first: u64| t.trace(rays, Program::ClosestHit);
            let hits = trace_band_primary(cam, y0, y1, &mut primary, &mut bufs.rays)?;
            let mut shadow = |rays: &[Ray]| t.occluded(rays);
            shade_band(scene, cam, opts, y0, y1, &bufs.rays, &hits, &mut shadow, band, &mut bufs.shadow)?;
            t.scratch.recycle(hits);
            progress(((y1 - y0) * cam.width) as u64);
        }
        Ok::<_, CoprocError>(t.stats)
    };
    let results: Vec<Result<DeferredStats, CoprocError>> = if lanes == 1 {
        per_lane.into_iter().map(|bands| lane(co, bands)).collect()
    } else {
        coray_coproc::lanes::with_lanes(co, lanes, |handles| {
            std::thread::scope(|s| {
                let running: Vec<_> = handles
                    .into_iter()
                    .zip(per_lane)
                    .map(|(mut h, bands)| s.spawn(move || lane(&mut h, bands)))
                    .collect();
                running
                    .into_iter()
                    .map(|r| r.join().expect("a lane of the deferred tracer panicked"))
                    .collect()
            })
        })
    };
    let mut stats = DeferredStats::default();
    for r in results {
        stats.absorb(r?);
    }
    Ok((image, stats))
}
