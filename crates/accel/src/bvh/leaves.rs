//! A mesh tree's triangles as its leaves hold them, in one of two forms that every traversal
//! reads alike ([`Leaves::get`] hands each a [`TriBlock`]):
//!
//! - **blocks**: 8-lane [`TriBlock`]s, each triangle's corner, edges and id copied in for SIMD
//!   (40 bytes a triangle, 320 a block): the fastest leaf test;
//! - **indexed** (`coray bvh --indexed`): per lane only the triangle's id and its corners'
//!   places in the tree's table of distinct positions ([`SlotBlock`]: 8 bytes a triangle
//!   with two-byte places and ids, a block one cache line; 10 with two-byte places and
//!   four-byte ids; 16 with four-byte both), plus 12 bytes per distinct position (about half
//!   a position per triangle on a closed mesh). A leaf test first makes the block (the
//!   corner, and the edges `b - a`, `c - a` computed as the build computes them), so the hits
//!   are the blocks' bit for bit; it costs the gathers.
//!
//! The positions are the blob's, bit for bit (a stored tree's are checked against it at load),
//! shared where they are the same bits, in the order the leaves first name them.

use super::mesh::{TriBlock, LANES};
use super::store::{Plain, Store};
use coray_geom::Vec3;
use std::collections::HashMap;
use std::mem::MaybeUninit;
use std::sync::Arc;

/// Eight triangles by their corners' places in the tree's positions (`v[corner][lane]`) and
/// their source ids (`I` and `P`: two or four bytes each); unused lanes (last in their block)
/// have the id [`Place::UNUSED`] and places zero.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlotBlock<I, P> {
    pub v: [[I; LANES]; 3],
    pub prim: [P; LANES],
}

// SAFETY: `repr(C)` of `u16` arrays (64 bytes, no padding).
unsafe impl Plain for SlotBlock<u16, u16> {}
// SAFETY: `repr(C)` of `u16` and `u32` arrays (48 bytes, then the ids at a multiple of 4).
unsafe impl Plain for SlotBlock<u16, u32> {}
// SAFETY: `repr(C)` of `u32` arrays.
unsafe impl Plain for SlotBlock<u32, u32> {}

const _: () = assert!(size_of::<SlotBlock<u16, u16>>() == 64);
const _: () = assert!(size_of::<SlotBlock<u16, u32>>() == 80);
const _: () = assert!(size_of::<SlotBlock<u32, u32>>() == 128);

/// A corner's place in the positions, or a source id: two or four bytes.
pub trait Place: Copy + Default + PartialEq + 'static {
    /// An unused lane's id.
    const UNUSED: Self;
    fn at(self) -> usize;
    fn from_usize(i: usize) -> Option<Self>;
    /// As a source id: the value, `u32::MAX` for [`Place::UNUSED`].
    #[inline(always)]
    fn id(self) -> u32 {
        if self == Self::UNUSED {
            u32::MAX
        } else {
            self.at() as u32
        }
    }
}

impl Place for u16 {
    const UNUSED: u16 = u16::MAX;
    #[inline(always)]
    fn at(self) -> usize {
        self as usize
    }
    fn from_usize(i: usize) -> Option<u16> {
        u16::try_from(i).ok()
    }
}

impl Place for u32 {
    const UNUSED: u32 = u32::MAX;
    #[inline(always)]
    fn at(self) -> usize {
        self as usize
    }
    fn from_usize(i: usize) -> Option<u32> {
        u32::try_from(i).ok()
    }
}

/// The slot blocks, in the narrowest form a tree's counts allow ([`Slots::form_for`]):
/// two-byte places where the tree has at most 65,536 distinct positions, and with them
/// two-byte ids where its mesh has at most 65,535 source triangles (`u16::MAX` marks an unused
/// lane); else four-byte ids, or four-byte both.
#[derive(Clone, Debug)]
pub enum Slots {
    Narrow(Store<SlotBlock<u16, u16>>),
    Mixed(Store<SlotBlock<u16, u32>>),
    Wide(Store<SlotBlock<u32, u32>>),
}

