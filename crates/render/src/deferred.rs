//! The deferred tracer (the thesis's `rt_def`, which here renders): rays are walked through the
//! scene grid and the mesh grids until they reach a non-empty mesh voxel; rays waiting on the
//! same mesh voxel (from any instance of the mesh) form a batch with that voxel's triangles;
//! batches are packed into tasks of at most `task_bytes` and sent to a co-processor. When a
//! task's results come back, its rays move on to their next non-empty voxel, wave after wave,
//! until every ray has hit or left the scene.
//!
//! The walk is the direct tracer's, step for step: the same [`Dda`] values, the same stopping
//! rule (a hit before the current voxel's exit is final), the same instance mailbox, and the
//! closest hit is the same total order ([`Hit::precedes`]). So with a co-processor whose kernel
//! is bit-exact (the CPU one is), every ray gets the same hit as in the direct tracer and the
//! image is identical bit for bit.
//!
//! Overlap (the thesis's ping-pong buffers, 3.2.2): the backend holds two or more tasks at
//! once, so it has the next task while the host merges the answers of the last one; and
//! [`render`] traces its bands of samples in `lanes` host threads sharing the co-processor
//! ([`coray_coproc::lanes`]), so while one band's batches are intersected the host walks
//! another band's rays to their next voxels, sorts and packs them.

use coray_accel::bvh::wide::cull_limit;
use coray_accel::grid::Dda;
use coray_accel::{Hit, Scene};
use coray_coproc::protocol::{
    encode_task_from, task_batch_bytes, Bundles, Program, TriSource, WireHit, WireRay, BATCH_WORDS,
    HEADER_WORDS, RAY_WORDS, TRI_WORDS,
};
use coray_coproc::{BatchCycles, CoprocError, Coprocessor};
use coray_geom::Ray;
use rayon::prelude::*;
use std::time::Instant;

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

/// One batch as sent (after any split to fit the buffer). A render records hundreds of
/// thousands, so the rarely present cycle counts are boxed (24 bytes a record, not 64).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BatchRecord {
    pub program: Program,
    pub wave: u32,
    pub rays: u32,
    pub tris: u32,
    /// Its clock cycles by phase, from a cycle-accurate co-processor (the RTL simulation).
    pub cycles: Option<Box<BatchCycles>>,
}

/// One task as sent and returned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskRecord {
    pub program: Program,
    pub batches: u32,
    pub rays: u32,
    pub tris: u32,
    pub bytes_in: u64,
    pub bytes_out: u64,
    pub tests: u64,
    pub busy_seconds: f64,
    /// Clock cycles from start to done and by phase, from a cycle-accurate co-processor.
    pub cycles: Option<(u64, BatchCycles)>,
}

/// What the deferred tracer did: the thesis's table 3 and more.
#[derive(Clone, Debug, Default)]
pub struct DeferredStats {
    pub batches: Vec<BatchRecord>,
    pub tasks: Vec<TaskRecord>,
    /// Waves per program (the most over passes).
    pub waves: [u32; 2],
    /// Distinct (mesh, voxel) batches of primary rays before any split, summed over passes and waves.
    pub primary_voxels: u64,
    /// Host time walking rays, building and decoding tasks, and waiting for the co-processor.
    pub host_seconds: f64,
    pub wait_seconds: f64,
    /// Mesh voxels and scene voxels the host walked through.
    pub mesh_voxels: u64,
    pub scene_voxels: u64,
    /// Largest batch in bytes (control word, rays, triangles), before any split.
    pub largest_batch_bytes: u64,
    /// Bytes of triangles the co-processor held for the tasks (0: every task carried its
    /// batches' triangles).
    pub held_bytes: u64,
    /// The batch unit: `"voxel"`, or `"treelet"` where the scene's meshes are cut into treelets.
    pub unit: &'static str,
    /// Host threads (lanes) that traced bands at once; the host and wait times are their sums.
    pub lanes: u32,
    /// Where the host time went (summed over lanes like `host_seconds`).
    pub host_phases: HostPhases,
}

/// The host's time by step of a wave, in seconds (the parts of
/// [`DeferredStats::host_seconds`]; what is left is bookkeeping between them).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HostPhases {
    /// Walking rays to the voxel they wait on next (with the first wave's ray setup), merging
    /// the answers of the last wave into them.
    pub walk: f64,
    /// Sorting a wave's requests by (mesh, voxel).
    pub sort: f64,
    /// Cutting batches and packing them into tasks.
    pub plan: f64,
    /// Encoding tasks (copying rays and triangles into the buffers).
    pub encode: f64,
    /// Taking in the answers of returned tasks.
    pub merge: f64,
}

impl HostPhases {
    /// The steps as `(key, label, seconds)`, in the order the tables and the JSON give them.
    pub fn steps(&self) -> [(&'static str, &'static str, f64); 5] {
        [
            ("walk", "walking rays, merging answers", self.walk),
            ("sort", "sorting requests", self.sort),
            ("plan", "cutting batches, planning tasks", self.plan),
            ("encode", "encoding tasks", self.encode),
            ("merge", "taking in results", self.merge),
        ]
    }

    fn add(&mut self, o: &HostPhases) {
        self.walk += o.walk;
        self.sort += o.sort;
        self.plan += o.plan;
        self.encode += o.encode;
        self.merge += o.merge;
    }
}

