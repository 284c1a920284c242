//! The co-processor wire protocol, versions 1 and 2 (see `docs/coprocessor-protocol.md`).
//!
//! A task buffer is a sequence of little-endian 32-bit words:
//!
//! ```text
//! word 0   magic 0x4B545243 ("CRTK")
//! word 1   version (low 16 bits) = 1 or 2, program (high 16 bits): 0 closest hit, 1 any hit
//! word 2   batch count B
//! word 3   total rays R (unpadded)
//! word 4   total triangles T (unpadded)
//! word 5   total words W of the task, this header included
//! word 6   ray bundle size (low 16 bits), triangle bundle size (high 16 bits)
//! word 7   reserved, 0
//! words 8 + 8 b .. 8 + 8 b + 7: batch control word b:
//!          ray offset (words), ray count, ray bundles, triangle offset (words),
//!          triangle count, triangle bundles, result offset (rays), reserved 0
//! rays:      per bundle of RB rays, structure of arrays: RB origin x, RB origin y, RB origin z,
//!            RB direction x, y, z, RB tmin, RB tmax (8 RB words); padding rays have
//!            tmin = 1, tmax = 0 and a zero direction, and never hit
//! triangles: per triangle 9 words (v0 xyz, v1 xyz, v2 xyz), padded with all-zero triangles to
//!            a multiple of the triangle bundle size
//! ```
//!
//! Version 2 is version 1 with the triangles held by the co-processor ([`Held`], given once
//! before the tasks with [`crate::Coprocessor::hold`]; the thesis's 3.1: the models in the
//! co-processor's own memory): a batch's triangle offset is the index of its first triangle in
//! a held mesh, its control word's last word that mesh's index, and the task carries no
//! triangles, only rays.
//!
//! Results, one per real ray in task order (batch by batch): 4 words, `t`, `u`, `v` as f32 and
//! the index of the hit triangle within its batch as u32 (`u32::MAX` and `t = +inf` on a miss).
//! On equal `t` the lower triangle index wins; any-hit returns the first hit in triangle order.

use std::sync::Arc;
use thiserror::Error;

pub const TASK_MAGIC: u32 = 0x4B54_5243;
pub const PROTOCOL_VERSION: u16 = 1;
/// The version of tasks whose triangles the co-processor holds.
pub const HELD_VERSION: u16 = 2;
pub const HEADER_WORDS: usize = 8;
pub const BATCH_WORDS: usize = 8;
pub const RAY_WORDS: usize = 8;
pub const TRI_WORDS: usize = 9;
pub const RESULT_WORDS: usize = 4;
/// The index written for a ray that hit nothing.
pub const MISS: u32 = u32::MAX;

/// What the co-processor computes for each ray of a task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Program {
    /// The closest hit within `[tmin, tmax]`.
    ClosestHit = 0,
    /// Any hit within `[tmin, tmax]` (shadow rays): stops at the first.
    AnyHit = 1,
}

/// A ray on the wire: origin, direction, interval (its fields in their order in a ray bundle,
/// `#[repr(C)]` so that the GPU kernel's field indices are read off it).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct WireRay {
    pub origin: [f32; 3],
    pub dir: [f32; 3],
    pub tmin: f32,
    pub tmax: f32,
}

/// One ray's result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WireHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub index: u32,
}

impl WireHit {
    pub const MISS: WireHit = WireHit { t: f32::INFINITY, u: 0.0, v: 0.0, index: MISS };
    pub fn is_hit(&self) -> bool {
        self.index != MISS
    }
}

/// A decoded batch control word (its fields in their order in the word, `#[repr(C)]` so that
/// the GPU kernel's field indices are read off it).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchHeader {
    pub ray_offset: u32,
    pub ray_count: u32,
    pub ray_bundles: u32,
    pub tri_offset: u32,
    pub tri_count: u32,
    pub tri_bundles: u32,
    pub result_offset: u32,
    /// The held mesh of its triangles (version 2; 0 in version 1).
    pub mesh: u32,
}

