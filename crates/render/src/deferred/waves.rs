//! A wave's requests sorted by batch unit, cut into batches and packed into tasks.

use super::*;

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
pub(super) struct Part {
    pub(super) key: u64,
    pub(super) req_start: u32,
    pub(super) req_end: u32,
    pub(super) tri_start: u32,
    pub(super) tri_end: u32,
}

#[derive(Default)]
pub(super) struct TaskPlan {
    pub(super) parts: Vec<Part>,
    /// The index of its first part's record in `DeferredStats::batches`.
    pub(super) first_record: usize,
    pub(super) rays: u32,
    pub(super) tris: u32,
}

/// A ray's request for a mesh voxel: `(mesh << 32 | voxel, its slot in
/// [`Scratch::waiting`], the ray as sent)`.
pub(super) type Req = (u64, u32, WireRay);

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
pub(super) fn sort_requests(
    made: &[Vec<Req>],
    base: &[u32],
    parallel: bool,
    counts: &mut Vec<u32>,
    out: &mut Vec<Req>,
) {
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
pub(super) const SORT_SMALL: usize = 4096;

/// Cuts a wave's sorted requests into batches (one per mesh voxel, split where a batch does not
/// fit an empty task) and packs them into tasks of at most `budget` bytes.
///
/// With `held` triangles a batch takes only its rays' room, so it is never split by triangles.
#[allow(clippy::too_many_arguments)]
pub(super) fn plan_wave(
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
        let ntris = scene.meshes[(key >> 32) as usize].unit_tris((key & 0xffff_ffff) as u32);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deferred::pass::SLOT_BITS;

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