impl DeferredStats {
    /// Adds another lane's statistics (its batches and tasks after these).
    pub fn absorb(&mut self, o: DeferredStats) {
        if self.batches.is_empty() {
            self.batches = o.batches;
        } else {
            self.batches.extend(o.batches);
        }
        self.tasks.extend(o.tasks);
        for k in 0..2 {
            self.waves[k] = self.waves[k].max(o.waves[k]);
        }
        self.primary_voxels += o.primary_voxels;
        self.host_seconds += o.host_seconds;
        self.wait_seconds += o.wait_seconds;
        self.mesh_voxels += o.mesh_voxels;
        self.scene_voxels += o.scene_voxels;
        self.largest_batch_bytes = self.largest_batch_bytes.max(o.largest_batch_bytes);
        self.held_bytes = self.held_bytes.max(o.held_bytes);
        if self.unit.is_empty() {
            self.unit = o.unit;
        }
        self.lanes += o.lanes;
        self.host_phases.add(&o.host_phases);
    }
}

#[derive(Clone, Copy, Debug)]
struct InstWalk {
    ii: u32,
    mesh: u32,
    /// The closest hit's distance when the ray entered the instance: the interval end of its
    /// ray in the mesh's space ([`InstWalk::mray`], remade when needed rather than kept).
    entry_tmax: f32,
    /// The walk through the mesh grid (`None` where the mesh is batched by treelet).
    dda: Option<Dda>,
    /// The batch unit the ray waits on (or waited on last): a mesh voxel and its exit, or a
    /// treelet and its entry distance.
    voxel: u32,
    t_exit: f32,
}

impl InstWalk {
    /// The ray in the mesh's space, as made when it entered the instance (the same transform
    /// of the same values, so the same bits).
    fn mray(&self, scene: &Scene, ray: &Ray) -> Ray {
        scene.instances[self.ii as usize].object_from_world.apply_ray(&Ray { tmax: self.entry_tmax, ..*ray })
    }
}

/// The instances of the scene voxel a ray is in (the voxel is the scene walk's current one).
#[derive(Clone, Copy, Debug)]
struct SceneStep {
    t_exit: f32,
    item: u32,
    end: u32,
}

/// A ray's place in the two-tier walk, kept between waves (a few hundred bytes: what can be
/// remade from the rest is not kept).
#[derive(Clone, Copy, Debug)]
struct RayState {
    ray: Ray,
    best: Option<Hit>,
    dda: Option<Dda>,
    prev: Option<[u32; 3]>,
    step: Option<SceneStep>,
    inst: Option<InstWalk>,
    done: bool,
}

/// Mesh voxels and scene voxels a walk went through.
type Walked = [u64; 2];

impl RayState {
    fn new(scene: &Scene, ray: Ray) -> RayState {
        let valid = ray.origin.is_finite() && ray.dir.is_finite() && !ray.tmin.is_nan() && !ray.tmax.is_nan();
        let dda = if valid { scene.grid.as_ref().and_then(|g| g.geom.start(&ray)) } else { None };
        RayState { ray, best: None, done: dda.is_none(), dda, prev: None, step: None, inst: None }
    }

    /// The end of the ray's interval: its closest hit so far, else its own end.
    fn tmax(&self) -> f32 {
        self.best.map_or(self.ray.tmax, |b| b.t)
    }

    /// Applies the co-processor's answer for the voxel this ray waited on: `(t, u, v, index of
    /// the triangle within the voxel)`.
    fn apply(&mut self, scene: &Scene, any: bool, hit: Option<(f32, f32, f32, u32)>) {
        let w = self.inst.as_mut().expect("a waiting ray is inside an instance");

        if let Some((t, u, v, idx)) = hit {
            let mesh = &scene.meshes[w.mesh as usize];
            let stored = unit_stored(mesh, w.voxel, idx);
            let h = Hit { t, u, v, instance: w.ii, stored, prim: mesh.blob.prim_ids()[stored as usize] };
            if any {
                self.best = Some(h);
                self.done = true;
            } else if self.best.is_none_or(|b| h.precedes(&b)) {
                self.best = Some(h);
            }
        }
    }

    /// Walks on until the ray waits on a non-empty mesh voxel (returns `(mesh, voxel)`) or is
    /// done (returns `None`), counting the voxels it goes through into `n`. Mirrors
    /// `Scene::trace_inner` and `Mesh::intersect`.
    fn advance(&mut self, scene: &Scene, n: &mut Walked) -> Option<(u32, u32)> {
        if self.done {
            return None;
        }
        let grid = scene.grid.as_ref().expect("rays are only walked in scenes with a grid");
        'walk: loop {
            let tmax = self.tmax();
            // Inside an instance: the mesh grid.
            if let Some(w) = self.inst.as_mut() {
                let mesh = &scene.meshes[w.mesh as usize];
                if let Some(tl) = &mesh.treelets {
                    // The next treelet in (entry, id) order within the cull limit of the
                    // closest hit so far (the BVH tracers' limit), or out of the instance.
                    let after = (w.voxel != u32::MAX).then_some((w.t_exit, w.voxel));
                    match tl.next(&w.mray(scene, &self.ray), after, cull_limit(tmax)) {
                        None => {
                            self.inst = None;
                            continue 'walk;
                        }
                        Some((t, k)) => {
                            n[0] += 1;
                            (w.voxel, w.t_exit) = (k, t);
                            return Some((w.mesh, k));
                        }
                    }
                }
                let dda = w.dda.as_mut().expect("a mesh batched by voxel has a grid walk");
                if w.voxel != u32::MAX {
                    // Leaving the voxel the ray waited on, or an empty one: a hit before its exit
                    // is final.
                    if tmax <= w.t_exit {
                        self.inst = None;
                        continue 'walk;
                    }
                    dda.shorten(tmax);
                }
                match dda.next(&mesh.grid) {
                    None => {
                        self.inst = None;
                        continue 'walk;
                    }
                    Some(s) => {
                        n[0] += 1;
                        let vi = mesh.grid.index(s.voxel) as u32;
                        w.voxel = vi;
                        w.t_exit = s.t_exit;
                        if mesh.cells[vi as usize].count > 0 {
                            return Some((w.mesh, vi));
                        }
                        continue 'walk;
                    }
                }
            }
            // In a scene voxel: the next instance.
            if let Some(st) = self.step.as_mut() {
                while st.item < st.end {
                    let ii = grid.items[st.item as usize];
                    st.item += 1;
                    if grid.seen_before(ii, self.prev) {
                        continue;
                    }
                    let inst = &scene.instances[ii as usize];
                    let wr = Ray { tmax, ..self.ray };
                    if inst.world_bounds.intersect_ray(&wr).is_none() {
                        continue;
                    }
                    let mray = inst.object_from_world.apply_ray(&wr);
                    let mesh = &scene.meshes[inst.mesh as usize];
                    let dda = if mesh.treelets.is_some() { None } else { mesh.grid.start(&mray) };
                    if dda.is_some() || mesh.treelets.is_some() {
                        self.inst = Some(InstWalk {
                            ii,
                            mesh: inst.mesh,
                            entry_tmax: tmax,
                            dda,
                            voxel: u32::MAX,
                            t_exit: 0.0,
                        });
                        continue 'walk;
                    }
                }
                let st = *st;
                if tmax <= st.t_exit {
                    self.done = true;
                    return None;
                }
                let dda = self.dda.as_mut().expect("walking");
                dda.shorten(tmax);
                self.prev = Some(dda.voxel());
                self.step = None;
            }
            // The next scene voxel.
            match self.dda.as_mut().and_then(|d| d.next(&grid.geom)) {
                None => {
                    self.done = true;
                    return None;
                }
                Some(s) => {
                    n[1] += 1;
                    let vi = grid.geom.index(s.voxel);
                    self.step = Some(SceneStep {
                        t_exit: s.t_exit,
                        item: grid.offsets[vi],
                        end: grid.offsets[vi + 1],
                    });
                }
            }
        }
    }

    fn wire(&self, scene: &Scene) -> WireRay {
        let w = self.inst.as_ref().expect("waiting");
        let m = w.mray(scene, &self.ray);
        WireRay { origin: m.origin.to_array(), dir: m.dir.to_array(), tmin: self.ray.tmin, tmax: self.tmax() }
    }
}

