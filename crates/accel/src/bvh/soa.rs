//! Packets of up to sixteen rays and their hits as structures of arrays: what the packet
//! traversals read and write, so that a caller holding rays as rows of floats (`coray trace`)
//! fills the lanes directly, without building [`Ray`]s or `Option<Hit>`s per ray.

use coray_geom::Ray;

/// The most rays in one packet.
pub const MAX_PACKET: usize = 16;

/// The lanes a packet of `len` rays is traced in: eight (AVX2's width, and AVX-512's packets
/// of eight or fewer) or sixteen.
#[inline(always)]
fn lanes_for(len: usize) -> usize {
    if len > 8 {
        MAX_PACKET
    } else {
        8
    }
}

/// Where the query layout's columns (origin, `tmin`, direction, `tmax`) lie in a row of a ray
/// file (the same layout) and in a [`Ray`] (origin, direction, `tmin`, `tmax`).
#[cfg(target_arch = "x86_64")]
const ROW_COLUMNS: [usize; 8] = [0, 1, 2, 3, 4, 5, 6, 7];
#[cfg(target_arch = "x86_64")]
const RAY_COLUMNS: [usize; 8] = [0, 1, 2, 6, 3, 4, 5, 7];

// `PacketRays::from_rays` reads sixteen `Ray`s as 128 floats: they must be eight `f32`s each,
// in the order `RAY_COLUMNS` names.
const _: () = {
    use std::mem::{align_of, offset_of, size_of};
    assert!(size_of::<Ray>() == 32 && align_of::<Ray>() == 4);
    assert!(offset_of!(Ray, origin) == 0 && offset_of!(Ray, dir) == 12);
    assert!(offset_of!(Ray, tmin) == 24 && offset_of!(Ray, tmax) == 28);
    assert!(size_of::<coray_geom::Vec3>() == 12);
};

/// Up to [`MAX_PACKET`] rays, lane by lane. Lanes past `len`, and rays the single-ray path
/// rejects (a non-finite origin or direction, a NaN bound), are idle: they are not in
/// `active`, carry a copy of an active ray (so no NaN enters the arithmetic) and an empty
/// interval, and come back as misses. A packet of eight rays or fewer is traced in eight
/// lanes: its lanes 8 to 15 are never read, and [`PacketRays::from_rays`] leaves them idle
/// with the empty packet's values.
#[derive(Clone, Copy, Debug)]
pub struct PacketRays {
    pub o: [[f32; MAX_PACKET]; 3],
    pub d: [[f32; MAX_PACKET]; 3],
    pub tmin: [f32; MAX_PACKET],
    pub tmax: [f32; MAX_PACKET],
    /// Rays in the packet (lanes `0..len`).
    pub len: usize,
    /// Bit `k` set: lane `k` takes part.
    pub active: u32,
}

impl PacketRays {
    /// A packet of no rays, to be filled by [`PacketRays::load_rows`].
    pub fn empty() -> PacketRays {
        PacketRays {
            o: [[0.0; MAX_PACKET]; 3],
            d: [[1.0; MAX_PACKET]; 3],
            tmin: [0.0; MAX_PACKET],
            tmax: [f32::NEG_INFINITY; MAX_PACKET],
            len: 0,
            active: 0,
        }
    }

    /// The rays of `rays` (at most [`MAX_PACKET`]).
    pub fn from_rays(rays: &[Ray]) -> PacketRays {
        assert!(rays.len() <= MAX_PACKET, "{} rays in one packet", rays.len());
        let mut p = PacketRays::empty();
        #[cfg(target_arch = "x86_64")]
        if rays.len() == MAX_PACKET && super::wide::avx2_level() {
            // SAFETY: AVX2 runs here (checked above); `Ray` is `repr(C)`, eight `f32`s (origin,
            // direction, tmin, tmax), so the sixteen rays are 128 readable floats.
            unsafe { p.load16_avx2(rays.as_ptr() as *const f32, RAY_COLUMNS) };
            return p;
        }
        p.load_rays_scalar(rays);
        p
    }

    /// [`PacketRays::from_rays`] lane by lane, into a packet fresh from [`PacketRays::empty`].
    fn load_rays_scalar(&mut self, rays: &[Ray]) {
        let p = self;
        if rays.is_empty() {
            return;
        }
        // The lanes a packet of this many rays is traced in (eight, or sixteen past eight);
        // lanes beyond those keep the empty packet's idle values.
        for k in 0..lanes_for(rays.len()) {
            let r = &rays[k.min(rays.len() - 1)];
            [p.o[0][k], p.o[1][k], p.o[2][k]] = [r.origin.x, r.origin.y, r.origin.z];
            [p.d[0][k], p.d[1][k], p.d[2][k]] = [r.dir.x, r.dir.y, r.dir.z];
            p.tmin[k] = r.tmin;
            p.tmax[k] = if k < rays.len() { r.tmax } else { f32::NEG_INFINITY };
        }
        p.len = rays.len();
        p.finish();
    }

