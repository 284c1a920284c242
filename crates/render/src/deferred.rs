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
//! once; while it runs one, the host encodes the next and walks the rays of finished tasks on
//! to their next voxel.

use coray_accel::grid::Dda;
use coray_accel::{Hit, Scene};
use coray_coproc::protocol::{
    Program, TaskBuilder, WireHit, WireRay, BATCH_WORDS, HEADER_WORDS, RAY_WORDS, TRI_WORDS,
};
use coray_coproc::{Completed, CoprocError, Coprocessor};
use coray_geom::Ray;
use std::time::Instant;

/// Settings of the deferred tracer.
#[derive(Clone, Copy, Debug)]
pub struct DeferredOptions {
    /// The size of a task buffer (the thesis's 8 MB).
    pub task_bytes: usize,
    /// Rays traced together (the image is traced in passes of this many samples).
    pub pass_rays: usize,
}

impl Default for DeferredOptions {
    fn default() -> Self {
        DeferredOptions { task_bytes: 8 << 20, pass_rays: 1 << 20 }
    }
}

/// One batch as sent (after any split to fit the buffer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchRecord {
    pub program: Program,
    pub wave: u32,
    pub rays: u32,
    pub tris: u32,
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
}

#[derive(Clone, Copy, Debug)]
struct InstWalk {
    ii: u32,
    mesh: u32,
    mray: Ray,
    dda: Dda,
    /// The mesh voxel the ray waits on (or waited on last) and its exit.
    voxel: u32,
    t_exit: f32,
    waiting: bool,
}

#[derive(Clone, Copy, Debug)]
struct SceneStep {
    voxel: [u32; 3],
    t_exit: f32,
    item: u32,
    end: u32,
}

/// A ray's place in the two-tier walk, kept between waves.
#[derive(Clone, Copy, Debug)]
struct RayState {
    ray: Ray,
    best: Option<Hit>,
    tmax: f32,
    dda: Option<Dda>,
    prev: Option<[u32; 3]>,
    step: Option<SceneStep>,
    inst: Option<InstWalk>,
    done: bool,
}

impl RayState {
    fn new(scene: &Scene, ray: Ray) -> RayState {
        let valid = ray.origin.is_finite() && ray.dir.is_finite() && !ray.tmin.is_nan() && !ray.tmax.is_nan();
        let dda = if valid { scene.grid.as_ref().and_then(|g| g.geom.start(&ray)) } else { None };
        RayState {
            ray,
            best: None,
            tmax: ray.tmax,
            done: dda.is_none(),
            dda,
            prev: None,
            step: None,
            inst: None,
        }
    }

    /// Applies the co-processor's answer for the voxel this ray waited on: `(t, u, v, index of
    /// the triangle within the voxel)`.
    fn apply(&mut self, scene: &Scene, any: bool, hit: Option<(f32, f32, f32, u32)>) {
        let w = self.inst.as_mut().expect("a waiting ray is inside an instance");
        w.waiting = false;
        if let Some((t, u, v, idx)) = hit {
            let mesh = &scene.meshes[w.mesh as usize];
            let stored = mesh.cells[w.voxel as usize].first / 3 + idx;
            let h = Hit { t, u, v, instance: w.ii, stored, prim: mesh.blob.prim_ids()[stored as usize] };
            if any {
                self.best = Some(h);
                self.done = true;
            } else if self.best.is_none_or(|b| h.precedes(&b)) {
                self.best = Some(h);
                self.tmax = h.t;
            }
        }
    }