/// The batch units of a mesh: its treelets where it has them, else its grid's voxels.
fn unit_count(mesh: &coray_accel::Mesh) -> u32 {
    mesh.treelets.as_ref().map_or(mesh.cells.len(), |t| t.len()) as u32
}

/// Triangles in batch unit `u` of a mesh.
fn unit_tris(mesh: &coray_accel::Mesh, u: u32) -> usize {
    match &mesh.treelets {
        Some(t) => t.triangles(u).len(),
        None => mesh.cells[u as usize].count as usize / 3,
    }
}

/// The stored triangle (blob index) of triangle `j` of batch unit `u`.
fn unit_stored(mesh: &coray_accel::Mesh, u: u32, j: u32) -> u32 {
    match &mesh.treelets {
        Some(t) => t.triangles(u)[j as usize],
        None => mesh.cells[u as usize].first / 3 + j,
    }
}

/// A raw pointer shared by the threads of one parallel step, each using distinct elements.
#[derive(Clone, Copy)]
struct Shared<T>(*mut T);
// SAFETY: used only where every thread touches distinct elements (see its uses).
unsafe impl<T> Send for Shared<T> {}
unsafe impl<T> Sync for Shared<T> {}
impl<T> Shared<T> {
    /// # Safety
    /// `i` must be in bounds and no other thread may use element `i` at the same time.
    unsafe fn at(self, i: usize) -> *mut T {
        self.0.add(i)
    }
}

/// A piece of a batch in a task: which rays (a range of the wave's sorted requests) and which
/// of the voxel's triangles.
#[derive(Clone, Copy, Debug)]
struct Part {
    key: u64,
    req_start: u32,
    req_end: u32,
    tri_start: u32,
    tri_end: u32,
}

#[derive(Default)]
struct TaskPlan {
    parts: Vec<Part>,
    /// The index of its first part's record in `DeferredStats::batches`.
    first_record: usize,
    rays: u32,
    tris: u32,
}

/// The merged answer for each waiting ray: `(t, u, v, triangle index within the voxel)`,
/// lowest `(t, index)` first.
#[derive(Clone, Copy, Default)]
struct Acc {
    hit: Option<(f32, f32, f32, u32)>,
}

fn merge(acc: &mut Acc, r: &WireHit, tri_base: u32, any: bool) {
    if !r.is_hit() {
        return;
    }
    let idx = tri_base + r.index;
    let better = match acc.hit {
        None => true,
        Some(_) if any => false,
        Some((t, _, _, i)) => r.t < t || (r.t == t && idx < i),
    };
    if better {
        acc.hit = Some((r.t, r.u, r.v, idx));
    }
}

/// Traces `rays` (world space) through the scene with the co-processor: closest hits, or with
/// `Program::AnyHit` any hit (occlusion). Returns one answer per ray.
pub fn trace(
    scene: &Scene,
    rays: &[Ray],
    program: Program,
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
) -> Result<Vec<Option<Hit>>, CoprocError> {
    trace_with(&mut Scratch::default(), scene, rays, program, co, opts, stats)
}

/// Memory the deferred tracer reuses from pass to pass and wave to wave (the rays' walk states
/// are a few hundred bytes each, a wave's requests tens of megabytes: allocating them afresh
/// each time costs page faults).
#[derive(Default)]
pub struct Scratch {
    /// The pass's rays that wait on voxels, per run of at most `REQ_CHUNK` rays (rays done at
    /// once, most of them missing everything, get no walk state); ray `k` of run `c` to wait
    /// is slot `c << SLOT_BITS | k`.
    waiting: Vec<Vec<Waiting>>,
    /// The pass's answers, one per ray.
    results: Vec<Option<Hit>>,
    /// The same as flags ([`occluded_with`]).
    blocked: Vec<bool>,
    spare: Vec<Vec<u32>>,
    /// A wave's requests as made, in runs of `REQ_CHUNK` rays, one per parallel job.
    made: Vec<Vec<Req>>,
    /// The same, sorted by (mesh, voxel).
    sorted: Vec<Req>,
    /// The waiting rays of the wave (slots), in ascending order.
    order: Vec<u32>,
    counts: Vec<u32>,
}