    /// Rays from rows of eight floats in the query layout (origin, `tmin`, direction, `tmax`;
    /// see `docs/formats.md`), at most [`MAX_PACKET`] rows.
    pub fn from_rows(rows: &[f32]) -> PacketRays {
        let mut p = PacketRays::empty();
        p.load_rows(rows);
        p
    }

    /// [`PacketRays::from_rows`] in place: every lane is overwritten (idle lanes past the rows
    /// copy the last row, with an empty interval), so one packet serves a whole loop.
    #[inline]
    pub fn load_rows(&mut self, rows: &[f32]) {
        let n = rows.len() / 8;
        assert!(n <= MAX_PACKET, "{n} rays in one packet");
        if n == 0 {
            *self = PacketRays::empty();
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if n == MAX_PACKET && super::packet16::available() {
            // SAFETY: AVX-512F runs here (checked above), and `rows` holds 16 rows of 8.
            unsafe { self.load16_avx512(rows.as_ptr()) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if n == MAX_PACKET && super::wide::avx2_level() {
            // SAFETY: AVX2 runs here (checked above), and `rows` holds 16 rows of 8.
            unsafe { self.load16_avx2(rows.as_ptr(), ROW_COLUMNS) };
            return;
        }
        self.load_rows_scalar(rows);
    }

    /// [`PacketRays::load_rows`] lane by lane (`rows` holds 1 to 16 rows).
    fn load_rows_scalar(&mut self, rows: &[f32]) {
        let n = rows.len() / 8;
        for k in 0..MAX_PACKET {
            let r: &[f32; 8] = rows[8 * k.min(n - 1)..][..8].try_into().expect("8 floats");
            for a in 0..3 {
                self.o[a][k] = r[a];
                self.d[a][k] = r[4 + a];
            }
            self.tmin[k] = r[3];
            self.tmax[k] = if k < n { r[7] } else { f32::NEG_INFINITY };
        }
        self.len = n;
        self.finish();
    }

    /// Sixteen rows of eight floats at `rows`, transposed into the lanes with AVX-512: the
    /// vector holding rows `j` and `j + 8` goes through the 8-by-8 transpose of each of its
    /// halves at once (unpack, shuffle, then one two-source permute per pair of columns), and
    /// the lanes' checks are vector compares. The same lanes as the scalar path, bit for bit.
    ///
    /// # Safety
    ///
    /// AVX-512F must run, and `rows` must point to 128 readable floats.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn load16_avx512(&mut self, rows: *const f32) {
        use std::arch::x86_64::*;
        let y: [__m512; 8] = std::array::from_fn(|j| {
            let lo = _mm512_castps256_ps512(_mm256_loadu_ps(rows.add(8 * j)));
            _mm512_castpd_ps(_mm512_insertf64x4::<1>(
                _mm512_castps_pd(lo),
                _mm256_castps_pd(_mm256_loadu_ps(rows.add(8 * (j + 8)))),
            ))
        });
        // Per 128-bit block: t pairs rows (0,1), (2,3), ...; s gathers one column of four rows.
        let t: [__m512; 8] = std::array::from_fn(|i| {
            let (a, b) = (y[2 * (i / 2)], y[2 * (i / 2) + 1]);
            if i % 2 == 0 {
                _mm512_unpacklo_ps(a, b)
            } else {
                _mm512_unpackhi_ps(a, b)
            }
        });
        // s[4 * h + c]: column c (or c + 4 in the upper block of each half) of rows 4h..4h+3.
        let s: [__m512; 8] = std::array::from_fn(|i| {
            let (h, c) = (i / 4, i % 4);
            let (a, b) = (t[4 * h + (c / 2)], t[4 * h + 2 + (c / 2)]);
            if c % 2 == 0 {
                _mm512_shuffle_ps::<0x44>(a, b)
            } else {
                _mm512_shuffle_ps::<0xEE>(a, b)
            }
        });
        let lo = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27);
        let hi = _mm512_setr_epi32(4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31);
        let col: [__m512; 8] = std::array::from_fn(|c| {
            _mm512_permutex2var_ps(s[c % 4], if c < 4 { lo } else { hi }, s[4 + c % 4])
        });
        let st = |dst: &mut [f32; MAX_PACKET], v: __m512| _mm512_storeu_ps(dst.as_mut_ptr(), v);
        for a in 0..3 {
            st(&mut self.o[a], col[a]);
            st(&mut self.d[a], col[4 + a]);
        }
        st(&mut self.tmin, col[3]);
        st(&mut self.tmax, col[7]);
        let inf = _mm512_set1_ps(f32::INFINITY);
        let abs = |v: __m512| {
            _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(v), _mm512_set1_epi32(i32::MAX)))
        };
        let mut ok = _mm512_cmp_ps_mask::<_CMP_ORD_Q>(col[3], col[7]);
        for &c in &[0, 1, 2, 4, 5, 6] {
            ok &= _mm512_cmp_ps_mask::<_CMP_LT_OQ>(abs(col[c]), inf);
        }
        self.len = MAX_PACKET;
        self.active = ok as u32;
        if ok != u16::MAX {
            self.fill_idle();
        }
    }

    /// [`PacketRays::load16_avx512`] with AVX2, for rows whose query-layout column `c` (origin,
    /// `tmin`, direction, `tmax`) is at `columns[c]` (rows of a ray file, or [`Ray`]s): each
    /// eight rows go through the 8-by-8
    /// transpose of two 128-bit halves at a time (unpack, shuffle, then one cross-half permute
    /// per column), and the lanes' checks are vector compares. The same lanes as the scalar
    /// path, bit for bit (the fast path of `coray trace` on processors without AVX-512, where
    /// the rows' scalar transpose took a twentieth of the time of three dragons' 1-spp camera
    /// rays).
    ///
    /// # Safety
    ///
    /// AVX2 must run, and `rows` must point to 128 readable floats.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn load16_avx2(&mut self, rows: *const f32, columns: [usize; 8]) {
        use std::arch::x86_64::*;
        let inf = _mm256_set1_ps(f32::INFINITY);
        let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
        let mut ok = 0u32;
        for half in 0..2 {
            let r: [__m256; 8] = std::array::from_fn(|j| _mm256_loadu_ps(rows.add(8 * (8 * half + j))));
            // t: rows (0,1), (2,3), ... interleaved per 128-bit half.
            let t: [__m256; 8] = std::array::from_fn(|i| {
                let (a, b) = (r[2 * (i / 2)], r[2 * (i / 2) + 1]);
                if i % 2 == 0 {
                    _mm256_unpacklo_ps(a, b)
                } else {
                    _mm256_unpackhi_ps(a, b)
                }
            });
            // s[4 * h + c]: columns c (low half) and c + 4 (high half) of rows 4h..4h+3.
            let s: [__m256; 8] = std::array::from_fn(|i| {
                let (h, c) = (i / 4, i % 4);
                let (a, b) = (t[4 * h + (c / 2)], t[4 * h + 2 + (c / 2)]);
                if c % 2 == 0 {
                    _mm256_shuffle_ps::<0x44>(a, b)
                } else {
                    _mm256_shuffle_ps::<0xEE>(a, b)
                }
            });
            let col: [__m256; 8] = std::array::from_fn(|c| {
                if c < 4 {
                    _mm256_permute2f128_ps::<0x20>(s[c], s[4 + c])
                } else {
                    _mm256_permute2f128_ps::<0x31>(s[c - 4], s[c])
                }
            });
            // The query layout's columns: origin, tmin, direction, tmax.
            let col: [__m256; 8] = std::array::from_fn(|c| col[columns[c]]);
            let k = 8 * half;
            for a in 0..3 {
                _mm256_storeu_ps(self.o[a][k..].as_mut_ptr(), col[a]);
                _mm256_storeu_ps(self.d[a][k..].as_mut_ptr(), col[4 + a]);
            }
            _mm256_storeu_ps(self.tmin[k..].as_mut_ptr(), col[3]);
            _mm256_storeu_ps(self.tmax[k..].as_mut_ptr(), col[7]);
            let mut good = _mm256_cmp_ps::<_CMP_ORD_Q>(col[3], col[7]);
            for &c in &[0, 1, 2, 4, 5, 6] {
                good = _mm256_and_ps(good, _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(col[c], abs_mask), inf));
            }
            ok |= (_mm256_movemask_ps(good) as u32) << k;
        }
        self.len = MAX_PACKET;
        self.active = ok;
        if ok != 0xffff {
            self.fill_idle();
        }
    }

    /// Marks the lanes that take part and, if some ray is rejected, gives the idle lanes a copy
    /// of an active one.
    #[inline]
    fn finish(&mut self) {
        let mut ok = 0u32;
        for k in 0..lanes_for(self.len) {
            let f = |x: f32| (x.abs() < f32::INFINITY) as u32;
            let lane = f(self.o[0][k])
                & f(self.o[1][k])
                & f(self.o[2][k])
                & f(self.d[0][k])
                & f(self.d[1][k])
                & f(self.d[2][k])
                & !self.tmin[k].is_nan() as u32
                & !self.tmax[k].is_nan() as u32;
            ok |= lane << k;
        }
        let real = (1u32 << self.len) - 1;
        self.active = ok & real;
        if self.active == real {
            // Lanes past `len` copy the last ray, which is active.
            return;
        }
        self.fill_idle();
    }

    /// Gives the idle lanes (not in `active`) a copy of an active ray and an empty interval.
    #[inline]
    fn fill_idle(&mut self) {
        let first = self.active.trailing_zeros() as usize;
        for k in 0..MAX_PACKET {
            if self.active >> k & 1 == 0 {
                for a in 0..3 {
                    (self.o[a][k], self.d[a][k]) =
                        if self.active == 0 { (0.0, 1.0) } else { (self.o[a][first], self.d[a][first]) };
                }
                self.tmin[k] = if self.active == 0 { 0.0 } else { self.tmin[first] };
                self.tmax[k] = f32::NEG_INFINITY;
            }
        }
    }
}