/// Why a task buffer was refused: the field and what was wrong with it.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum ProtocolError {
    #[error("task buffer of {0} bytes is not a whole number of 32-bit words or is shorter than the 32-byte header")]
    Size(usize),
    #[error("task word 0 (magic) is {0:#010x}, expected 0x4b545243")]
    Magic(u32),
    #[error("task word 1: protocol version {0}, this build speaks versions 1 and 2")]
    Version(u16),
    #[error("task word 1: version 2 (triangles held by the co-processor), but this co-processor holds no triangles")]
    NotHeld,
    #[error("task word 1: program {0} is not 0 (closest hit) or 1 (any hit)")]
    Program(u16),
    #[error("task word 5: the header says {stated} words, the buffer holds {actual}")]
    Length { stated: u32, actual: usize },
    #[error("task word 6: bundle sizes {rays} rays / {tris} triangles must be 1 to 64")]
    Bundle { rays: u32, tris: u32 },
    #[error("task word 2: {0} batch control words do not fit in the buffer")]
    Batches(u32),
    #[error("batch {batch}: field {field} is {value}: {why}")]
    Batch { batch: u32, field: &'static str, value: u32, why: &'static str },
    #[error("task word {word}: {field} is {stated}, the batches add up to {actual}")]
    Total { word: u32, field: &'static str, stated: u32, actual: u64 },
    #[error("result buffer holds {actual} results, the task has {expected} rays")]
    Results { expected: usize, actual: usize },
}

/// Bundle sizes a backend wants; the host pads to them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bundles {
    pub rays: u32,
    pub tris: u32,
}

impl Default for Bundles {
    fn default() -> Self {
        Bundles { rays: 8, tris: 1 }
    }
}

/// The bytes a batch of `rays` rays and `tris` triangles takes in a task (its control word,
/// padded rays and padded triangles).
pub fn batch_bytes(rays: usize, tris: usize, b: Bundles) -> usize {
    held_batch_bytes(rays, b) + 4 * tris.div_ceil(b.tris as usize) * b.tris as usize * TRI_WORDS
}

/// The bytes a batch of `rays` rays and `tris` triangles takes in a task of either version:
/// [`held_batch_bytes`] where the triangles are `held`, else [`batch_bytes`].
pub fn task_batch_bytes(held: bool, rays: usize, tris: usize, b: Bundles) -> usize {
    if held {
        held_batch_bytes(rays, b)
    } else {
        batch_bytes(rays, tris, b)
    }
}

/// The bytes a batch of `rays` rays takes in a version 2 task (its control word and padded
/// rays; the triangles are held).
pub fn held_batch_bytes(rays: usize, b: Bundles) -> usize {
    4 * (BATCH_WORDS + rays.div_ceil(b.rays as usize) * b.rays as usize * RAY_WORDS)
}

/// A mesh's triangles as the co-processor holds them: 9 f32 per triangle, the layout of a
/// task's triangles (unpadded).
pub type HeldMesh = Arc<dyn AsRef<[f32]> + Send + Sync>;

/// The triangles a co-processor holds for version 2 tasks: one slice per mesh, shared (the
/// host's own copy, memory-mapped, for a co-processor in the host's memory).
#[derive(Clone, Default)]
pub struct Held {
    meshes: Arc<[HeldMesh]>,
}

impl std::fmt::Debug for Held {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Held").field("meshes", &self.meshes.len()).field("bytes", &self.bytes()).finish()
    }
}

impl Held {
    pub fn new(meshes: Vec<HeldMesh>) -> Held {
        Held { meshes: meshes.into() }
    }

    /// Mesh `m`'s triangles (9 words each), if it is held.
    pub fn mesh(&self, m: u32) -> Option<&[f32]> {
        self.meshes.get(m as usize).map(|x| (**x).as_ref())
    }

    pub fn len(&self) -> usize {
        self.meshes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.meshes.is_empty()
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        self.meshes.iter().map(|m| 4 * (**m).as_ref().len() as u64).sum()
    }