impl Scratch {
    /// Takes back an answer vector [`trace_with`] returned, once its answers are used, so the
    /// next pass fills memory already backed rather than fresh pages.
    pub fn recycle(&mut self, answers: Vec<Option<Hit>>) {
        if answers.capacity() > self.results.capacity() {
            self.results = answers;
        }
    }
}

/// Memory a band loop reuses from band to band: the camera rays and the shadow rays (tens of
/// megabytes a band at the thesis's setting).
#[derive(Default)]
struct BandBuffers {
    rays: Vec<Ray>,
    shadow: ShadowBuffers,
}

#[derive(Default)]
struct ShadowBuffers {
    /// Each row's shadow rays, and where each sample's start.
    rows: Vec<(Vec<Ray>, Vec<u32>)>,
    /// All of them, in sample order.
    rays: Vec<Ray>,
}

/// Rays per job when a wave's rays are walked on to their next voxel, and per run of
/// [`Scratch::waiting`].
const SLOT_BITS: u32 = 12;
const REQ_CHUNK: usize = 1 << SLOT_BITS;
/// The fewest rays per run of a pass's first walk.
const MIN_RUN: usize = 256;

/// The run and the place in it of a waiting ray's slot.
fn slot_parts(i: u32) -> (usize, usize) {
    ((i >> SLOT_BITS) as usize, i as usize & (REQ_CHUNK - 1))
}

/// A ray that waits on voxels: its walk state, the answer merged for the voxel it waits on, and
/// its index in the pass.
#[derive(Clone, Copy)]
struct Waiting {
    state: RayState,
    acc: Acc,
    ray: u32,
}

// Every ray that waits keeps one between waves (a million or more per band at the thesis's
// setting), so its size is memory first touched in every render: keep it from growing back.
const _: () = assert!(std::mem::size_of::<Waiting>() <= 240);

/// [`trace`] with reusable memory.
pub fn trace_with(
    scratch: &mut Scratch,
    scene: &Scene,
    rays: &[Ray],
    program: Program,
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
) -> Result<Vec<Option<Hit>>, CoprocError> {
    passes(scratch, scene, rays, program, co, opts, stats, (false, |s| &mut s.results))
}

/// Which of `rays` are blocked (any hit, as [`trace_with`] with `Program::AnyHit`), as one
/// flag per ray rather than a hit (a byte where a hit takes 28: shadow rays are the most
/// numerous, and their answers fresh memory in every band).
pub fn occluded_with(
    scratch: &mut Scratch,
    scene: &Scene,
    rays: &[Ray],
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
) -> Result<Vec<bool>, CoprocError> {
    passes(scratch, scene, rays, Program::AnyHit, co, opts, stats, (true, |s| &mut s.blocked))
}

/// Traces `rays` in passes of `pass_rays`, the answers of each pass left by [`trace_pass`] (with
/// `flags` as given) in `answers(scratch)`, and returns them all, counting the host's time.
#[allow(clippy::too_many_arguments)]
fn passes<T: Copy>(
    scratch: &mut Scratch,
    scene: &Scene,
    rays: &[Ray],
    program: Program,
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
    (flags, answers): (bool, fn(&mut Scratch) -> &mut Vec<T>),
) -> Result<Vec<T>, CoprocError> {
    let t_host = Instant::now();
    let wait_before = stats.wait_seconds;
    let mut out = Vec::new();
    for chunk in rays.chunks(opts.pass_rays.max(1)) {
        trace_pass(scratch, scene, chunk, program, co, opts, stats, flags)?;
        if rays.len() == chunk.len() {
            // One pass: its answers are the answers (no copy into fresh memory).
            out = std::mem::take(answers(scratch));
        } else {
            out.reserve_exact(rays.len());
            out.extend_from_slice(answers(scratch));
        }
    }
    stats.host_seconds += t_host.elapsed().as_secs_f64() - (stats.wait_seconds - wait_before);
    Ok(out)
}

/// A ray's request for a mesh voxel: `(mesh << 32 | voxel, its slot in
/// [`Scratch::waiting`], the ray as sent)`.
type Req = (u64, u32, WireRay);