impl PacketRays {
    /// Whether every active ray's origin and direction lie within `within` of the first active
    /// ray's on every axis, relative to that ray's largest direction component: the packets
    /// whose rays walk the same nodes (a pixel's samples; its samples' shadow rays towards one
    /// light). True for a packet of no active rays.
    pub fn is_narrow(&self, within: f32) -> bool {
        if self.active == 0 {
            return true;
        }
        let first = self.active.trailing_zeros() as usize;
        let size = (0..3).map(|a| self.d[a][first].abs()).fold(0.0, f32::max);
        let limit = within * size;
        // Every lane at once, without early exits, so that the loop vectorises (a packet's
        // check came to a thirtieth of a render's time lane by lane).
        let mut far = 0u32;
        for a in 0..3 {
            let (o0, d0) = (self.o[a][first], self.d[a][first]);
            for k in 0..MAX_PACKET {
                let near = ((self.o[a][k] - o0).abs() <= limit) & ((self.d[a][k] - d0).abs() <= limit);
                far |= (!near as u32) << k;
            }
        }
        far & self.active == 0
    }

    /// [`PacketRays::is_narrow`] with AVX2: the same comparisons, eight lanes at a time.
    ///
    /// # Safety
    ///
    /// AVX2 must run.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub unsafe fn is_narrow_avx2(&self, within: f32) -> bool {
        use std::arch::x86_64::*;
        if self.active == 0 {
            return true;
        }
        let first = self.active.trailing_zeros() as usize;
        let size = (0..3).map(|a| self.d[a][first].abs()).fold(0.0, f32::max);
        let limit = _mm256_set1_ps(within * size);
        let abs = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
        let mut near = 0xffff_u32;
        for a in 0..3 {
            let (o0, d0) = (_mm256_set1_ps(self.o[a][first]), _mm256_set1_ps(self.d[a][first]));
            for h in 0..2 {
                let off = |x: &[f32; MAX_PACKET], x0| {
                    let gap = _mm256_and_ps(_mm256_sub_ps(_mm256_loadu_ps(x[8 * h..].as_ptr()), x0), abs);
                    _mm256_cmp_ps::<_CMP_LE_OQ>(gap, limit)
                };
                let lanes = _mm256_and_ps(off(&self.o[a], o0), off(&self.d[a], d0));
                near &= !((!_mm256_movemask_ps(lanes) as u32 & 0xff) << (8 * h));
            }
        }
        !near & self.active == 0
    }

    /// Whether the active rays start apart (the first and last rays' origins differ), their
    /// directions lie within `within` of each other (as [`PacketRays::is_narrow`] measures) and
    /// their beam does not narrow towards its far ends (`o + d`): shadow rays towards a
    /// directional light, parallel from spread origins. The packet traversal's frustum alone
    /// would enter every node across such a beam all the way (an island's sun shadows: sixty
    /// times the time of tracing them one by one), so they go ray by ray. Shadow rays towards a point light meet at it, and camera rays
    /// share their origin: neither is refused.
    pub fn apart_and_parallel(&self, within: f32) -> bool {
        if self.active == 0 {
            return false;
        }
        let (first, last) = (self.active.trailing_zeros() as usize, self.active.ilog2() as usize);
        // Judged by the first and the last ray alone: cheap enough for every packet, and
        // neighbouring samples' rays are alike.
        let (f, l) = (first, last);
        let (mut os, mut ds, mut es, mut size) = (0f32, 0f32, 0f32, 0f32);
        for a in 0..3 {
            os = os.max((self.o[a][l] - self.o[a][f]).abs());
            ds = ds.max((self.d[a][l] - self.d[a][f]).abs());
            es = es.max((self.o[a][l] + self.d[a][l] - (self.o[a][f] + self.d[a][f])).abs());
            size = size.max(self.d[a][f].abs());
        }
        os > 0.0 && ds <= within * size && es > 0.5 * os
    }

    /// Lanes 8 to 15 moved down to 0 to 7, as a packet of up to eight rays (lanes 8 to 15 keep
    /// their rays, never read by a walk of eight lanes): the second half of a packet of sixteen
    /// traced as two of eight, whose first, to a walk of eight lanes, is the packet itself.
    #[inline]
    pub fn upper(&self) -> PacketRays {
        let mut hi = *self;
        for a in 0..3 {
            hi.o[a].copy_within(8.., 0);
            hi.d[a].copy_within(8.., 0);
        }
        hi.tmin.copy_within(8.., 0);
        hi.tmax.copy_within(8.., 0);
        hi.len = self.len.saturating_sub(8);
        hi.active = self.active >> 8;
        hi
    }
}