    /// Walks on until the ray waits on a non-empty mesh voxel (returns `(mesh, voxel)`) or is
    /// done (returns `None`). Mirrors `Scene::trace_inner` and `Mesh::intersect`.
    fn advance(&mut self, scene: &Scene, stats: &mut DeferredStats) -> Option<(u32, u32)> {
        if self.done {
            return None;
        }
        let grid = scene.grid.as_ref().expect("rays are only walked in scenes with a grid");
        'walk: loop {
            // Inside an instance: the mesh grid.
            if let Some(w) = self.inst.as_mut() {
                let mesh = &scene.meshes[w.mesh as usize];
                if w.voxel != u32::MAX {
                    // Leaving the voxel the ray waited on, or an empty one: a hit before its exit
                    // is final.
                    if self.tmax <= w.t_exit {
                        self.inst = None;
                        continue 'walk;
                    }
                    w.dda.shorten(self.tmax);
                }
                match w.dda.next(&mesh.grid) {
                    None => {
                        self.inst = None;
                        continue 'walk;
                    }
                    Some(s) => {
                        stats.mesh_voxels += 1;
                        let vi = mesh.grid.index(s.voxel) as u32;
                        w.voxel = vi;
                        w.t_exit = s.t_exit;
                        if mesh.cells[vi as usize].count > 0 {
                            w.waiting = true;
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
                    let wr = Ray { tmax: self.tmax, ..self.ray };
                    if inst.world_bounds.intersect_ray(&wr).is_none() {
                        continue;
                    }
                    let mray = inst.object_from_world.apply_ray(&wr);
                    let mesh = &scene.meshes[inst.mesh as usize];
                    if let Some(dda) = mesh.grid.start(&mray) {
                        self.inst = Some(InstWalk {
                            ii,
                            mesh: inst.mesh,
                            mray,
                            dda,
                            voxel: u32::MAX,
                            t_exit: 0.0,
                            waiting: false,
                        });
                        continue 'walk;
                    }
                }
                let st = *st;
                if self.tmax <= st.t_exit {
                    self.done = true;
                    return None;
                }
                let dda = self.dda.as_mut().expect("walking");
                dda.shorten(self.tmax);
                self.prev = Some(st.voxel);
                self.step = None;
            }
            // The next scene voxel.
            match self.dda.as_mut().and_then(|d| d.next(&grid.geom)) {
                None => {
                    self.done = true;
                    return None;
                }
                Some(s) => {
                    stats.scene_voxels += 1;
                    let vi = grid.geom.index(s.voxel);
                    self.step = Some(SceneStep {
                        voxel: s.voxel,
                        t_exit: s.t_exit,
                        item: grid.offsets[vi],
                        end: grid.offsets[vi + 1],
                    });
                }
            }
        }
    }

    fn wire(&self) -> WireRay {
        let w = self.inst.as_ref().expect("waiting");
        WireRay {
            origin: w.mray.origin.to_array(),
            dir: w.mray.dir.to_array(),
            tmin: self.ray.tmin,
            tmax: self.tmax,
        }
    }
}

/// A piece of a batch in a task: which rays (indices into the wave's sorted request list) and
/// which of the voxel's triangles (the first's index within the voxel).
struct Part {
    req_start: u32,
    req_end: u32,
    tri_base: u32,
}

struct PendingTask {
    parts: Vec<Part>,
    program: Program,
    batches: u32,
    rays: u32,
    tris: u32,
}

/// The merged answer for each waiting ray: `(t, u, v, triangle index within the voxel)`,
/// lowest `(t, index)` first, and how many task parts are still out.
#[derive(Clone, Copy)]
struct Acc {
    hit: Option<(f32, f32, f32, u32)>,
    parts: u32,
}

fn merge(acc: &mut Acc, r: &WireHit, tri_base: u32, any: bool) {
    acc.parts -= 1;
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
    let t_host = Instant::now();
    let wait_before = stats.wait_seconds;
    let mut out = Vec::with_capacity(rays.len());
    for chunk in rays.chunks(opts.pass_rays.max(1)) {
        out.extend(trace_pass(scene, chunk, program, co, opts, stats)?);
    }
    stats.host_seconds += t_host.elapsed().as_secs_f64() - (stats.wait_seconds - wait_before);
    Ok(out)
}

fn trace_pass(
    scene: &Scene,
    rays: &[Ray],
    program: Program,
    co: &mut dyn Coprocessor,
    opts: &DeferredOptions,
    stats: &mut DeferredStats,
) -> Result<Vec<Option<Hit>>, CoprocError> {
    let any = program == Program::AnyHit;
    let bundles = co.bundles();
    let budget = opts.task_bytes.min(co.max_task_bytes());
    let rb = bundles.rays as usize;
    let tb = bundles.tris as usize;
    let fixed = 4 * (HEADER_WORDS + BATCH_WORDS);
    if budget < fixed + 4 * (rb * RAY_WORDS + tb * TRI_WORDS) {
        return Err(CoprocError::Failed {
            backend: co.name(),
            task: 0,
            message: format!(
                "a task buffer of {budget} bytes cannot hold one ray bundle and one triangle bundle"
            ),
        });
    }
    let mut states: Vec<RayState> = rays.iter().map(|r| RayState::new(scene, *r)).collect();
    let mut acc = vec![Acc { hit: None, parts: 0 }; states.len()];
    // (batch key, ray) requests of the coming wave.
    let mut requests: Vec<(u64, u32)> = Vec::new();
    for (i, s) in states.iter_mut().enumerate() {
        if let Some((m, v)) = s.advance(scene, stats) {
            requests.push((((m as u64) << 32) | v as u64, i as u32));
        }
    }
    let mut wave = 0u32;
    let mut next_id = stats.tasks.len() as u64;
    while !requests.is_empty() {
        wave += 1;
        requests.sort_unstable();
        let reqs = std::mem::take(&mut requests);
        let mut pending: std::collections::VecDeque<(u64, PendingTask)> = Default::default();
        let mut task = TaskBuilder::new(program, bundles);
        let mut parts: Vec<Part> = Vec::new();
        let mut task_rays = 0u32;
        let mut task_tris = 0u32;
        let mut spare: Vec<Vec<u32>> = Vec::new();

        // Sends the task being built, first waiting for a slot if all are busy.
        macro_rules! flush {
            () => {
                if task.batch_count() > 0 {
                    while co.in_flight() >= co.slots() {
                        let t0 = Instant::now();
                        let done = co.wait()?;
                        stats.wait_seconds += t0.elapsed().as_secs_f64();
                        finish(
                            scene,
                            any,
                            &reqs,
                            &mut states,
                            &mut acc,
                            &mut pending,
                            done,
                            stats,
                            &mut requests,
                            &mut spare,
                        )?;
                    }
                    let mut buffer = spare.pop().unwrap_or_default();
                    task.encode_into(&mut buffer);
                    let id = next_id;
                    next_id += 1;
                    let p = PendingTask {
                        parts: std::mem::take(&mut parts),
                        program,
                        batches: task.batch_count() as u32,
                        rays: task_rays,
                        tris: task_tris,
                    };
                    co.start(id, buffer)?;
                    pending.push_back((id, p));
                    task = TaskBuilder::new(program, bundles);
                    #[allow(unused_assignments)]
                    {
                        task_rays = 0;
                        task_tris = 0;
                    }
                }
            };
        }

        // Every part a ray's batch is split into is counted before any is sent, so that no ray
        // moves on while parts of its batch are still unsent.
        let max_tris = ((budget - fixed - 4 * rb * RAY_WORDS) / (4 * TRI_WORDS)) / tb * tb;
        {
            let mut g = 0usize;
            while g < reqs.len() {
                let key = reqs[g].0;
                let mut e = g;
                while e < reqs.len() && reqs[e].0 == key {
                    e += 1;
                }
                let cell = scene.meshes[(key >> 32) as usize].cells[(key & 0xffff_ffff) as usize];
                let chunks = (cell.count as usize / 3).div_ceil(max_tris) as u32;
                for &(_, i) in &reqs[g..e] {
                    acc[i as usize].parts = chunks;
                }
                g = e;
            }
        }
        let mut g = 0usize;
        while g < reqs.len() {
            let key = reqs[g].0;
            let mut e = g;
            while e < reqs.len() && reqs[e].0 == key {
                e += 1;
            }
            let (m, v) = ((key >> 32) as usize, (key & 0xffff_ffff) as usize);
            let mesh = &scene.meshes[m];
            let cell = mesh.cells[v];
            let pos = &mesh.blob.positions()[cell.first as usize..(cell.first + cell.count) as usize];
            let ntris = pos.len() / 3;
            let nrays = e - g;
            if program == Program::ClosestHit {
                stats.primary_voxels += 1;
            }
            let whole = coray_coproc::protocol::batch_bytes(nrays, ntris, bundles) as u64;
            stats.largest_batch_bytes = stats.largest_batch_bytes.max(whole);
            // Split triangles so that one ray bundle and the triangles fit in an empty task;
            // then rays so that they fit too.
            let mut t0 = 0usize;
            while t0 < ntris {
                let t1 = (t0 + max_tris).min(ntris);
                let tri_words: Vec<[f32; 9]> = (t0..t1)
                    .map(|k| {
                        let p = &pos[3 * k..3 * k + 3];
                        [p[0][0], p[0][1], p[0][2], p[1][0], p[1][1], p[1][2], p[2][0], p[2][1], p[2][2]]
                    })
                    .collect();
                let tri_bytes = 4 * (t1 - t0).div_ceil(tb) * tb * TRI_WORDS;
                let max_rays = ((budget - fixed - tri_bytes) / (4 * RAY_WORDS)) / rb * rb;
                let mut r0 = g;
                while r0 < e {
                    let r1 = (r0 + max_rays).min(e);
                    if task.bytes_with(r1 - r0, t1 - t0) > budget {
                        flush!();
                    }
                    let wire: Vec<WireRay> =
                        reqs[r0..r1].iter().map(|&(_, i)| states[i as usize].wire()).collect();
                    stats.batches.push(BatchRecord {
                        program,
                        wave,
                        rays: (r1 - r0) as u32,
                        tris: (t1 - t0) as u32,
                    });
                    task.push(wire, tri_words.clone());
                    task_rays += (r1 - r0) as u32;
                    task_tris += (t1 - t0) as u32;
                    parts.push(Part { req_start: r0 as u32, req_end: r1 as u32, tri_base: t0 as u32 });
                    r0 = r1;
                }
                t0 = t1;
            }
            g = e;
        }
        flush!();
        while !pending.is_empty() {
            let t0 = Instant::now();
            let done = co.wait()?;
            stats.wait_seconds += t0.elapsed().as_secs_f64();
            finish(
                scene,
                any,
                &reqs,
                &mut states,
                &mut acc,
                &mut pending,
                done,
                stats,
                &mut requests,
                &mut spare,
            )?;
        }
    }
    let k = any as usize;
    stats.waves[k] = stats.waves[k].max(wave);
    Ok(states.into_iter().map(|s| s.best).collect())
}

/// Merges a finished task's results into its rays and walks the rays whose voxel is complete
/// on to their next voxel (queued in `next`).
#[allow(clippy::too_many_arguments)]
fn finish(
    scene: &Scene,
    any: bool,
    reqs: &[(u64, u32)],
    states: &mut [RayState],
    acc: &mut [Acc],
    pending: &mut std::collections::VecDeque<(u64, PendingTask)>,
    done: Completed,
    stats: &mut DeferredStats,
    next: &mut Vec<(u64, u32)>,
    spare: &mut Vec<Vec<u32>>,
) -> Result<(), CoprocError> {
    let (id, task) = pending.pop_front().expect("a result comes for a task that was sent");
    if id != done.id || done.results.len() != task.rays as usize {
        return Err(CoprocError::Failed {
            backend: "coprocessor".into(),
            task: done.id,
            message: format!(
                "expected {} results for task {id}, got {} for task {}",
                task.rays,
                done.results.len(),
                done.id
            ),
        });
    }
    stats.tasks.push(TaskRecord {
        program: task.program,
        batches: task.batches,
        rays: task.rays,
        tris: task.tris,
        bytes_in: done.bytes_in,
        bytes_out: done.bytes_out,
        tests: done.tests,
        busy_seconds: done.busy_seconds,
    });
    let mut k = 0usize;
    for p in &task.parts {
        for r in p.req_start..p.req_end {
            let ray = reqs[r as usize].1 as usize;
            let res = &done.results[k];
            k += 1;
            merge(&mut acc[ray], res, p.tri_base, any);
            if acc[ray].parts == 0 {
                let hit = acc[ray].hit.take();
                let s = &mut states[ray];
                s.apply(scene, any, hit);
                if let Some((m, v)) = s.advance(scene, stats) {
                    next.push((((m as u64) << 32) | v as u64, ray as u32));
                }
            }
        }
    }
    spare.push(done.buffer);
    Ok(())
}

/// Renders with the deferred tracer: the image in bands of about `pass_rays` samples; per band
/// the primary rays, then all their shadow rays, each traced deferred through `co`. Shading
/// uses the same terms ([`crate::shade::prepare`]) and the same order of additions as the
/// direct tracer, so with a bit-exact co-processor the image is identical.
pub fn render(
    scene: &Scene,
    cam: &crate::camera::Camera,
    opts: &crate::direct::RenderOptions,
    dopts: &DeferredOptions,
    co: &mut dyn Coprocessor,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<(coray_formats::hdfb::FloatImage, DeferredStats), CoprocError> {
    use crate::shade::prepare;
    use coray_geom::Vec3;
    let (w, h) = (cam.width, cam.height);
    let n = cam.samples_per_side;
    let spp = (n * n) as usize;
    let inv = 1.0 / (n * n) as f32;
    let rows = (dopts.pass_rays / (w as usize * spp)).max(1) as u32;
    let mut image = coray_formats::hdfb::FloatImage::new(w, h, 3);
    let mut stats = DeferredStats::default();
    let mut y0 = 0;
    while y0 < h {
        let y1 = (y0 + rows).min(h);
        let mut rays = Vec::with_capacity(((y1 - y0) * w) as usize * spp);
        for y in y0..y1 {
            for x in 0..w {
                for sy in 0..n {
                    for sx in 0..n {
                        rays.push(cam.ray(x, y, sx, sy));
                    }
                }
            }
        }
        let hits = trace(scene, &rays, Program::ClosestHit, co, dopts, &mut stats)?;
        // Shadow rays of every lit (sample, light), in order.
        let mut shadow = Vec::new();
        let mut first_shadow = vec![0u32; rays.len()];
        if opts.shadows {
            for (i, hit) in hits.iter().enumerate() {
                first_shadow[i] = shadow.len() as u32;
                if let Some(hit) = hit {
                    let sp = prepare(scene, &rays[i], hit);
                    shadow.extend(sp.lights.iter().filter_map(|l| l.lit.map(|(_, _, r)| r)));
                }
            }
        }
        let occluded = trace(scene, &shadow, Program::AnyHit, co, dopts, &mut stats)?;
        for y in y0..y1 {
            for x in 0..w {
                let mut sum = Vec3::ZERO;
                for s in 0..spp {
                    let i = (((y - y0) * w + x) as usize) * spp + s;
                    if let Some(hit) = &hits[i] {
                        let sp = prepare(scene, &rays[i], hit);
                        let mut k = first_shadow[i] as usize;
                        sum += sp.finish(|l| {
                            if !opts.shadows || sp.lights[l].lit.is_none() {
                                return false;
                            }
                            k += 1;
                            occluded[k - 1].is_some()
                        });
                    }
                }
                let o = ((y * w + x) * 3) as usize;
                image.data[o..o + 3].copy_from_slice(&(sum * inv).to_array());
            }
        }
        progress(((y1 - y0) * w) as u64);
        y0 = y1;
    }
    Ok((image, stats))
}