/// Sorts a wave's requests (`made`, in runs) by (mesh, voxel) into `out`, keeping the ray
/// order within a voxel (the slots ascend through `made`, so this is the order by (mesh, voxel,
/// slot)); the order depends only on the requests. `base[m]` is mesh `m`'s first voxel in one
/// numbering of all meshes' voxels.
///
/// With `parallel`, a large wave is counted and scattered in parallel: the runs in as many
/// groups as threads, each group counting its requests per voxel and writing them to the
/// places those counts give it (after the earlier groups' requests for the same voxel); else
/// in one group, on this thread. A small one (a few thousand requests, or far fewer than
/// voxels, where counting would mostly clear and add up empty counts) is sorted by comparison.
fn sort_requests(made: &[Vec<Req>], base: &[u32], parallel: bool, counts: &mut Vec<u32>, out: &mut Vec<Req>) {
    let total = *base.last().unwrap_or(&0) as usize;
    let dense = |key: u64| (base[(key >> 32) as usize] + (key & 0xffff_ffff) as u32) as usize;
    let n: usize = made.iter().map(Vec::len).sum();
    out.clear();
    // Exactly what is needed (a growing vector would keep up to twice that, pass after pass).
    out.reserve_exact(n);
    if n < SORT_SMALL.max(total / 16) {
        out.extend(made.iter().flatten().copied());
        out.sort_unstable_by_key(|r| (r.0, r.1));
        return;
    }
    // The runs in groups of about equal requests, one per thread.
    let groups = if parallel { rayon::current_num_threads().clamp(1, made.len().max(1)) } else { 1 };
    let mut bounds = vec![0usize];
    let mut acc = 0usize;
    for (i, m) in made.iter().enumerate() {
        acc += m.len();
        if acc * groups >= n * bounds.len() && bounds.len() < groups {
            bounds.push(i + 1);
        }
    }
    bounds.push(made.len());
    bounds.dedup();
    let g = bounds.len() - 1;
    counts.clear();
    counts.resize(g * total, 0);
    counts.par_chunks_mut(total).zip(bounds.par_windows(2)).for_each(|(c, w)| {
        for r in made[w[0]..w[1]].iter().flatten() {
            c[dense(r.0)] += 1;
        }
    });
    // Each group's first place per voxel: voxel-major, then group.
    let mut at = 0u32;
    for d in 0..total {
        for k in 0..g {
            let c = &mut counts[k * total + d];
            let here = *c;
            *c = at;
            at += here;
        }
    }
    let dst = Shared(out.spare_capacity_mut().as_mut_ptr());
    counts.par_chunks_mut(total).zip(bounds.par_windows(2)).for_each(|(c, w)| {
        for r in made[w[0]..w[1]].iter().flatten() {
            let d = dense(r.0);
            // SAFETY: the places are a permutation of 0..n (each request counted once, each
            // group's places for a voxel after the earlier groups'), within the reserved n.
            unsafe { (*dst.at(c[d] as usize)).write(*r) };
            c[d] += 1;
        }
    });
    // SAFETY: all n places were written above.
    unsafe { out.set_len(n) };
}

/// Below this many requests a wave is sorted by comparison.
const SORT_SMALL: usize = 4096;

/// Cuts a wave's sorted requests into batches (one per mesh voxel, split where a batch does not
/// fit an empty task) and packs them into tasks of at most `budget` bytes.
///
/// With `held` triangles a batch takes only its rays' room, so it is never split by triangles.
#[allow(clippy::too_many_arguments)]
fn plan_wave(
    scene: &Scene,
    reqs: &[Req],
    bundles: Bundles,
    budget: usize,
    max_batch_rays: usize,
    held: bool,
    program: Program,
    wave: u32,
    stats: &mut DeferredStats,
) -> Vec<TaskPlan> {
    let (rb, tb) = (bundles.rays as usize, bundles.tris as usize);
    let fixed = 4 * (HEADER_WORDS + BATCH_WORDS);
    let max_tris =
        if held { usize::MAX } else { ((budget - fixed - 4 * rb * RAY_WORDS) / (4 * TRI_WORDS)) / tb * tb };
    let bytes_of = |rays: usize, tris: usize| task_batch_bytes(held, rays, tris, bundles);
    // The co-processor's own limit on rays per batch (an on-chip ray buffer), in whole bundles.
    let batch_rays = (max_batch_rays / rb * rb).max(rb);
    let mut tasks = Vec::new();
    let mut cur = TaskPlan::default();
    let mut cur_bytes = 4 * HEADER_WORDS;
    let mut g = 0usize;
    while g < reqs.len() {
        let key = reqs[g].0;
        let mut e = g;
        while e < reqs.len() && reqs[e].0 == key {
            e += 1;
        }
        let ntris = unit_tris(&scene.meshes[(key >> 32) as usize], (key & 0xffff_ffff) as u32);
        if program == Program::ClosestHit {
            stats.primary_voxels += 1;
        }
        stats.largest_batch_bytes = stats.largest_batch_bytes.max(bytes_of(e - g, ntris) as u64);
        let mut t0 = 0usize;
        while t0 < ntris {
            let t1 = t0.saturating_add(max_tris).min(ntris);
            let tri_bytes = if held { 0 } else { 4 * (t1 - t0).div_ceil(tb) * tb * TRI_WORDS };
            let max_rays = (((budget - fixed - tri_bytes) / (4 * RAY_WORDS)) / rb * rb).min(batch_rays);
            let mut r0 = g;
            while r0 < e {
                let r1 = (r0 + max_rays).min(e);
                let bytes = bytes_of(r1 - r0, t1 - t0);
                if cur_bytes + bytes > budget && !cur.parts.is_empty() {
                    tasks.push(std::mem::take(&mut cur));
                    cur_bytes = 4 * HEADER_WORDS;
                }
                if cur.parts.is_empty() {
                    cur.first_record = stats.batches.len();
                }
                cur_bytes += bytes;
                cur.parts.push(Part {
                    key,
                    req_start: r0 as u32,
                    req_end: r1 as u32,
                    tri_start: t0 as u32,
                    tri_end: t1 as u32,
                });
                cur.rays += (r1 - r0) as u32;
                cur.tris += (t1 - t0) as u32;
                stats.batches.push(BatchRecord {
                    program,
                    wave,
                    rays: (r1 - r0) as u32,
                    tris: (t1 - t0) as u32,
                    cycles: None,
                });
                r0 = r1;
            }
            t0 = t1;
        }
        g = e;
    }
    if !cur.parts.is_empty() {
        tasks.push(cur);
    }
    tasks
}