/// The closest hits of a packet, lane by lane: `inst[k] == u32::MAX` where ray `k` hit nothing
/// (its other values are then meaningless). For occlusion queries only `inst` is set.
#[derive(Clone, Copy, Debug)]
pub struct PacketHits {
    pub t: [f32; MAX_PACKET],
    pub u: [f32; MAX_PACKET],
    pub v: [f32; MAX_PACKET],
    /// The instance hit.
    pub inst: [u32; MAX_PACKET],
    /// The source triangle id within its mesh.
    pub prim: [u32; MAX_PACKET],
    /// Where the hit's triangle lies, as [`crate::hit::Hit::stored`] names it (packets walk mesh
    /// BVHs: places in their blocks).
    pub stored: [u32; MAX_PACKET],
}

impl PacketHits {
    /// Every lane a miss.
    pub const MISS: PacketHits = PacketHits {
        t: [f32::INFINITY; MAX_PACKET],
        u: [0.0; MAX_PACKET],
        v: [0.0; MAX_PACKET],
        inst: [u32::MAX; MAX_PACKET],
        prim: [u32::MAX; MAX_PACKET],
        stored: [u32::MAX; MAX_PACKET],
    };

    /// Lanes 8 to 15 from lanes 0 to 7 of `upper` (the hits of [`PacketRays::upper`]'s packet).
    pub fn set_upper(&mut self, upper: &PacketHits) {
        self.t[8..].copy_from_slice(&upper.t[..8]);
        self.u[8..].copy_from_slice(&upper.u[..8]);
        self.v[8..].copy_from_slice(&upper.v[..8]);
        self.inst[8..].copy_from_slice(&upper.inst[..8]);
        self.prim[8..].copy_from_slice(&upper.prim[..8]);
        self.stored[8..].copy_from_slice(&upper.stored[..8]);
    }