    /// Whether these are exactly `meshes` (the same memory, mesh by mesh). The held slices
    /// keep their memory alive, so equal addresses mean equal triangles.
    pub fn is(&self, meshes: &[&[f32]]) -> bool {
        self.meshes.len() == meshes.len()
            && self.meshes.iter().zip(meshes).all(|(h, m)| {
                let h = (**h).as_ref();
                std::ptr::eq(h.as_ptr(), m.as_ptr()) && h.len() == m.len()
            })
    }
}

/// Builds a task buffer batch by batch.
#[derive(Clone, Debug)]
pub struct TaskBuilder {
    program: Program,
    bundles: Bundles,
    batches: Vec<(Vec<WireRay>, Vec<[f32; 9]>)>,
    words: usize,
}

impl TaskBuilder {
    pub fn new(program: Program, bundles: Bundles) -> TaskBuilder {
        TaskBuilder { program, bundles, batches: Vec::new(), words: HEADER_WORDS }
    }

    /// Bytes the task would take with one more batch of this size.
    pub fn bytes_with(&self, rays: usize, tris: usize) -> usize {
        4 * self.words + batch_bytes(rays, tris, self.bundles)
    }

    pub fn bytes(&self) -> usize {
        4 * self.words
    }

    pub fn batch_count(&self) -> usize {
        self.batches.len()
    }

    pub fn push(&mut self, rays: Vec<WireRay>, tris: Vec<[f32; 9]>) {
        self.words += batch_bytes(rays.len(), tris.len(), self.bundles) / 4;
        self.batches.push((rays, tris));
    }

    /// Encodes the task into `out` (cleared first), reusing its allocation.
    /// The same task in version 2: its batches' triangles, batch after batch, as one held mesh
    /// (mesh `mesh` of the returned [`Held`], after `mesh` empty ones), and the task encoded
    /// against it.
    pub fn encode_held(&self, mesh: u32) -> (Held, Vec<u32>) {
        let tris: Vec<f32> = self.batches.iter().flat_map(|(_, t)| t.iter().flatten().copied()).collect();
        let mut meshes: Vec<HeldMesh> = (0..mesh).map(|_| Arc::new(Vec::<f32>::new()) as HeldMesh).collect();
        meshes.push(Arc::new(tris));
        let mut first = Vec::with_capacity(self.batches.len());
        let mut n = 0u32;
        for (_, t) in &self.batches {
            first.push(n);
            n += t.len() as u32;
        }
        let sizes: Vec<(usize, usize)> = self.batches.iter().map(|(r, t)| (r.len(), t.len())).collect();
        let mut out = Vec::new();
        let ray = |b: usize, i: usize| self.batches[b].0[i];
        encode_task_from(
            self.program,
            self.bundles,
            &sizes,
            &ray,
            TriSource::Held(&|b| (mesh, first[b])),
            &mut out,
        );
        (Held::new(meshes), out)
    }

    pub fn encode_into(&self, out: &mut Vec<u32>) {
        let sizes: Vec<(usize, usize)> = self.batches.iter().map(|(r, t)| (r.len(), t.len())).collect();
        encode_task(
            self.program,
            self.bundles,
            &sizes,
            |b, i| self.batches[b].0[i],
            |b, out| out.copy_from_slice(bytemuck::cast_slice(&self.batches[b].1)),
            out,
        );
        debug_assert_eq!(out.len(), self.words);
    }

    pub fn encode(&self) -> Vec<u32> {
        let mut v = Vec::new();
        self.encode_into(&mut v);
        v
    }
}

