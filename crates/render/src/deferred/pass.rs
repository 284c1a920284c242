//! One pass of rays through the co-processor: the first walk, then wave after wave of
//! sorting, planning, encoding, dispatch and merging, until every ray is done.

use super::*;

/// A waiting walk's ray as sent: in its mesh's space, cut at the closest hit so far.
pub(super) fn wire(walk: &Walk, scene: &Scene) -> WireRay {
    let m = walk.mesh_ray(scene);
    WireRay { origin: m.origin.to_array(), dir: m.dir.to_array(), tmin: m.tmin, tmax: m.tmax }
}

/// The merged answer for each waiting ray: `(t, u, v, triangle index within the voxel)`,
/// lowest `(t, index)` first.
#[derive(Clone, Copy, Default)]
pub(super) struct Acc {
    hit: Option<(f32, f32, f32, u32)>,
}

pub(super) fn merge(acc: &mut Acc, r: &WireHit, tri_base: u32, any: bool) {
    if !r.is_hit() {
        return;
    }
    let idx = tri_base + r.index;
    let better = match acc.hit {
        Some(_) if any => false,
        best => replaces(r.t, idx, best.map(|(t, _, _, i)| (t, i))),
    };
    if better {
        acc.hit = Some((r.t, r.u, r.v, idx));
    }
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
    pub(super) results: Vec<Option<Hit>>,
    /// The same as flags ([`Tracer::occluded`]).
    pub(super) blocked: Vec<bool>,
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
    /// Takes back an answer vector [`Tracer::trace`] returned, once its answers are used, so the
    /// next pass fills memory already backed rather than fresh pages.
    pub fn recycle(&mut self, answers: Vec<Option<Hit>>) {
        if answers.capacity() > self.results.capacity() {
            self.results = answers;
        }
    }
}

/// Rays per job when a wave's rays are walked on to their next voxel, and per run of
/// [`Scratch::waiting`].
pub(super) const SLOT_BITS: u32 = 12;
pub(super) const REQ_CHUNK: usize = 1 << SLOT_BITS;
/// The fewest rays per run of a pass's first walk.
pub(super) const MIN_RUN: usize = 256;

/// The run and the place in it of a waiting ray's slot.
pub(super) fn slot_parts(i: u32) -> (usize, usize) {
    ((i >> SLOT_BITS) as usize, i as usize & (REQ_CHUNK - 1))
}

/// A ray that waits on voxels: its walk state, the answer merged for the voxel it waits on, and
/// its index in the pass.
#[derive(Clone, Copy)]
pub(super) struct Waiting {
    state: Walk,
    acc: Acc,
    ray: u32,
}

// Every ray that waits keeps one between waves (a million or more per band at the thesis's
// setting), so its size is memory first touched in every render: keep it from growing back.
const _: () = assert!(std::mem::size_of::<Waiting>() <= 240);

/// Traces one pass of rays: answers into `scratch.results`, or with `flags` into
/// `scratch.blocked`.
pub(super) fn trace_pass(
    t: &mut Tracer<'_>,
    rays: &[Ray],
    program: Program,
    flags: bool,
) -> Result<(), CoprocError> {
    let Tracer { scene, co, opts, stats, scratch } = t;
    let (scene, opts, co): (&Scene, &DeferredOptions, &mut dyn Coprocessor) = (scene, opts, &mut **co);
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
    let ask = |s: &mut Walk, i: u32, n: &mut Walked| {
        s.advance(scene, n).map(|q| (((q.mesh as u64) << 32) | q.unit.index() as u64, i, wire(s, scene)))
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
            let mut voxels = Walked::default();
            for (k, r) in chunk.iter().enumerate() {
                let mut state = Walk::new(scene, *r, Driver::Batched);
                if let Some(q) = ask(&mut state, ((c << SLOT_BITS) | w.len()) as u32, &mut voxels) {
                    out.push(q);
                    w.push(Waiting { state, acc: Acc::default(), ray: (c * run + k) as u32 });
                }
            }
            voxels
        })
        .reduce(Walked::default, |a, b| a + b);
    stats.mesh_voxels += walked.mesh_voxels;
    stats.scene_voxels += walked.scene_voxels;
    let waiting = &mut waiting[..chunks];
    // Walks the rays of the last wave (their answers merged) on to their next voxel, in
    // parallel; leaves the next wave's requests in `made`, in the order of `slots`.
    let step = |waiting: &mut [Vec<Waiting>], slots: &[u32], made: &mut Vec<Vec<Req>>| {
        // The wave's slots ascend, so each run's lie together: one job per run, each with its
        // own rays and its own requests (in run order, so the requests ascend by slot as made).
        let mut runs: Vec<&[u32]> = Vec::with_capacity(waiting.len());
        let mut rest = slots;
        for c in 0..waiting.len() {
            let (ids, more) = rest.split_at(rest.partition_point(|&i| slot_parts(i).0 <= c));
            runs.push(ids);
            rest = more;
        }
        assert!(rest.is_empty(), "slot {} out of range", rest[0]);
        made.resize_with(waiting.len(), Vec::new);
        waiting
            .par_iter_mut()
            .zip(runs.par_iter())
            .zip(made.par_iter_mut())
            .map(|((run, ids), out)| {
                out.clear();
                let mut voxels = Walked::default();
                for &i in *ids {
                    let w = &mut run[slot_parts(i).1];
                    let hit = w.acc.hit.take().map(|(t, u, v, j)| {
                        let q = w.state.waiting_on().expect("a ray with an answer waits on a unit");
                        (t, u, v, scene.meshes[q.mesh as usize].unit_stored(q.unit.index(), j))
                    });
                    w.state.offer(scene, any, hit);
                    out.extend(ask(&mut w.state, i, &mut voxels));
                }
                voxels
            })
            .reduce(Walked::default, |a, b| a + b)
    };
    stats.host_phases.walk += t_walk.elapsed().as_secs_f64();
    let mut wave = 0u32;
    // Each mesh's first voxel in one numbering of all meshes' voxels, for the counting sort.
    let mut voxel_base = Vec::with_capacity(scene.meshes.len() + 1);
    let mut total = 0u32;
    for m in &scene.meshes {
        voxel_base.push(total);
        total += m.batch_units();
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
                    ((p.parts[b].key >> 32) as u32, mesh.unit_stored(unit, p.parts[b].tri_start))
                };
                let copy = |b: usize, out: &mut [u32]| {
                    let (mesh, unit, pos) = units[b];
                    let (t0, t1) = (p.parts[b].tri_start, p.parts[b].tri_end);
                    match &mesh.treelets {
                        // A voxel's triangles lie together in the blob: one copy.
                        None => {
                            let k0 = mesh.unit_stored(unit, t0) as usize;
                            let k1 = k0 + (t1 - t0) as usize;
                            out.copy_from_slice(bytemuck::cast_slice(&pos[3 * k0..3 * k1]));
                        }
                        Some(_) => {
                            for (j, o) in (t0..t1).zip(out.chunks_exact_mut(TRI_WORDS)) {
                                let k = mesh.unit_stored(unit, j) as usize;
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
        stats.mesh_voxels += n.mesh_voxels;
        stats.scene_voxels += n.scene_voxels;
        stats.host_phases.walk += t_walk.elapsed().as_secs_f64();
    }
    let k = any as usize;
    stats.waves[k] = stats.waves[k].max(wave);
    for w in waiting.iter().flatten() {
        if flags {
            blocked[w.ray as usize] = w.state.best().is_some();
        } else {
            results[w.ray as usize] = w.state.best();
        }
    }
    Ok(())
}