    /// Whether lane `k` hit something.
    #[inline(always)]
    pub fn is_hit(&self, k: usize) -> bool {
        self.inst[k] != u32::MAX
    }
}

impl PacketHits {
    /// The closest-hit answers of the first `tuv.len()` lanes (at most 16) in the query
    /// layout: per ray `(t, u, v)` and `(instance, triangle)`, a miss as `t = inf`, `u = v = 0`
    /// and ids `u32::MAX`. Sixteen lanes are interleaved with AVX-512 where it runs.
    #[inline]
    pub fn write_closest(&self, tuv: &mut [[f32; 3]], ids: &mut [[u32; 2]]) {
        let n = tuv.len();
        assert!(n <= MAX_PACKET && ids.len() == n, "{n} and {} answers", ids.len());
        #[cfg(target_arch = "x86_64")]
        if n == MAX_PACKET && super::packet16::available() {
            // SAFETY: AVX-512F runs here (checked above); both outputs hold 16 entries.
            unsafe { self.write16_avx512(tuv.as_mut_ptr() as *mut f32, ids.as_mut_ptr() as *mut u32) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if n == MAX_PACKET && super::wide::avx2_level() {
            // SAFETY: AVX2 runs here (checked above); both outputs hold 16 entries.
            unsafe { self.write16_avx2(tuv.as_mut_ptr() as *mut f32, ids.as_mut_ptr() as *mut u32) };
            return;
        }
        self.write_closest_scalar(tuv, ids);
    }

    /// [`PacketHits::write_closest`] lane by lane.
    fn write_closest_scalar(&self, tuv: &mut [[f32; 3]], ids: &mut [[u32; 2]]) {
        let n = tuv.len();
        for j in 0..n {
            (tuv[j], ids[j]) = if self.is_hit(j) {
                ([self.t[j], self.u[j], self.v[j]], [self.inst[j], self.prim[j]])
            } else {
                ([f32::INFINITY, 0.0, 0.0], [u32::MAX; 2])
            };
        }
    }

    /// [`PacketHits::write_closest`] of sixteen lanes: misses masked, then `t, u, v` and the
    /// two ids interleaved by two-source permutes into 48 and 32 consecutive values.
    ///
    /// # Safety
    ///
    /// AVX-512F must run; `tuv` must point to 48 writable floats and `ids` to 32 values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn write16_avx512(&self, tuv: *mut f32, ids: *mut u32) {
        use std::arch::x86_64::*;
        let inst = _mm512_loadu_si512(self.inst.as_ptr() as *const __m512i);
        let hit = _mm512_cmpneq_epi32_mask(inst, _mm512_set1_epi32(-1));
        let t = _mm512_mask_blend_ps(hit, _mm512_set1_ps(f32::INFINITY), _mm512_loadu_ps(self.t.as_ptr()));
        let u = _mm512_maskz_mov_ps(hit, _mm512_loadu_ps(self.u.as_ptr()));
        let v = _mm512_maskz_mov_ps(hit, _mm512_loadu_ps(self.v.as_ptr()));
        let prim = _mm512_loadu_si512(self.prim.as_ptr() as *const __m512i);
        let prim = _mm512_mask_blend_epi32(hit, _mm512_set1_epi32(-1), prim);
        for j in 0..3 {
            // Output value p = 16 j + i is component p % 3 of ray p / 3.
            let (mut tu, mut vi, mut is_v) = ([0i32; 16], [0i32; 16], 0u16);
            for i in 0..16 {
                let p = 16 * j + i;
                let (ray, c) = ((p / 3) as i32, p % 3);
                tu[i] = if c == 1 { 16 + ray } else { ray };
                vi[i] = ray;
                is_v |= ((c == 2) as u16) << i;
            }
            let idx = _mm512_loadu_si512(tu.as_ptr() as *const __m512i);
            let w = _mm512_permutex2var_ps(t, idx, u);
            let w = _mm512_mask_permutexvar_ps(w, is_v, _mm512_loadu_si512(vi.as_ptr() as *const __m512i), v);
            _mm512_storeu_ps(tuv.add(16 * j), w);
        }
        let lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
        let hi = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
        _mm512_storeu_si512(ids as *mut __m512i, _mm512_permutex2var_epi32(inst, lo, prim));
        _mm512_storeu_si512(ids.add(16) as *mut __m512i, _mm512_permutex2var_epi32(inst, hi, prim));
    }
}

impl PacketHits {
    /// [`PacketHits::write_closest`] of sixteen lanes with AVX2, eight at a time: misses
    /// masked, then `t, u, v` interleaved into 24 values (output value `p` is component `p % 3`
    /// of ray `p / 3`: one permute of each array and two blends per eight values) and the ids
    /// into 16.
    ///
    /// # Safety
    ///
    /// AVX2 must run; `tuv` must point to 48 writable floats and `ids` to 32 values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn write16_avx2(&self, tuv: *mut f32, ids: *mut u32) {
        use std::arch::x86_64::*;
        for h in 0..2 {
            let k = 8 * h;
            let inst = _mm256_loadu_si256(self.inst[k..].as_ptr() as *const __m256i);
            let miss = _mm256_cmpeq_epi32(inst, _mm256_set1_epi32(-1));
            let missf = _mm256_castsi256_ps(miss);
            let t =
                _mm256_blendv_ps(_mm256_loadu_ps(self.t[k..].as_ptr()), _mm256_set1_ps(f32::INFINITY), missf);
            let u = _mm256_andnot_ps(missf, _mm256_loadu_ps(self.u[k..].as_ptr()));
            let v = _mm256_andnot_ps(missf, _mm256_loadu_ps(self.v[k..].as_ptr()));
            let prim = _mm256_or_si256(_mm256_loadu_si256(self.prim[k..].as_ptr() as *const __m256i), miss);
            // Output block j (values 8 j to 8 j + 7): the rays' indices, and the blends that
            // take `u` (component 1) and then `v` (component 2).
            macro_rules! block {
                ($j:expr, $idx:expr, $u:expr, $v:expr) => {{
                    let idx = _mm256_setr_epi32(
                        $idx[0], $idx[1], $idx[2], $idx[3], $idx[4], $idx[5], $idx[6], $idx[7],
                    );
                    let w = _mm256_permutevar8x32_ps(t, idx);
                    let w = _mm256_blend_ps::<$u>(w, _mm256_permutevar8x32_ps(u, idx));
                    let w = _mm256_blend_ps::<$v>(w, _mm256_permutevar8x32_ps(v, idx));
                    _mm256_storeu_ps(tuv.add(24 * h + 8 * $j), w);
                }};
            }
            block!(0, [0, 0, 0, 1, 1, 1, 2, 2], 0b1001_0010, 0b0010_0100);
            block!(1, [2, 3, 3, 3, 4, 4, 4, 5], 0b0010_0100, 0b0100_1001);
            block!(2, [5, 5, 6, 6, 6, 7, 7, 7], 0b0100_1001, 0b1001_0010);
            // (inst, prim) pairs: unpacking interleaves within each 128-bit half.
            let (lo, hi) = (_mm256_unpacklo_epi32(inst, prim), _mm256_unpackhi_epi32(inst, prim));
            _mm256_storeu_si256(ids.add(16 * h) as *mut __m256i, _mm256_permute2x128_si256::<0x20>(lo, hi));
            _mm256_storeu_si256(
                ids.add(16 * h + 8) as *mut __m256i,
                _mm256_permute2x128_si256::<0x31>(lo, hi),
            );
        }
    }