/// Encodes a task whose batch `b` has `sizes[b] = (rays, triangles)`, asking `ray(b, i)` for
/// its rays and `tris(b, out)` to write its triangles into `out` (exactly `9 * sizes[b].1`
/// words: the vertices' coordinates as f32 bits, in one copy where they lie together). A
/// version 1 task; [`encode_task_from`] also writes version 2 ones.
pub fn encode_task(
    program: Program,
    bundles: Bundles,
    sizes: &[(usize, usize)],
    ray: impl Fn(usize, usize) -> WireRay + Sync,
    tris: impl Fn(usize, &mut [u32]) + Sync,
    out: &mut Vec<u32>,
) {
    encode_task_from(program, bundles, sizes, &ray, TriSource::Inline(&tris), out)
}

/// Where the triangles of the batches come from when a task is encoded.
#[derive(Clone, Copy)]
pub enum TriSource<'f> {
    /// In the task (version 1): `f(b, out)` writes batch `b`'s triangles into `out`.
    Inline(&'f (dyn Fn(usize, &mut [u32]) + Sync)),
    /// Held by the co-processor (version 2): `f(b)` is batch `b`'s (held mesh, first triangle).
    Held(&'f (dyn Fn(usize) -> (u32, u32) + Sync)),
}

/// Encodes a task (see [`encode_task`]) with its triangles from `tris`: the one place the
/// layout is written. The batches are written in parallel (a task's rays and triangles are
/// megabytes; one thread copying them was a tenth of a deferred render whose waves make one
/// task each).
pub fn encode_task_from(
    program: Program,
    bundles: Bundles,
    sizes: &[(usize, usize)],
    ray: &(dyn Fn(usize, usize) -> WireRay + Sync),
    tris: TriSource<'_>,
    out: &mut Vec<u32>,
) {
    use rayon::prelude::*;
    let (rb, tb) = (bundles.rays as usize, bundles.tris as usize);
    let held = matches!(tris, TriSource::Held(_));
    let bytes = |nr: usize, nt: usize| task_batch_bytes(held, nr, nt, bundles);
    let words = HEADER_WORDS + sizes.iter().map(|&(r, t)| bytes(r, t) / 4).sum::<usize>();
    // Every word is written below, padding included, so a reused buffer is not cleared first
    // (a memset of megabytes per task): it is only cut or grown to size.
    if out.len() > words {
        out.truncate(words);
    } else {
        out.resize(words, 0);
    }
    let (control, payload) = out.split_at_mut(HEADER_WORDS + BATCH_WORDS * sizes.len());
    let total_rays: usize = sizes.iter().map(|x| x.0).sum();
    let total_tris: usize = sizes.iter().map(|x| x.1).sum();
    let version = if held { HELD_VERSION } else { PROTOCOL_VERSION };
    control[..HEADER_WORDS].copy_from_slice(&[
        TASK_MAGIC,
        version as u32 | ((program as u32) << 16),
        sizes.len() as u32,
        total_rays as u32,
        total_tris as u32,
        words as u32,
        bundles.rays | (bundles.tris << 16),
        0,
    ]);
    let mut off = HEADER_WORDS + BATCH_WORDS * sizes.len();
    let mut result = 0u32;
    for (b, (&(nr, nt), cw)) in
        sizes.iter().zip(control[HEADER_WORDS..].chunks_exact_mut(BATCH_WORDS)).enumerate()
    {
        let ray_off = off;
        let (tri_off, mesh) = match tris {
            TriSource::Inline(_) => {
                let t = ray_off + nr.div_ceil(rb) * rb * RAY_WORDS;
                off = t + nt.div_ceil(tb) * tb * TRI_WORDS;
                (t, 0)
            }
            TriSource::Held(at) => {
                off = ray_off + nr.div_ceil(rb) * rb * RAY_WORDS;
                let (mesh, first) = at(b);
                (first as usize, mesh)
            }
        };
        cw.copy_from_slice(&[
            ray_off as u32,
            nr as u32,
            nr.div_ceil(rb) as u32,
            tri_off as u32,
            nt as u32,
            nt.div_ceil(tb) as u32,
            result,
            mesh,
        ]);
        result += nr as u32;
    }
    // The batches' payloads follow the control words in batch order: cut the rest of the
    // buffer into one slice per batch and fill them at once.
    let mut rest = payload;
    let mut parts = Vec::with_capacity(sizes.len());
    for (b, &(nr, nt)) in sizes.iter().enumerate() {
        let (part, tail) = rest.split_at_mut(bytes(nr, nt) / 4 - BATCH_WORDS);
        parts.push((b, part));
        rest = tail;
    }
    let pad = WireRay { tmin: 1.0, tmax: 0.0, ..Default::default() };
    parts.into_par_iter().with_min_len(8).for_each(|(b, part)| {
        let (nr, nt) = sizes[b];
        let (ray_part, tri_part) = part.split_at_mut(nr.div_ceil(rb) * rb * RAY_WORDS);
        for (bundle, words) in ray_part.chunks_exact_mut(rb * RAY_WORDS).enumerate() {
            for k in 0..rb {
                let i = bundle * rb + k;
                let r = if i < nr { ray(b, i) } else { pad };
                let f = [r.origin[0], r.origin[1], r.origin[2], r.dir[0], r.dir[1], r.dir[2], r.tmin, r.tmax];
                for (field, v) in f.iter().enumerate() {
                    words[field * rb + k] = v.to_bits();
                }
            }
        }
        if let TriSource::Inline(write) = tris {
            let (real, padding) = tri_part.split_at_mut(nt * TRI_WORDS);
            write(b, real);
            padding.fill(0);
        }
    });
    debug_assert_eq!(out.len(), words);
}

/// A decoded, validated view of a task buffer. Every offset and count has been checked, so
/// backends can index it without further checks.
#[derive(Clone, Copy, Debug)]
pub struct TaskView<'a> {
    pub words: &'a [u32],
    pub program: Program,
    pub bundles: Bundles,
    pub batch_count: u32,
    pub total_rays: u32,
    pub total_tris: u32,
    /// The triangles the co-processor holds, for a version 2 task (`None` for version 1).
    pub held: Option<&'a Held>,
}