/// The slot blocks' forms, as [`Slots`] holds them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlotForm {
    /// Two-byte places and ids.
    Narrow,
    /// Two-byte places, four-byte ids.
    Mixed,
    /// Four-byte places and ids.
    Wide,
}

/// `$body` with `$s` bound to the store of whichever form `$slots` holds.
macro_rules! each_form {
    ($slots:expr, $s:ident => $body:expr) => {
        match $slots {
            $crate::bvh::leaves::Slots::Narrow($s) => $body,
            $crate::bvh::leaves::Slots::Mixed($s) => $body,
            $crate::bvh::leaves::Slots::Wide($s) => $body,
        }
    };
}
pub(crate) use each_form;

impl SlotForm {
    /// Bytes of one slot block.
    pub fn block_bytes(self) -> usize {
        match self {
            SlotForm::Narrow => size_of::<SlotBlock<u16, u16>>(),
            SlotForm::Mixed => size_of::<SlotBlock<u16, u32>>(),
            SlotForm::Wide => size_of::<SlotBlock<u32, u32>>(),
        }
    }

    /// Bytes of one place, and of one id.
    pub fn widths(self) -> (usize, usize) {
        match self {
            SlotForm::Narrow => (2, 2),
            SlotForm::Mixed => (2, 4),
            SlotForm::Wide => (4, 4),
        }
    }
}

impl Slots {
    /// The form for a tree of `positions` distinct positions over a mesh of `source`
    /// source triangles (ids below `source`): the narrowest that holds them.
    pub fn form_for(positions: usize, source: usize) -> SlotForm {
        match (positions <= 1 << 16, source < u16::MAX as usize + 1) {
            (true, true) => SlotForm::Narrow,
            (true, false) => SlotForm::Mixed,
            (false, _) => SlotForm::Wide,
        }
    }

    /// The `count` slot blocks of form `form` at `offset` in `map` (`None` where they do not
    /// fit it or are not aligned for it).
    pub fn mapped(form: SlotForm, map: &Arc<memmap2::Mmap>, offset: usize, count: usize) -> Option<Slots> {
        Some(match form {
            SlotForm::Narrow => Slots::Narrow(Store::mapped(map.clone(), offset, count)?),
            SlotForm::Mixed => Slots::Mixed(Store::mapped(map.clone(), offset, count)?),
            SlotForm::Wide => Slots::Wide(Store::mapped(map.clone(), offset, count)?),
        })
    }

    pub fn form(&self) -> SlotForm {
        match self {
            Slots::Narrow(_) => SlotForm::Narrow,
            Slots::Mixed(_) => SlotForm::Mixed,
            Slots::Wide(_) => SlotForm::Wide,
        }
    }

    pub fn len(&self) -> usize {
        each_form!(self, s => s.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn bytes(&self) -> usize {
        self.len() * self.form().block_bytes()
    }

    fn is_mapped(&self) -> bool {
        each_form!(self, s => s.is_mapped())
    }
}

/// The indexed form: slot blocks and the distinct positions they name.
#[derive(Clone, Debug)]
pub struct Indexed {
    pub slots: Slots,
    pub positions: Store<[f32; 3]>,
    /// Whether blocks are made with AVX2's gathers (where the processor has them; the same
    /// bits as lane by lane).
    avx2: bool,
}

impl Indexed {
    pub fn new(slots: Slots, positions: Store<[f32; 3]>) -> Indexed {
        Indexed { slots, positions, avx2: super::wide::avx2_level() }
    }

    /// Makes blocks lane by lane (`on` false, for tests of the portable paths) or with AVX2
    /// (where available).
    pub fn set_simd(&mut self, on: bool) {
        self.avx2 = on && super::wide::avx2_level();
    }
}

/// A mesh tree's triangles (see the module's documentation).
#[derive(Clone, Debug)]
pub enum Leaves {
    Blocks(Store<TriBlock>),
    Indexed(Indexed),
}

impl Default for Leaves {
    fn default() -> Leaves {
        Leaves::Blocks(Store::default())
    }
}

/// The block of slot block `s`: each used lane's corner and edges from its positions, as the
/// build computes them (`b - a`, `c - a` in `f32`), unused lanes blank.
#[inline(always)]
fn decode<'a, I: Place, P: Place>(
    s: &SlotBlock<I, P>,
    pos: &[[f32; 3]],
    avx2: bool,
    out: &'a mut MaybeUninit<TriBlock>,
) -> &'a TriBlock {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only set where the processor has AVX2.
        unsafe { decode_avx2(s, pos, out) };
        // SAFETY: `decode_avx2` wrote every field.
        return unsafe { out.assume_init_ref() };
    }
    let _ = avx2;
    let mut b = TriBlock::BLANK;
    for l in 0..LANES {
        if s.prim[l] == P::UNUSED {
            break;
        }
        let [a, p, q] = [0, 1, 2].map(|j| pos[s.v[j][l].at()]);
        for ax in 0..3 {
            b.a[ax][l] = a[ax];
            b.e1[ax][l] = p[ax] - a[ax];
            b.e2[ax][l] = q[ax] - a[ax];
        }
    }
    b.prim = s.prim.map(P::id);
    out.write(b)
}

