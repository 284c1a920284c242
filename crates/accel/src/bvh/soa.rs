//! Packets of up to sixteen rays and their hits as structures of arrays: what the packet
//! traversals read and write, so that a caller holding rays as rows of floats (`coray trace`)
//! fills the lanes directly, without building [`Ray`]s or `Option<Hit>`s per ray.

use coray_geom::Ray;

/// The most rays in one packet.
pub const MAX_PACKET: usize = 16;

/// Up to [`MAX_PACKET`] rays, lane by lane. Lanes past `len`, and rays the single-ray path
/// rejects (a non-finite origin or direction, a NaN bound), are idle: they are not in
/// `active`, carry a copy of an active ray (so no NaN enters the arithmetic) and an empty
/// interval, and come back as misses.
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
        if rays.is_empty() {
            return p;
        }
        for k in 0..MAX_PACKET {
            let r = &rays[k.min(rays.len() - 1)];
            for a in 0..3 {
                p.o[a][k] = r.origin[a];
                p.d[a][k] = r.dir[a];
            }
            p.tmin[k] = r.tmin;
            p.tmax[k] = if k < rays.len() { r.tmax } else { f32::NEG_INFINITY };
        }
        p.len = rays.len();
        p.finish();
        p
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

    /// Marks the lanes that take part and, if some ray is rejected, gives the idle lanes a copy
    /// of an active one.
    #[inline]
    fn finish(&mut self) {
        let mut ok = 0u32;
        for k in 0..MAX_PACKET {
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
    /// The stored triangle (index into the mesh blob's triangles).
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

    /// Whether lane `k` hit something.
    #[inline(always)]
    pub fn is_hit(&self, k: usize) -> bool {
        self.inst[k] != u32::MAX
    }
}

impl Default for PacketHits {
    fn default() -> PacketHits {
        PacketHits::MISS
    }
}