/// Traces one pass of rays: answers into `scratch.results`, or with `flags` into
/// `scratch.blocked`.
#[allow(clippy::too_many_arguments)]
fn trace_pass(
    scratch: &mut Scratch,
    scene: &Scene,
    rays: &[Ray],
    program: Program,
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
    flags: bool,
) -> Result<(), CoprocError> {
    let any = program == Program::AnyHit;
    let bundles = co.bundles();
    let budget = opts.task_bytes.min(co.max_task_bytes());
    let (rb, tb) = (bundles.rays as usize, bundles.tris as usize);
    if budget < 4 * (HEADER_WORDS + BATCH_WORDS + rb * RAY_WORDS + tb * TRI_WORDS) {
        return Err(CoprocError::Failed {
            backend: co.name(),
            task: 0,
            message: format!(
                "a task buffer of {budget} bytes cannot hold one ray bundle and one triangle bundle"
            ),
        });
    }
    stats.unit = if scene.meshes.iter().any(|m| m.treelets.is_some()) { "treelet" } else { "voxel" };
    // Sorting in parallel only pays where no other lane fills the cores meanwhile
    // (at the thesis's setting with two lanes the threads' spinning cost more than it saved).
    let parallel = opts.lanes <= 1;
    // Tasks carry only rays where the co-processor holds this scene's triangles.
    let held = opts.hold && holds_scene(scene, co);
    stats.held_bytes = stats.held_bytes.max(if held { co.held().map_or(0, |h| h.bytes()) } else { 0 });
    let t_walk = Instant::now();
    let Scratch { waiting, results, blocked, spare, made, sorted, order, counts } = scratch;
    // The answers: hits, or with `flags` whether each ray hit anything.
    if flags {
        blocked.clear();
        blocked.resize(rays.len(), false);
    } else {
        results.clear();
        results.resize(rays.len(), None);
    }
    // A ray walked on to the voxel it waits on next, as a request from slot `i`; `None` when it
    // is done.
    let ask = |s: &mut RayState, i: u32, n: &mut Walked| {
        s.advance(scene, n).map(|(m, v)| (((m as u64) << 32) | v as u64, i, s.wire(scene)))
    };
    // The first walk: every ray to the first voxel it waits on, in runs in parallel. Only
    // those that wait keep a walk state (a few hundred bytes each, written back every wave);
    // those done at once (they met no non-empty voxel, so they hit nothing) only count their
    // voxels.
    //
    // A pass spreads its rays over at least the runs kept from the last passes: a band's shadow
    // rays (fewer than its camera rays, but nearly all of them waiting) would otherwise fill the
    // first runs to the brim, in memory the camera rays' partly filled runs never touched, and
    // a lane would back both (22 against 13 MB a lane on the small colony image).
    let run = match waiting.len() {
        0 => REQ_CHUNK,
        kept => rays.len().div_ceil(kept).clamp(MIN_RUN, REQ_CHUNK),
    };
    let chunks = rays.len().div_ceil(run);
    made.resize_with(chunks, Vec::new);
    // Never shortened: a shorter pass (a band's camera rays after its shadow rays) leaves the
    // later runs' memory for the next longer one instead of freeing it.
    if waiting.len() < chunks {
        waiting.resize_with(chunks, Vec::new);
    }
    let add = |a: Walked, b: Walked| [a[0] + b[0], a[1] + b[1]];
    let walked: Walked = rays
        .par_chunks(run)
        .zip(made.par_iter_mut())
        .zip(waiting[..chunks].par_iter_mut())
        .enumerate()
        .map(|(c, ((chunk, out), w))| {
            out.clear();
            w.clear();
            // Room for the whole run at once: growing would copy states and touch fresh
            // memory again (only the pages written are ever backed).
            w.reserve_exact(chunk.len());
            let mut voxels = [0u64; 2];
            for (k, r) in chunk.iter().enumerate() {
                let mut state = RayState::new(scene, *r);
                if let Some(q) = ask(&mut state, ((c << SLOT_BITS) | w.len()) as u32, &mut voxels) {
                    out.push(q);
                    w.push(Waiting { state, acc: Acc::default(), ray: (c * run + k) as u32 });
                }
            }
            voxels
        })
        .reduce(|| [0; 2], add);
    stats.mesh_voxels += walked[0];
    stats.scene_voxels += walked[1];
    let waiting = &mut waiting[..chunks];
    // Walks the rays of the last wave (their answers merged) on to their next voxel, in
    // parallel; leaves the next wave's requests in `made`, in the order of `slots`.
    let step = |waiting: &mut [Vec<Waiting>], slots: &[u32], made: &mut Vec<Vec<Req>>| {
        let runs: Vec<(Shared<Waiting>, usize)> =
            waiting.iter_mut().map(|w| (Shared(w.as_mut_ptr()), w.len())).collect();
        made.resize_with(slots.len().div_ceil(REQ_CHUNK), Vec::new);
        slots
            .par_chunks(REQ_CHUNK)
            .zip(made.par_iter_mut())
            .map(|(ids, out)| {
                out.clear();
                let mut voxels = [0u64; 2];
                for &i in ids {
                    let (c, k) = slot_parts(i);
                    let (run, len) = runs[c];
                    assert!(k < len, "slot {i} out of range");
                    // SAFETY: the slots of a wave are distinct (one request per waiting ray) and in
                    // bounds (checked above), so each element is touched by one thread only.
                    let w = unsafe { &mut *run.at(k) };
                    w.state.apply(scene, any, w.acc.hit.take());
                    out.extend(ask(&mut w.state, i, &mut voxels));
                }
                voxels
            })
            .reduce(|| [0; 2], add)
    };
    stats.host_phases.walk += t_walk.elapsed().as_secs_f64();
    let mut wave = 0u32;
    // Each mesh's first voxel in one numbering of all meshes' voxels, for the counting sort.
    let mut voxel_base = Vec::with_capacity(scene.meshes.len() + 1);
    let mut total = 0u32;
    for m in &scene.meshes {
        voxel_base.push(total);
        total += unit_count(m);
    }
    voxel_base.push(total);
    while made.iter().any(|m| !m.is_empty()) {
        wave += 1;
        let t_sort = Instant::now();
        // The wave's rays in ascending order (as the requests were made), so that walking them
        // on reads their states front to back.
        order.clear();
        order.extend(made.iter().flatten().map(|r| r.1));
        sort_requests(made, &voxel_base, parallel, counts, sorted);
        let reqs: &[Req] = sorted;
        let t_plan = Instant::now();
        stats.host_phases.sort += (t_plan - t_sort).as_secs_f64();

        let plans = plan_wave(scene, reqs, bundles, budget, co.max_batch_rays(), held, program, wave, stats);
        stats.host_phases.plan += t_plan.elapsed().as_secs_f64();
        // Encodes tasks `range` of the wave in parallel.
        let encode = |range: std::ops::Range<usize>, buffers: &mut Vec<Vec<u32>>| {
            plans[range].par_iter().zip(buffers.par_iter_mut()).for_each(|(p, out)| {
                let sizes: Vec<(usize, usize)> = p
                    .parts
                    .iter()
                    .map(|x| ((x.req_end - x.req_start) as usize, (x.tri_end - x.tri_start) as usize))
                    .collect();
                // Each part's mesh, unit and the mesh's vertex positions.
                let units: Vec<(&coray_accel::Mesh, u32, &[[f32; 3]])> = p
                    .parts
                    .iter()
                    .map(|part| {
                        let mesh = &scene.meshes[(part.key >> 32) as usize];
                        (mesh, (part.key & 0xffff_ffff) as u32, mesh.blob.positions())
                    })
                    .collect();
                let ray = |b: usize, i: usize| reqs[p.parts[b].req_start as usize + i].2;
                // Held: a voxel's triangles are a range of its mesh's stored triangles.
                let at = |b: usize| {
                    let (mesh, unit, _) = units[b];
                    ((p.parts[b].key >> 32) as u32, unit_stored(mesh, unit, p.parts[b].tri_start))
                };
                let copy = |b: usize, out: &mut [u32]| {
                    let (mesh, unit, pos) = units[b];
                    let (t0, t1) = (p.parts[b].tri_start, p.parts[b].tri_end);
                    match &mesh.treelets {
                        // A voxel's triangles lie together in the blob: one copy.
                        None => {
                            let k0 = unit_stored(mesh, unit, t0) as usize;
                            let k1 = k0 + (t1 - t0) as usize;
                            out.copy_from_slice(bytemuck::cast_slice(&pos[3 * k0..3 * k1]));
                        }
                        Some(_) => {
                            for (j, o) in (t0..t1).zip(out.chunks_exact_mut(TRI_WORDS)) {
                                let k = unit_stored(mesh, unit, j) as usize;
                                o.copy_from_slice(bytemuck::cast_slice(&pos[3 * k..3 * k + 3]));
                            }
                        }
                    }
                };
                let tris = if held { TriSource::Held(&at) } else { TriSource::Inline(&copy) };
                encode_task_from(program, bundles, &sizes, &ray, tris, out);
            });
        };
        // Send them, two or more in flight, encoding a slot's worth at a time while the
        // co-processor works on the last ones (so a wave's buffers are never all in memory);
        // merge each task's answers as it comes back.
        let base = stats.tasks.len() as u64;
        let mut next = 0usize;
        let mut returned = 0usize;
        let mut ready: Vec<Vec<u32>> = Vec::new();
        while returned < plans.len() {
            if next < plans.len() && co.in_flight() < co.slots() {
                if ready.is_empty() {
                    let t_enc = Instant::now();
                    let end = (next + co.slots().max(1)).min(plans.len());
                    ready.extend((next..end).map(|_| spare.pop().unwrap_or_default()));
                    encode(next..end, &mut ready);
                    ready.reverse();
                    stats.host_phases.encode += t_enc.elapsed().as_secs_f64();
                }
                co.start(base + next as u64, ready.pop().expect("an encoded task"))?;
                next += 1;
                continue;
            }
            let t0 = Instant::now();
            let done = co.wait()?;
            let t_merge = Instant::now();
            stats.wait_seconds += (t_merge - t0).as_secs_f64();
            let k = returned;
            returned += 1;
            let p = &plans[k];
            if done.id != base + k as u64 || done.results.len() != p.rays as usize {
                return Err(CoprocError::Failed {
                    backend: co.name(),
                    task: done.id,
                    message: format!(
                        "expected {} results for task {}, got {} for task {}",
                        p.rays,
                        base + k as u64,
                        done.results.len(),
                        done.id
                    ),
                });
            }
            stats.tasks.push(TaskRecord {
                program,
                batches: p.parts.len() as u32,
                rays: p.rays,
                tris: p.tris,
                bytes_in: done.bytes_in,
                bytes_out: done.bytes_out,
                tests: done.tests,
                busy_seconds: done.busy_seconds,
                cycles: done.cycles.as_ref().map(|c| (c.total, c.phases)),
            });
            if let Some(c) = &done.cycles {
                for (k, b) in c.batches.iter().enumerate().take(p.parts.len()) {
                    stats.batches[p.first_record + k].cycles = Some(Box::new(*b));
                }
            }
            let mut r = 0usize;
            for part in &p.parts {
                for q in part.req_start..part.req_end {
                    let (c, k) = slot_parts(reqs[q as usize].1);
                    merge(&mut waiting[c][k].acc, &done.results[r], part.tri_start, any);
                    r += 1;
                }
            }
            spare.push(done.buffer);
            stats.host_phases.merge += t_merge.elapsed().as_secs_f64();
        }
        let t_walk = Instant::now();
        let n = step(waiting, order, made);
        stats.mesh_voxels += n[0];
        stats.scene_voxels += n[1];
        stats.host_phases.walk += t_walk.elapsed().as_secs_f64();
    }
    let k = any as usize;
    stats.waves[k] = stats.waves[k].max(wave);
    for w in waiting.iter().flatten() {
        if flags {
            blocked[w.ray as usize] = w.state.best.is_some();
        } else {
            results[w.ray as usize] = w.state.best;
        }
    }
    Ok(())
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
        let mut stats = DeferredStats { lanes: 1, ..DeferredStats::default() };
        let mut scratch = Scratch::default();
        let mut bufs = BandBuffers::default();
        for (y0, band) in bands {
            let y1 = y0 + (band.len() / row_len) as u32;
            let mut primary = |rays: &[Ray], _first: u64| {
                trace_with(&mut scratch, scene, rays, Program::ClosestHit, &mut *co, dopts, &mut stats)
            };
            let hits = trace_band_primary(cam, y0, y1, &mut primary, &mut bufs.rays)?;
            let mut shadow =
                |rays: &[Ray]| occluded_with(&mut scratch, scene, rays, &mut *co, dopts, &mut stats);
            shade_band(scene, cam, opts, y0, y1, &bufs.rays, &hits, &mut shadow, band, &mut bufs.shadow)?;
            scratch.recycle(hits);
            progress(((y1 - y0) * cam.width) as u64);
        }
        Ok::<_, CoprocError>(stats)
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

/// Traces a band's camera rays: `(rays, index of the first sample in the image)` to hits.
pub type PrimaryFn<'a> = dyn FnMut(&[Ray], u64) -> Result<Vec<Option<Hit>>, CoprocError> + 'a;
/// Tells which shadow rays are blocked.
pub type ShadowFn<'a> = dyn FnMut(&[Ray]) -> Result<Vec<bool>, CoprocError> + 'a;

/// Image rows per band of at most `samples` samples (at least one row).
fn band_rows(cam: &crate::camera::Camera, samples: usize) -> u32 {
    let spp = (cam.samples_per_side * cam.samples_per_side) as usize;
    (samples / (cam.width as usize * spp)).clamp(1, cam.height.max(1) as usize) as u32
}

/// The camera rays of rows `y0..y1` in sample order, and their hits from `primary`.
fn trace_band_primary(
    cam: &crate::camera::Camera,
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
fn shade_band(
    scene: &Scene,
    cam: &crate::camera::Camera,
    opts: &crate::direct::RenderOptions,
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
    band.par_chunks_mut((w * 3) as usize).enumerate().for_each(|(r, row)| {
        for x in 0..w as usize {
            let mut sum = Vec3::ZERO;
            for smp in 0..spp {
                let i = r * row_len + x * spp + smp;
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

/// The band loop shared with the GPU's device mode: for each band of about `pass_rays`
/// samples, one after another, `primary(rays, first_sample)` gives the camera rays' hits
/// (`rays` are the host's copies of the band's camera rays, in sample order; `first_sample` is
/// the first one's index in the image), `shadow(rays)` tells which shadow rays are blocked, and
/// the pixels are shaded exactly as the direct tracer shades them.
pub fn render_bands(
    scene: &Scene,
    cam: &crate::camera::Camera,
    opts: &crate::direct::RenderOptions,
    pass_rays: usize,
    primary: &mut PrimaryFn<'_>,
    shadow_fn: &mut ShadowFn<'_>,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<coray_formats::hdfb::FloatImage, CoprocError> {
    let (w, h) = (cam.width, cam.height);
    let rows = band_rows(cam, pass_rays);
    let mut image = coray_formats::hdfb::FloatImage::new(w, h, 3);
    let mut bufs = BandBuffers::default();
    let mut y0 = 0;
    while y0 < h {
        let y1 = (y0 + rows).min(h);
        let hits = trace_band_primary(cam, y0, y1, primary, &mut bufs.rays)?;
        let band = &mut image.data[(y0 * w * 3) as usize..(y1 * w * 3) as usize];
        shade_band(scene, cam, opts, y0, y1, &bufs.rays, &hits, shadow_fn, band, &mut bufs.shadow)?;
        progress(((y1 - y0) * w) as u64);
        y0 = y1;
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Requests in runs as the walk makes them: slots ascending, keys over a few meshes.
    fn requests(runs: usize, per_run: usize, voxels: &[u32], seed: u64) -> Vec<Vec<Req>> {
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        let mut made = Vec::new();
        for c in 0..runs {
            let mut run = Vec::new();
            // Some rays of the run wait (ascending slots), the others are done.
            for k in 0..per_run {
                if next() % 4 == 0 {
                    continue;
                }
                let m = next() as usize % voxels.len();
                let v = next() % voxels[m];
                let slot = ((c << SLOT_BITS) | k) as u32;
                let ray = WireRay { tmin: slot as f32, ..Default::default() };
                run.push((((m as u64) << 32) | v as u64, slot, ray));
            }
            made.push(run);
        }
        made
    }

    /// Every path of the sort (counting in parallel or on one thread, comparison for small
    /// waves) gives the stable order by (mesh, voxel).
    #[test]
    fn sorting_requests_is_stable_on_every_path() {
        let voxels = [300u32, 7, 1000];
        let mut base = vec![0u32];
        for v in voxels {
            base.push(base.last().unwrap() + v);
        }
        for (runs, per_run) in [(1, 50), (3, 4096), (9, 3000), (2, 10)] {
            let made = requests(runs, per_run, &voxels, runs as u64);
            let mut want: Vec<Req> = made.iter().flatten().copied().collect();
            want.sort_by_key(|r| r.0);
            for parallel in [false, true] {
                let (mut counts, mut out) = (Vec::new(), vec![(7u64, 7u32, WireRay::default()); 3]);
                sort_requests(&made, &base, parallel, &mut counts, &mut out);
                let same = out.len() == want.len()
                    && out.iter().zip(&want).all(|(a, b)| a.0 == b.0 && a.1 == b.1 && a.2.tmin == b.2.tmin);
                assert!(same, "{runs} runs of {per_run}, parallel {parallel}");
            }
        }
    }
}