    /// How many of the first `len` lanes hit something (a sum over every lane without
    /// branches, which vectorises: counted per packet for the statistics).
    #[inline(always)]
    pub fn hits(&self, len: usize) -> u32 {
        let mut n = 0u32;
        for k in 0..MAX_PACKET {
            n += ((self.inst[k] != u32::MAX) & (k < len)) as u32;
        }
        n
    }
}

impl Default for PacketHits {
    fn default() -> PacketHits {
        PacketHits::MISS
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn sun_shadow_packets_go_ray_by_ray_and_point_light_and_camera_packets_do_not() {
        use coray_geom::{Ray, Vec3};
        let origins: Vec<Vec3> =
            (0..16).map(|k| Vec3::new(k as f32 * 0.7, 0.1 * k as f32, -0.3 * k as f32)).collect();
        // Towards a sun: one direction, as far as the scene reaches (the length varies a little).
        let sun = Vec3::new(0.4, 1.0, 0.3).normalized();
        let sun_rays: Vec<Ray> =
            origins.iter().map(|&o| Ray::with_interval(o, sun * (12000.0 + o.x), 0.0, 1.0)).collect();
        assert!(PacketRays::from_rays(&sun_rays).apart_and_parallel(2e-3));
        // Towards a point light: the far ends meet.
        let light = Vec3::new(300.0, 400.0, 200.0);
        let point_rays: Vec<Ray> =
            origins.iter().map(|&o| Ray::with_interval(o, light - o, 0.0, 1.0)).collect();
        assert!(!PacketRays::from_rays(&point_rays).apart_and_parallel(2e-3));
        // Camera rays: one origin.
        let cam: Vec<Ray> =
            (0..16).map(|k| Ray::new(Vec3::ZERO, Vec3::new(1e-4 * k as f32, 0.0, -1.0))).collect();
        assert!(!PacketRays::from_rays(&cam).apart_and_parallel(2e-3));
    }
    use super::*;

    fn eq(a: &PacketRays, b: &PacketRays) -> bool {
        let bits = |p: &PacketRays| {
            let mut v: Vec<u32> = p.o.iter().chain(&p.d).flatten().map(|x| x.to_bits()).collect();
            v.extend(p.tmin.iter().chain(&p.tmax).map(|x| x.to_bits()));
            v.extend([p.len as u32, p.active]);
            v
        };
        bits(a) == bits(b)
    }

    /// Sixteen lanes of answers written with AVX-512 where it runs: the same as lane by lane.
    #[test]
    fn sixteen_answers_write_as_lane_by_lane() {
        let mut h = PacketHits::MISS;
        for k in 0..16 {
            if k % 3 != 1 {
                (h.t[k], h.u[k], h.v[k]) = (k as f32 + 0.5, k as f32 * 0.01, 1.0 - k as f32 * 0.02);
                (h.inst[k], h.prim[k]) = (k as u32 % 4, 1000 + k as u32);
            } else {
                // A miss whose other lanes hold leftovers: written as a miss all the same.
                (h.t[k], h.u[k], h.prim[k]) = (3.0, 0.25, 7);
            }
        }
        let (mut tuv, mut ids) = ([[9f32; 3]; 16], [[9u32; 2]; 16]);
        h.write_closest(&mut tuv, &mut ids);
        for k in 0..16 {
            let want = if k % 3 != 1 {
                ([k as f32 + 0.5, k as f32 * 0.01, 1.0 - k as f32 * 0.02], [k as u32 % 4, 1000 + k as u32])
            } else {
                ([f32::INFINITY, 0.0, 0.0], [u32::MAX; 2])
            };
            assert_eq!((tuv[k], ids[k]), want, "lane {k}");
        }
        // Fewer lanes: the others are left alone.
        let (mut tuv, mut ids) = ([[9f32; 3]; 16], [[9u32; 2]; 16]);
        h.write_closest(&mut tuv[..5], &mut ids[..5]);
        assert_eq!((tuv[4], ids[4]), ([f32::INFINITY, 0.0, 0.0], [u32::MAX; 2]));
        assert_eq!((tuv[5], ids[5]), ([9.0; 3], [9; 2]));
    }

    /// The AVX2 writer of sixteen answers and the AVX2 narrowness test give the lane-by-lane
    /// results bit for bit (misses holding leftovers, negative zeros, NaN payloads; packets of
    /// rays alike and apart, idle lanes anywhere).
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_answers_and_narrowness_are_the_lane_by_lane_ones() {
        if !crate::bvh::wide::avx2_level() {
            return;
        }
        let mut rng = coray_testkit::Rng::xorshift(0x2545_f491);
        let mut next = || rng.next_u32();
        for round in 0..3000 {
            let mut h = PacketHits::MISS;
            for k in 0..16 {
                h.t[k] = f32::from_bits(next());
                (h.u[k], h.v[k]) =
                    (f32::from_bits(next()), if k % 5 == 0 { -0.0 } else { f32::from_bits(next()) });
                h.prim[k] = next();
                h.inst[k] = if next() % 3 == 0 { u32::MAX } else { next() % 7 };
            }
            let (mut fast, mut slow) =
                (([[0f32; 3]; 16], [[0u32; 2]; 16]), ([[1f32; 3]; 16], [[1u32; 2]; 16]));
            // SAFETY: AVX2 runs (checked above); both arrays hold sixteen answers.
            unsafe { h.write16_avx2(fast.0.as_mut_ptr() as *mut f32, fast.1.as_mut_ptr() as *mut u32) };
            h.write_closest_scalar(&mut slow.0, &mut slow.1);
            let bits = |a: &[[f32; 3]; 16]| a.map(|r| r.map(f32::to_bits));
            assert_eq!((bits(&fast.0), fast.1), (bits(&slow.0), slow.1), "round {round}");

            // Rays spread by a random power of ten around a first one, some lanes idle.
            let spread = 10f32.powi(-((next() % 6) as i32));
            let mut p = PacketRays::empty();
            for k in 0..16 {
                for a in 0..3 {
                    let jitter = |x: u32| (x % 2001) as f32 / 1000.0 - 1.0;
                    p.o[a][k] = 1.0 + (k > 0 && next() % 4 == 0) as u32 as f32 * spread * jitter(next());
                    p.d[a][k] = [0.3, -0.8, 0.5][a] + (k > 0) as u32 as f32 * spread * jitter(next());
                }
            }
            p.len = 16;
            p.active = if round % 7 == 0 { 0 } else { next() & 0xffff | 1 << (next() % 16) };
            for within in [2e-3, 1e-4, 0.5] {
                // SAFETY: AVX2 runs (checked above).
                let fast = unsafe { p.is_narrow_avx2(within) };
                assert_eq!(fast, p.is_narrow(within), "round {round}, within {within}: {p:?}");
            }
        }
        // Values on the edge: a gap exactly at the limit (near), one ulp beyond (far), NaN and
        // infinities (never near), a zero direction, in active lanes and in idle ones.
        let base = |p: &mut PacketRays| {
            for k in 0..16 {
                (p.o[0][k], p.o[1][k], p.o[2][k]) = (1.0, 2.0, -3.0);
                (p.d[0][k], p.d[1][k], p.d[2][k]) = (0.5, -1.0, 0.25);
            }
            (p.len, p.active) = (16, 0xffff);
        };
        // Within 0.5 of the largest component (1.0): the limit is 0.5, exactly.
        let edge: [(usize, usize, f32, bool); 9] = [
            (0, 3, 1.0, true),
            (0, 3, 1.0f32.next_up(), false),
            (1, 7, -1.5, true),
            (1, 7, (-1.5f32).next_down(), false),
            (2, 9, f32::NAN, false),
            (0, 12, f32::INFINITY, false),
            (1, 15, f32::NEG_INFINITY, false),
            (2, 4, 0.75, true),
            (0, 1, 0.0, true),
        ];
        for (a, k, x, near) in edge {
            for in_d in [true, false] {
                for idle in [false, true] {
                    let mut p = PacketRays::empty();
                    base(&mut p);
                    if in_d {
                        p.d[a][k] = x;
                    } else {
                        // The origins' first coordinates are 1.0, 2.0, -3.0: shift the same gap.
                        p.o[a][k] = [1.0, 2.0, -3.0][a] + (x - [0.5, -1.0, 0.25][a]);
                    }
                    if idle {
                        p.active &= !(1 << k);
                    }
                    let want = p.is_narrow(0.5);
                    // SAFETY: AVX2 runs (checked above).
                    let fast = unsafe { p.is_narrow_avx2(0.5) };
                    assert_eq!(fast, want, "axis {a} lane {k} value {x} (direction {in_d}, idle {idle})");
                    if in_d && !idle {
                        assert_eq!(want, near, "axis {a} lane {k} value {x}");
                    }
                    if idle {
                        assert!(want, "an idle lane never counts: axis {a} lane {k} value {x}");
                    }
                }
            }
        }
    }

    /// Sixteen rows (and sixteen `Ray`s) take the vector path where AVX-512 or AVX2 runs: the
    /// same lanes as lane by lane, with rejected rays (NaN, infinities) anywhere in the packet.
    #[test]
    fn sixteen_rows_load_as_lane_by_lane() {
        let mut seed = 0x9e37_79b9u32;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        let odd = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, f32::MIN_POSITIVE / 4.0];
        for round in 0..2000 {
            let mut rows: Vec<f32> = (0..128).map(|_| (next() % 20001) as f32 / 100.0 - 100.0).collect();
            for _ in 0..round % 4 {
                let i = next() as usize % 128;
                rows[i] = odd[next() as usize % odd.len()];
            }
            let mut fast = PacketRays::empty();
            fast.load_rows(&rows);
            let mut slow = PacketRays::empty();
            slow.load_rows_scalar(&rows);
            assert!(eq(&fast, &slow), "round {round}: {fast:?} against {slow:?}");
            // The same rows as `Ray`s: the same lanes, fast and lane by lane.
            let rays: Vec<Ray> = rows
                .chunks_exact(8)
                .map(|r| Ray {
                    origin: coray_geom::Vec3::new(r[0], r[1], r[2]),
                    dir: coray_geom::Vec3::new(r[4], r[5], r[6]),
                    tmin: r[3],
                    tmax: r[7],
                })
                .collect();
            let from_rays = PacketRays::from_rays(&rays);
            assert!(eq(&from_rays, &slow), "round {round}: {from_rays:?} against {slow:?}");
            let mut rays_slow = PacketRays::empty();
            rays_slow.load_rays_scalar(&rays);
            assert!(eq(&rays_slow, &slow), "round {round}: {rays_slow:?} against {slow:?}");
            // The narrow test, against its definition lane by lane.
            let narrow = |p: &PacketRays, within: f32| {
                if p.active == 0 {
                    return true;
                }
                let f = p.active.trailing_zeros() as usize;
                let limit = within * (0..3).map(|a| p.d[a][f].abs()).fold(0.0, f32::max);
                (0..16).filter(|k| p.active >> k & 1 != 0).all(|k| {
                    (0..3).all(|a| {
                        (p.o[a][k] - p.o[a][f]).abs() <= limit && (p.d[a][k] - p.d[a][f]).abs() <= limit
                    })
                })
            };
            for within in [0.0, 2e-3, 0.5, 3.0, 1e30] {
                assert_eq!(fast.is_narrow(within), narrow(&fast, within), "round {round} within {within}");
            }
            // The rows as they are, lane by lane, where the ray is accepted.
            for k in 0..16 {
                if fast.active >> k & 1 != 0 {
                    assert_eq!(fast.o[1][k].to_bits(), rows[8 * k + 1].to_bits());
                    assert_eq!(fast.tmax[k].to_bits(), rows[8 * k + 7].to_bits());
                }
            }
        }
    }
}