impl<'a> TaskView<'a> {
    /// Decodes and checks a task given as bytes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<TaskView<'a>, ProtocolError> {
        if !bytes.len().is_multiple_of(4) || bytes.len() < 4 * HEADER_WORDS {
            return Err(ProtocolError::Size(bytes.len()));
        }
        match bytemuck::try_cast_slice::<u8, u32>(bytes) {
            Ok(w) if cfg!(target_endian = "little") => TaskView::parse(w),
            _ => Err(ProtocolError::Size(bytes.len())),
        }
    }

    /// Decodes and checks a task given as words (version 1: a co-processor that holds no
    /// triangles refuses version 2 tasks).
    pub fn parse(w: &'a [u32]) -> Result<TaskView<'a>, ProtocolError> {
        TaskView::parse_held(w, None)
    }

    /// Decodes and checks a task of either version, version 2 against the triangles `held`.
    pub fn parse_held(w: &'a [u32], held: Option<&'a Held>) -> Result<TaskView<'a>, ProtocolError> {
        if w.len() < HEADER_WORDS {
            return Err(ProtocolError::Size(w.len() * 4));
        }
        if w[0] != TASK_MAGIC {
            return Err(ProtocolError::Magic(w[0]));
        }
        let version = (w[1] & 0xffff) as u16;
        let held = match version {
            PROTOCOL_VERSION => None,
            HELD_VERSION => Some(held.ok_or(ProtocolError::NotHeld)?),
            _ => return Err(ProtocolError::Version(version)),
        };
        let program = match (w[1] >> 16) as u16 {
            0 => Program::ClosestHit,
            1 => Program::AnyHit,
            p => return Err(ProtocolError::Program(p)),
        };
        if w[5] as usize != w.len() {
            return Err(ProtocolError::Length { stated: w[5], actual: w.len() });
        }
        let bundles = Bundles { rays: w[6] & 0xffff, tris: w[6] >> 16 };
        if !(1..=64).contains(&bundles.rays) || !(1..=64).contains(&bundles.tris) {
            return Err(ProtocolError::Bundle { rays: bundles.rays, tris: bundles.tris });
        }
        let nb = w[2];
        let ctrl_end = HEADER_WORDS as u64 + BATCH_WORDS as u64 * nb as u64;
        if ctrl_end > w.len() as u64 {
            return Err(ProtocolError::Batches(nb));
        }
        let view = TaskView {
            words: w,
            program,
            bundles,
            batch_count: nb,
            total_rays: w[3],
            total_tris: w[4],
            held,
        };
        let (mut rays, mut tris) = (0u64, 0u64);
        let len = w.len() as u64;
        for b in 0..nb {
            let h = view.raw_batch(b);
            let bad = |field, value, why| Err(ProtocolError::Batch { batch: b, field, value, why });
            if h.ray_bundles as u64 != (h.ray_count as u64).div_ceil(bundles.rays as u64) {
                return bad("ray bundles", h.ray_bundles, "does not match the ray count and bundle size");
            }
            if h.tri_bundles as u64 != (h.tri_count as u64).div_ceil(bundles.tris as u64) {
                return bad(
                    "triangle bundles",
                    h.tri_bundles,
                    "does not match the triangle count and bundle size",
                );
            }
            let ray_end = h.ray_offset as u64 + h.ray_bundles as u64 * bundles.rays as u64 * RAY_WORDS as u64;
            if (h.ray_offset as u64) < ctrl_end || ray_end > len {
                return bad("ray offset", h.ray_offset, "the rays lie outside the buffer's data area");
            }
            match held {
                None => {
                    let tri_end =
                        h.tri_offset as u64 + h.tri_bundles as u64 * bundles.tris as u64 * TRI_WORDS as u64;
                    if (h.tri_offset as u64) < ctrl_end || tri_end > len {
                        return bad(
                            "triangle offset",
                            h.tri_offset,
                            "the triangles lie outside the buffer's data area",
                        );
                    }
                }
                Some(held) => {
                    let Some(mesh) = held.mesh(h.mesh) else {
                        return bad("held mesh", h.mesh, "the co-processor holds no such mesh");
                    };
                    if h.tri_offset as u64 + h.tri_count as u64 > (mesh.len() / TRI_WORDS) as u64 {
                        return bad(
                            "triangle offset",
                            h.tri_offset,
                            "the triangles lie outside the held mesh",
                        );
                    }
                }
            }
            if h.result_offset as u64 != rays {
                return bad("result offset", h.result_offset, "must equal the rays of the batches before it");
            }
            rays += h.ray_count as u64;
            tris += h.tri_count as u64;
        }
        if rays != w[3] as u64 {
            return Err(ProtocolError::Total { word: 3, field: "total rays", stated: w[3], actual: rays });
        }
        if tris != w[4] as u64 {
            return Err(ProtocolError::Total {
                word: 4,
                field: "total triangles",
                stated: w[4],
                actual: tris,
            });
        }
        Ok(view)
    }

    fn raw_batch(&self, b: u32) -> BatchHeader {
        let o = HEADER_WORDS + BATCH_WORDS * b as usize;
        let w = &self.words[o..o + BATCH_WORDS];
        BatchHeader {
            ray_offset: w[0],
            ray_count: w[1],
            ray_bundles: w[2],
            tri_offset: w[3],
            tri_count: w[4],
            tri_bundles: w[5],
            result_offset: w[6],
            mesh: w[7],
        }
    }

    /// Batch `b`'s control word.
    pub fn batch(&self, b: u32) -> BatchHeader {
        self.raw_batch(b)
    }

    /// The f32 words of a batch's ray bundles (SoA per bundle).
    pub fn rays(&self, h: &BatchHeader) -> &'a [f32] {
        let n = h.ray_bundles as usize * self.bundles.rays as usize * RAY_WORDS;
        bytemuck::cast_slice(&self.words[h.ray_offset as usize..h.ray_offset as usize + n])
    }

    /// The f32 words of a batch's triangles, 9 per triangle (padding excluded): in the task, or
    /// in the held mesh for version 2.
    pub fn tris(&self, h: &BatchHeader) -> &'a [f32] {
        let (first, n) = (h.tri_offset as usize, h.tri_count as usize * TRI_WORDS);
        match self.held {
            None => bytemuck::cast_slice(&self.words[first..first + n]),
            Some(held) => {
                let mesh = held.mesh(h.mesh).expect("checked when parsed");
                &mesh[first * TRI_WORDS..first * TRI_WORDS + n]
            }
        }
    }

    /// Ray `i` of a batch, read from its bundle.
    pub fn ray(&self, h: &BatchHeader, i: usize) -> WireRay {
        let n = self.bundles.rays as usize;
        let r = self.rays(h);
        let (b, k) = (i / n, i % n);
        let f = |field: usize| r[b * n * RAY_WORDS + field * n + k];
        WireRay { origin: [f(0), f(1), f(2)], dir: [f(3), f(4), f(5)], tmin: f(6), tmax: f(7) }
    }
}