/// [`decode`] with AVX2: each row gathered for the eight lanes (masked to the used ones, the
/// others zero), the edges one subtraction each, so the same bits lane by lane.
///
/// # Safety
/// The processor must have AVX2; every used lane's places must name positions in `pos`
/// ([`Leaves::validate`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn decode_avx2<I: Place, P: Place>(
    s: &SlotBlock<I, P>,
    pos: &[[f32; 3]],
    out: &mut MaybeUninit<TriBlock>,
) {
    use std::arch::x86_64::*;
    // The ids as four bytes each, an unused lane's as `u32::MAX` (two-byte ids' `u16::MAX`
    // widened, then every bit set where it was).
    let prim = if size_of::<P>() == 2 {
        let p = _mm256_cvtepu16_epi32(_mm_loadu_si128(s.prim.as_ptr() as *const __m128i));
        _mm256_or_si256(p, _mm256_cmpeq_epi32(p, _mm256_set1_epi32(u16::MAX as i32)))
    } else {
        _mm256_loadu_si256(s.prim.as_ptr() as *const __m256i)
    };
    let used = _mm256_castsi256_ps(_mm256_xor_si256(
        _mm256_cmpeq_epi32(prim, _mm256_set1_epi32(-1)),
        _mm256_set1_epi32(-1),
    ));
    let places = |j: usize| {
        let v = if size_of::<I>() == 2 {
            _mm256_cvtepu16_epi32(_mm_loadu_si128(s.v[j].as_ptr() as *const __m128i))
        } else {
            _mm256_loadu_si256(s.v[j].as_ptr() as *const __m256i)
        };
        // Three floats a position.
        _mm256_add_epi32(v, _mm256_add_epi32(v, v))
    };
    let (va, vp, vq) = (places(0), places(1), places(2));
    let base = pos.as_ptr() as *const f32;
    let b = out.as_mut_ptr();
    let zero = _mm256_setzero_ps();
    for ax in 0..3 {
        let row = base.wrapping_add(ax);
        let a = _mm256_mask_i32gather_ps::<4>(zero, row, va, used);
        let p = _mm256_mask_i32gather_ps::<4>(zero, row, vp, used);
        let q = _mm256_mask_i32gather_ps::<4>(zero, row, vq, used);
        _mm256_store_ps((*b).a[ax].as_mut_ptr(), a);
        _mm256_store_ps((*b).e1[ax].as_mut_ptr(), _mm256_sub_ps(p, a));
        _mm256_store_ps((*b).e2[ax].as_mut_ptr(), _mm256_sub_ps(q, a));
    }
    _mm256_store_si256((*b).prim.as_mut_ptr() as *mut __m256i, prim);
}

impl Leaves {
    /// Blocks in the tree (leaves name them by index).
    #[inline]
    pub fn len(&self) -> usize {
        match self {
            Leaves::Blocks(b) => b.len(),
            Leaves::Indexed(x) => x.slots.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn is_indexed(&self) -> bool {
        matches!(self, Leaves::Indexed(_))
    }

    /// Block `i` as the leaf tests read it: the stored block, or the one made from its slots
    /// in `scratch`. Panics for `i` beyond [`Leaves::len`] (leaves are validated to name blocks
    /// that exist, and slots positions that exist).
    #[inline(always)]
    pub fn get<'a>(&'a self, i: usize, scratch: &'a mut MaybeUninit<TriBlock>) -> &'a TriBlock {
        match self {
            Leaves::Blocks(b) => &b[i],
            Leaves::Indexed(x) => each_form!(&x.slots, s => decode(&s[i], &x.positions, x.avx2, scratch)),
        }
    }

    /// Block `i`, by value.
    pub fn block(&self, i: usize) -> TriBlock {
        let mut s = MaybeUninit::uninit();
        *self.get(i, &mut s)
    }

    /// Lane `l` of block `i`'s edges `b - a` and `c - a` (its block's, bit for bit), if the
    /// block exists and the lane is used.
    #[inline]
    pub fn edges(&self, i: usize, l: usize) -> Option<([f32; 3], [f32; 3])> {
        fn of<I: Place, P: Place>(
            s: &SlotBlock<I, P>,
            l: usize,
            pos: &[[f32; 3]],
        ) -> Option<([f32; 3], [f32; 3])> {
            if *s.prim.get(l)? == P::UNUSED {
                return None;
            }
            let [a, p, q] = [0, 1, 2].map(|j| pos[s.v[j][l].at()]);
            Some(([0, 1, 2].map(|ax| p[ax] - a[ax]), [0, 1, 2].map(|ax| q[ax] - a[ax])))
        }
        match self {
            Leaves::Blocks(b) => {
                let b = b.get(i)?;
                (*b.prim.get(l)? != u32::MAX).then(|| (b.edge1(l), b.edge2(l)))
            }
            Leaves::Indexed(x) => each_form!(&x.slots, s => of(s.get(i)?, l, &x.positions)),
        }
    }

    /// The source ids of block `i`'s lanes (`u32::MAX` for unused ones).
    #[inline]
    pub fn prims(&self, i: usize) -> [u32; LANES] {
        match self {
            Leaves::Blocks(b) => b[i].prim,
            Leaves::Indexed(x) => each_form!(&x.slots, s => s[i].prim.map(Place::id)),
        }
    }

    /// Asks for block `i`'s bytes ahead of its test (nothing where there is no block `i`).
    #[inline(always)]
    pub fn prefetch(&self, i: usize) {
        let (p, len) = match self {
            Leaves::Blocks(b) => match b.get(i) {
                Some(b) => (b as *const TriBlock as *const u8, size_of::<TriBlock>()),
                None => return,
            },
            Leaves::Indexed(x) => {
                match each_form!(&x.slots, s => s.get(i).map(|b| (b as *const _ as *const u8, size_of_val(b))))
                {
                    Some(p) => p,
                    None => return,
                }
            }
        };
        super::wide::prefetch_bytes(p, len);
    }

    /// Bytes of the blocks (or slot blocks) and of the positions.
    pub fn bytes(&self) -> (usize, usize) {
        match self {
            Leaves::Blocks(b) => (size_of_val(&b[..]), 0),
            Leaves::Indexed(x) => (x.slots.bytes(), size_of_val(&x.positions[..])),
        }
    }

    pub fn is_mapped(&self) -> bool {
        match self {
            Leaves::Blocks(b) => b.is_mapped(),
            Leaves::Indexed(x) => x.slots.is_mapped(),
        }
    }

    /// The indexed form of `blocks`, whose triangle `prim` has the corners `corners(prim)`
    /// (the source the blocks were built from, of `source` triangles: every id is below it). Checks that every block it makes is the one
    /// given, bit for bit: an error names the first that is not (corners that are not the
    /// blocks' source).
    pub fn indexed_from(
        blocks: &Leaves,
        source: u32,
        corners: impl Fn(u32) -> Option<[Vec3; 3]>,
    ) -> Result<Leaves, String> {
        let mut positions: Vec<[f32; 3]> = Vec::new();
        let mut seen: HashMap<[u32; 3], u32> = HashMap::new();
        let mut places: Vec<[[u32; LANES]; 3]> = Vec::with_capacity(blocks.len());
        let mut prims: Vec<[u32; LANES]> = Vec::with_capacity(blocks.len());
        for bi in 0..blocks.len() {
            let prim = blocks.prims(bi);
            let mut v = [[0u32; LANES]; 3];
            for (l, &p) in prim.iter().enumerate().take_while(|(_, &p)| p != u32::MAX) {
                if p >= source {
                    return Err(format!("block {bi} lane {l}: triangle {p} of a mesh of {source}"));
                }
                let c =
                    corners(p).ok_or_else(|| format!("block {bi} lane {l}: no corners for triangle {p}"))?;
                for (j, c) in c.iter().enumerate() {
                    let c = c.to_array();
                    v[j][l] = *seen.entry(c.map(f32::to_bits)).or_insert_with(|| {
                        positions.push(c);
                        (positions.len() - 1) as u32
                    });
                }
            }
            places.push(v);
            prims.push(prim);
        }
        fn slots<I: Place, P: Place>(
            places: &[[[u32; LANES]; 3]],
            prims: &[[u32; LANES]],
        ) -> Vec<SlotBlock<I, P>> {
            let fit = |i: u32| I::from_usize(i as usize).expect("a place that fits");
            let id = |p: u32| {
                if p == u32::MAX {
                    P::UNUSED
                } else {
                    P::from_usize(p as usize).expect("an id that fits")
                }
            };
            places
                .iter()
                .zip(prims)
                .map(|(v, prim)| SlotBlock { v: v.map(|row| row.map(fit)), prim: prim.map(id) })
                .collect()
        }
        let slots = match Slots::form_for(positions.len(), source as usize) {
            SlotForm::Narrow => Slots::Narrow(slots(&places, &prims).into()),
            SlotForm::Mixed => Slots::Mixed(slots(&places, &prims).into()),
            SlotForm::Wide => Slots::Wide(slots(&places, &prims).into()),
        };
        let out = Leaves::Indexed(Indexed::new(slots, positions.into()));
        for bi in 0..blocks.len() {
            if !same_bits(&out.block(bi), &blocks.block(bi)) {
                return Err(format!("block {bi}: its triangles' corners do not make its corner and edges"));
            }
        }
        Ok(out)
    }

    /// Checks an indexed form for traversal: every used lane's places name positions, unused
    /// lanes' places are zero, and every position is named (one form for each tree). Blocks
    /// need no check here ([`super::mesh::MeshBvh::check_against`] checks their contents).
    pub fn validate(&self) -> Result<(), String> {
        let Leaves::Indexed(x) = self else {
            return Ok(());
        };
        let places = x.slots.form().widths().0;
        if (places == 2) != (x.positions.len() <= 1 << 16) {
            return Err(format!("{places}-byte places for {} positions", x.positions.len()));
        }
        fn check<I: Place, P: Place>(s: &[SlotBlock<I, P>], n: usize) -> Result<(), String> {
            let mut named = vec![false; n];
            for (bi, b) in s.iter().enumerate() {
                for l in 0..LANES {
                    for j in 0..3 {
                        let i = b.v[j][l].at();
                        if b.prim[l] == P::UNUSED {
                            if i != 0 {
                                return Err(format!("block {bi} lane {l} is unused but names position {i}"));
                            }
                        } else if i >= n {
                            return Err(format!("block {bi} lane {l} names position {i} of {n}"));
                        } else {
                            named[i] = true;
                        }
                    }
                }
            }
            match named.iter().position(|&m| !m) {
                Some(i) => Err(format!("position {i} is named by no triangle")),
                None => Ok(()),
            }
        }
        each_form!(&x.slots, s => check(s, x.positions.len()))
    }
}

/// Whether two blocks hold the same bits (`==` on `f32` would take `-0.0` for `0.0`).
pub fn same_bits(a: &TriBlock, b: &TriBlock) -> bool {
    let bits = |t: &TriBlock| {
        let f = [&t.a, &t.e1, &t.e2].map(|x| x.map(|r| r.map(f32::to_bits)));
        (f, t.prim)
    };
    bits(a) == bits(b)
}