/// Encodes results (4 words per ray).
pub fn encode_results(hits: &[WireHit], out: &mut Vec<u32>) {
    out.clear();
    for h in hits {
        out.extend_from_slice(&[h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.index]);
    }
}

/// Decodes results for a task of `rays` rays.
pub fn decode_results(words: &[u32], rays: usize) -> Result<Vec<WireHit>, ProtocolError> {
    if words.len() != rays * RESULT_WORDS {
        return Err(ProtocolError::Results { expected: rays, actual: words.len() / RESULT_WORDS });
    }
    Ok(words
        .chunks_exact(4)
        .map(|w| WireHit {
            t: f32::from_bits(w[0]),
            u: f32::from_bits(w[1]),
            v: f32::from_bits(w[2]),
            index: w[3],
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(program: Program, bundles: Bundles) -> TaskBuilder {
        let mut t = TaskBuilder::new(program, bundles);
        let ray =
            |k: f32| WireRay { origin: [k, 1.0, 2.0], dir: [0.0, 0.0, -1.0], tmin: 0.0, tmax: f32::INFINITY };
        t.push((0..11).map(|k| ray(k as f32)).collect(), vec![[1.0; 9], [2.0; 9], [3.0; 9]]);
        t.push(vec![ray(20.0)], vec![[4.0; 9]]);
        t
    }

    #[test]
    fn encode_decode_round_trip() {
        for bundles in
            [Bundles { rays: 8, tris: 1 }, Bundles { rays: 4, tris: 8 }, Bundles { rays: 1, tris: 1 }]
        {
            let t = sample(Program::AnyHit, bundles);
            let w = t.encode();
            assert_eq!(w.len() * 4, t.bytes());
            let v = TaskView::parse(&w).unwrap();
            assert_eq!((v.program, v.batch_count, v.total_rays, v.total_tris), (Program::AnyHit, 2, 12, 4));
            let b0 = v.batch(0);
            assert_eq!(v.ray(&b0, 10).origin[0], 10.0);
            assert_eq!(v.tris(&b0)[9], 2.0);
            let b1 = v.batch(1);
            assert_eq!((b1.result_offset, v.ray(&b1, 0).origin[0]), (11, 20.0));
            let bytes: Vec<u8> = w.iter().flat_map(|x| x.to_le_bytes()).collect();
            assert!(TaskView::from_bytes(&bytes).is_ok());
        }
    }

    #[test]
    fn a_reused_buffer_encodes_as_a_fresh_one() {
        // Padding (ray lanes, triangle slots) is written, not left from the buffer's last task.
        for bundles in [Bundles { rays: 8, tris: 1 }, Bundles { rays: 4, tris: 8 }] {
            let t = sample(Program::ClosestHit, bundles);
            let fresh = t.encode();
            for len in [0, fresh.len() / 2, fresh.len(), 3 * fresh.len()] {
                let mut reused = vec![0xdead_beef_u32; len];
                t.encode_into(&mut reused);
                assert_eq!(reused, fresh, "{bundles:?}, buffer of {len} words before");
            }
        }
    }

    #[test]
    fn held_tasks_round_trip_and_name_the_bad_field() {
        for bundles in [Bundles { rays: 8, tris: 1 }, Bundles { rays: 4, tris: 8 }] {
            let t = sample(Program::ClosestHit, bundles);
            let (held, w) = t.encode_held(2);
            assert_eq!((held.len(), held.bytes()), (3, 4 * 9 * 4));
            // Only the rays travel: header, two control words, 2 and 1 ray bundles.
            let rb = bundles.rays as usize;
            assert_eq!(w.len(), HEADER_WORDS + 2 * BATCH_WORDS + (11usize.div_ceil(rb) + 1) * rb * RAY_WORDS);
            assert_eq!(TaskView::parse(&w).unwrap_err(), ProtocolError::NotHeld);
            let v = TaskView::parse_held(&w, Some(&held)).unwrap();
            assert_eq!((v.batch_count, v.total_rays, v.total_tris), (2, 12, 4));
            let (b0, b1) = (v.batch(0), v.batch(1));
            assert_eq!(v.tris(&b0), &[[1.0f32; 9], [2.0; 9], [3.0; 9]].concat()[..]);
            assert_eq!(v.tris(&b1), &[4.0f32; 9][..]);
            assert_eq!((b1.mesh, b1.tri_offset, v.ray(&b1, 0).origin[0]), (2, 3, 20.0));
            // A version 1 task decodes the same against held triangles (they are not used).
            let inline = t.encode();
            let v1 = TaskView::parse_held(&inline, Some(&held)).unwrap();
            assert_eq!(v1.tris(&v1.batch(0)), v.tris(&b0));
            let check = |f: &dyn Fn(&mut Vec<u32>), want: &str| {
                let mut x = w.clone();
                f(&mut x);
                let e = TaskView::parse_held(&x, Some(&held)).unwrap_err().to_string();
                assert!(e.contains(want), "expected \"{want}\" in: {e}");
            };
            check(&|x| x[HEADER_WORDS + 8 + 7] = 3, "held mesh");
            check(&|x| x[HEADER_WORDS + 8 + 3] = 4, "outside the held mesh");
            check(&|x| x[HEADER_WORDS + 3] = u32::MAX, "outside the held mesh");
            check(&|x| x[HEADER_WORDS] = 3, "ray offset");
        }
    }

    #[test]
    fn decoder_names_the_bad_field() {
        let w = sample(Program::ClosestHit, Bundles::default()).encode();
        let check = |f: &dyn Fn(&mut Vec<u32>), want: &str| {
            let mut x = w.clone();
            f(&mut x);
            let e = TaskView::parse(&x).unwrap_err().to_string();
            assert!(e.contains(want), "expected \"{want}\" in: {e}");
        };
        check(&|x| x[0] = 7, "magic");
        check(&|x| x[1] = 3, "version 3");
        check(&|x| x[1] = 2, "holds no triangles");
        check(&|x| x[1] = 1 | (5 << 16), "program 5");
        check(&|x| x[2] = 1000, "batch control words");
        check(&|x| x[3] = 99, "total rays");
        check(&|x| x[5] += 1, "header says");
        check(&|x| x.truncate(40), "header says");
        check(&|x| x[6] = 0, "bundle sizes");
        check(&|x| x[HEADER_WORDS] = 3, "ray offset");
        check(&|x| x[HEADER_WORDS + 3] = u32::MAX, "triangle offset");
        check(&|x| x[HEADER_WORDS + 1] = 40, "ray bundles");
        check(&|x| x[HEADER_WORDS + 8 + 6] = 0, "result offset");
        assert!(TaskView::from_bytes(&[1, 2, 3]).is_err());
        assert!(decode_results(&[0; 8], 3).is_err());
    }
}
