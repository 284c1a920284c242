//! Procedural meshes for a "Moana Island"-class scene: branching plants with leaves, displaced
//! rocks and an island height field.
//!
//! Everything here is bit-for-bit deterministic: the only floating-point operations are `+`, `-`,
//! `*`, `/`, `sqrt` and `round` (all exactly specified by IEEE 754), conversions, and a
//! sine/cosine of our own ([`sin_cos`]) evaluated in `f64` with those operations only; no platform
//! `libm` call (`sin`, `exp`, `powf`) whose last bit could differ between machines. Randomness comes
//! from [`Rng`] (splitmix64) and integer hashes.

use coray_geom::Vec3;
use std::collections::HashMap;

/// A small deterministic random number generator (splitmix64): the same seed gives the same
/// sequence on every machine.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator whose sequence depends only on `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A uniform `f32` in [0, 1) (24 random bits, so every value is exact).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / 16_777_216.0)
    }

    /// A uniform `f32` in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }

    /// A uniform integer in lo..=hi.
    pub fn int(&mut self, lo: u32, hi: u32) -> u32 {
        let span = (hi - lo + 1) as u64;
        lo + (((self.next_u64() >> 32) * span) >> 32) as u32
    }
}

/// Sine and cosine of `x` (radians), computed in `f64` with `+`, `*` and `round` only, so that
/// the result is the same on every machine (unlike the platform's `sinf`). Accurate to about
/// 1e-9 for |x| up to thousands, far below `f32` precision.
pub fn sin_cos(x: f32) -> (f32, f32) {
    let x = x as f64;
    let q = (x * std::f64::consts::FRAC_2_PI).round();
    // Two-part pi/2 (Cody-Waite) so the reduction stays accurate for larger |x|.
    let r = (x - q * std::f64::consts::FRAC_PI_2) - q * 6.123_233_995_736_766e-17;
    let r2 = r * r;
    let s = r
        * (1.0
            + r2 * (-1.0 / 6.0
                + r2 * (1.0 / 120.0
                    + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0 + r2 * (-1.0 / 39_916_800.0))))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0
                    + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0 + r2 * (1.0 / 479_001_600.0))))));
    let (s, c) = match (q as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    };
    (s as f32, c as f32)
}

// ---------------------------------------------------------------------------------------------
// Noise
// ---------------------------------------------------------------------------------------------

#[inline]
fn mix32(mut h: u32) -> u32 {
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^ (h >> 16)
}

/// 32 bits of a 64-bit seed, mixed with a constant that names the use.
fn salt_of(seed: u64, what: u64) -> u32 {
    let mut r = Rng::new(seed ^ what);
    (r.next_u64() >> 32) as u32
}

/// floor(x) as an integer, exact for |x| < 2^31 (`f32::floor` is a `floorf` call on x86-64
/// without SSE4.1: this is several times faster, and the noise calls it 20 times a sample).
#[inline]
fn ifloor(x: f32) -> i32 {
    let i = x as i32;
    i - ((i as f32) > x) as i32
}

#[inline]
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

const D: f32 = std::f32::consts::FRAC_1_SQRT_2;
const GRAD2: [(f32, f32); 8] =
    [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (D, D), (-D, D), (D, -D), (-D, -D)];

/// 2D gradient (Perlin) noise, in about [-0.71, 0.71], smooth (C2).
#[inline]
fn noise2(x: f32, y: f32, salt: u32) -> f32 {
    let (ix, iy) = (ifloor(x), ifloor(y));
    let (dx, dy) = (x - ix as f32, y - iy as f32);
    // hash2(ix + i, iy + j, salt), with the products shared between the corners.
    let (x0, x1) = ((ix as u32).wrapping_mul(0x8da6_b343), ((ix + 1) as u32).wrapping_mul(0x8da6_b343));
    let (y0, y1) =
        ((iy as u32).wrapping_mul(0xd816_3841) ^ salt, ((iy + 1) as u32).wrapping_mul(0xd816_3841) ^ salt);
    let g = |h: u32, ox: f32, oy: f32| {
        let (gx, gy) = GRAD2[(mix32(h) & 7) as usize];
        gx * ox + gy * oy
    };
    let n00 = g(x0 ^ y0, dx, dy);
    let n10 = g(x1 ^ y0, dx - 1.0, dy);
    let n01 = g(x0 ^ y1, dx, dy - 1.0);
    let n11 = g(x1 ^ y1, dx - 1.0, dy - 1.0);
    let (u, v) = (fade(dx), fade(dy));
    lerp(lerp(n00, n10, u), lerp(n01, n11, u), v)
}

/// Perlin's twelve edge gradients (padded to sixteen).
const GRAD3: [(f32, f32, f32); 16] = [
    (1.0, 1.0, 0.0),
    (-1.0, 1.0, 0.0),
    (1.0, -1.0, 0.0),
    (-1.0, -1.0, 0.0),
    (1.0, 0.0, 1.0),
    (-1.0, 0.0, 1.0),
    (1.0, 0.0, -1.0),
    (-1.0, 0.0, -1.0),
    (0.0, 1.0, 1.0),
    (0.0, -1.0, 1.0),
    (0.0, 1.0, -1.0),
    (0.0, -1.0, -1.0),
    (1.0, 1.0, 0.0),
    (-1.0, 1.0, 0.0),
    (0.0, -1.0, 1.0),
    (0.0, -1.0, -1.0),
];

/// 3D gradient (Perlin) noise, in about [-1, 1], smooth (C2).
fn noise3(p: Vec3, salt: u32) -> f32 {
    let (ix, iy, iz) = (ifloor(p.x), ifloor(p.y), ifloor(p.z));
    let (dx, dy, dz) = (p.x - ix as f32, p.y - iy as f32, p.z - iz as f32);
    // hash3(ix + i, iy + j, iz + k, salt), with the products shared between the corners.
    let hx = [(ix as u32).wrapping_mul(0x8da6_b343), ((ix + 1) as u32).wrapping_mul(0x8da6_b343)];
    let hy = [(iy as u32).wrapping_mul(0xd816_3841), ((iy + 1) as u32).wrapping_mul(0xd816_3841)];
    let hz =
        [(iz as u32).wrapping_mul(0xcb1a_b31f) ^ salt, ((iz + 1) as u32).wrapping_mul(0xcb1a_b31f) ^ salt];
    let g = |i: usize, j: usize, k: usize| {
        let (gx, gy, gz) = GRAD3[(mix32(hx[i] ^ hy[j] ^ hz[k]) & 15) as usize];
        gx * (dx - i as f32) + gy * (dy - j as f32) + gz * (dz - k as f32)
    };
    let (u, v, w) = (fade(dx), fade(dy), fade(dz));
    let x00 = lerp(g(0, 0, 0), g(1, 0, 0), u);
    let x10 = lerp(g(0, 1, 0), g(1, 1, 0), u);
    let x01 = lerp(g(0, 0, 1), g(1, 0, 1), u);
    let x11 = lerp(g(0, 1, 1), g(1, 1, 1), u);
    lerp(lerp(x00, x10, v), lerp(x01, x11, v), w)
}

// ---------------------------------------------------------------------------------------------
// Terrain
// ---------------------------------------------------------------------------------------------

const TERRAIN_OCTAVES: u32 = 5;
const TERRAIN_SALT: u64 = 0x7e11_a1d0_5eed_0001;

/// The island's height (y) at (`x`, `z`) for a terrain of side `size` centred on the origin:
/// below sea level (y < 0) along the whole border of the square, rising to hills and a peak of
/// about `size * 0.08` near the middle, with five octaves of gradient noise. Cheap (about 20 hash
/// evaluations, no `libm` call) and exactly the value [`terrain`] puts at its grid vertices.
pub fn terrain_height(size: f32, seed: u64, x: f32, z: f32) -> f32 {
    let salt = salt_of(seed, TERRAIN_SALT);
    // Coordinates in [-1, 1] over the square.
    let inv = 2.0 / size;
    let (u, v) = (x * inv, z * inv);
    // Offsets from the seed move the noise (and the peak) around.
    let ou = (salt & 0x3ff) as f32 * 0.0917;
    let ov = ((salt >> 10) & 0x3ff) as f32 * 0.0913;
    let pu = (((salt >> 20) & 0x3f) as f32 - 31.5) * (0.15 / 31.5);
    let pv = (((salt >> 26) & 0x3f) as f32 - 31.5) * (0.15 / 31.5);

    let (mut su, mut sv) = (u * 1.6 + ou, v * 1.6 + ov);
    let mut amp = 1.0;
    let mut sum = 0.0;
    let mut low = 0.0;
    for o in 0..TERRAIN_OCTAVES {
        sum += amp * noise2(su, sv, salt.wrapping_add(o.wrapping_mul(0x9e37_79b9)));
        if o == 1 {
            low = sum;
        }
        // Rotate (by about 37 degrees) and double the frequency: no octave shares the grid.
        let (ru, rv) = (0.8 * su - 0.6 * sv, 0.6 * su + 0.8 * sv);
        su = ru * 2.03 + 17.17;
        sv = rv * 2.03 - 5.31;
        amp *= 0.5;
    }
    // |sum| <= 0.71 * 1.9375; fbm in about [-0.71, 0.71].
    let fbm = sum * (1.0 / 1.9375);

    let r2 = u * u + v * v;
    // A dome whose shore wanders around r = 0.7 (warped by the two lowest octaves, |low| <= 0.71),
    // levelled off smoothly at -0.6 out at sea. On the border (r2 >= 1) dome <= -0.67, so that
    // h <= 0.5 * -0.48 + 0.011 + 0.55 * 0.71 * 0.3 < -0.1: always under water there.
    let dome = 1.0 - r2 * 2.1 + 0.6 * low * (1.0 / 1.5);
    let k = 0.3;
    let d = dome + 0.6;
    let dome = 0.5 * (dome - 0.6 + (d * d + k * k).sqrt());
    // The peak: a rational bump (no exp).
    let (du, dv) = (u - pu, v - pv);
    let peak = 0.35 / (1.0 + (du * du + dv * dv) * 30.0);
    // Noise is stronger on land than at sea (hills, not sea mounts).
    let land = (dome + 0.2).clamp(0.0, 1.0);
    let h = 0.5 * dome + peak + 0.55 * fbm * (0.3 + 0.7 * land);
    h * size * 0.08
}

/// An island height field: `n` x `n` cells (two triangles each, `(n+1)^2` vertices) over x and
/// z in [-size/2, size/2], with y = [`terrain_height`] exactly; triangles face +y.
pub fn terrain(size: f32, n: u32, seed: u64) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    assert!((1..65_535).contains(&n), "terrain: n must be in 1..65535");
    assert!(size > 0.0 && size.is_finite(), "terrain: size must be positive");
    let w = n + 1;
    let mut pos = Vec::with_capacity((w * w) as usize);
    let coord = |i: u32| (i as f32 / n as f32 - 0.5) * size;
    for i in 0..w {
        let z = coord(i);
        for j in 0..w {
            let x = coord(j);
            pos.push(Vec3::new(x, terrain_height(size, seed, x, z), z));
        }
    }
    let mut tris = Vec::with_capacity(2 * (n as usize) * (n as usize));
    for i in 0..n {
        for j in 0..n {
            let (a, b, c, d) = (i * w + j, i * w + j + 1, (i + 1) * w + j + 1, (i + 1) * w + j);
            // a -> d is +z, a -> b is +x: (d - a) x (b - a) is +y.
            tris.push([a, d, c]);
            tris.push([a, c, b]);
        }
    }
    (pos, tris)
}

// ---------------------------------------------------------------------------------------------
// Rock
// ---------------------------------------------------------------------------------------------

const ROCK_SALT: u64 = 0x0000_5eed_0f0c_4444;

/// A boulder: a cube-sphere (closed, evenly meshed) displaced by six octaves of gradient noise
/// plus a ridged term, squashed in y and flattened underneath, about one unit across (x and z
/// within about [-0.6, 0.6]) with its lowest point at y = 0. Closed and consistently wound
/// (outwards). The triangle count is within 3% of `target_tris` for targets from 2,000 up (it is
/// `4a(a + 2c)` for the cells `a` x `c` x `a` of the cube); targets below 48 give 48.
pub fn rock(seed: u64, target_tris: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let t = target_tris.max(48) as f64;
    let a = ((t / 12.0).sqrt().round() as u32).max(2);
    let c = ((t / (4.0 * a as f64) - a as f64) / 2.0).round().max(1.0) as u32;
    let dims = [a, c, a];
    let cells = 2 * (a as u64 * a as u64 + 2 * a as u64 * c as u64);
    assert!(cells + 2 < u32::MAX as u64, "rock: target_tris too large");

    let mut rng = Rng::new(seed ^ ROCK_SALT);
    let scale = Vec3::new(rng.range(0.85, 1.15), rng.range(0.5, 0.8), rng.range(0.85, 1.15));
    let amp0 = rng.range(0.16, 0.3);
    let gain = rng.range(0.42, 0.55);
    let freq0 = rng.range(0.9, 1.6);
    let ridge = rng.range(0.0, 0.14);
    let flat = rng.range(0.15, 0.35);
    let mut offs = [Vec3::ZERO; 7];
    for o in offs.iter_mut() {
        *o = Vec3::new(rng.range(0.0, 64.0), rng.range(0.0, 64.0), rng.range(0.0, 64.0));
    }
    let salt = (rng.next_u64() >> 32) as u32;

    let vertex = |l: [u32; 3]| -> Vec3 {
        // The lattice point on the cube [-1, 1]^3 (faces exactly at +-1) ...
        let q = |k: usize| (2.0 * l[k] as f32 - dims[k] as f32) / dims[k] as f32;
        let (x, y, z) = (q(0), q(1), q(2));
        // ... mapped onto the unit sphere with even cells (the "spherified cube").
        let (x2, y2, z2) = (x * x, y * y, z * z);
        let dir = Vec3::new(
            x * (1.0 - y2 / 2.0 - z2 / 2.0 + y2 * z2 / 3.0).max(0.0).sqrt(),
            y * (1.0 - z2 / 2.0 - x2 / 2.0 + z2 * x2 / 3.0).max(0.0).sqrt(),
            z * (1.0 - x2 / 2.0 - y2 / 2.0 + x2 * y2 / 3.0).max(0.0).sqrt(),
        );
        let mut d = 0.0;
        let mut amp = amp0;
        let mut f = freq0;
        for (o, off) in offs.iter().take(6).enumerate() {
            d += amp * noise3(dir * f + *off, salt.wrapping_add((o as u32).wrapping_mul(0x68e3_1da4)));
            amp *= gain;
            f *= 2.07;
        }
        d -= ridge * noise3(dir * 2.7 + offs[6], salt ^ 0x5bd1_e995).abs();
        // |d| < 0.3 * 2.2 + 0.14 < 0.8: the radius stays positive (star-shaped, no folds).
        (dir * (0.5 * (1.0 + d))).mul_elem(scale)
    };

    let nv = 2 * (a as usize + 1) * (a as usize + 1) + 4 * (a as usize + 1) * (c as usize + 1);
    let mut pos: Vec<Vec3> = Vec::with_capacity(nv);
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(2 * cells as usize);
    // Vertices on the cube's edges belong to two or three faces: shared through this map.
    let mut shared: HashMap<[u32; 3], u32> = HashMap::new();
    let mut grid: Vec<u32> = Vec::new();
    for f in 0..3 {
        let (p, q) = ((f + 1) % 3, (f + 2) % 3); // e_p x e_q = e_f
        let (dp, dq) = (dims[p], dims[q]);
        for side in [0, dims[f]] {
            grid.clear();
            for ip in 0..=dp {
                for iq in 0..=dq {
                    let mut l = [0u32; 3];
                    l[f] = side;
                    l[p] = ip;
                    l[q] = iq;
                    let edge = ip == 0 || ip == dp || iq == 0 || iq == dq;
                    let id = if edge {
                        *shared.entry(l).or_insert_with(|| {
                            pos.push(vertex(l));
                            pos.len() as u32 - 1
                        })
                    } else {
                        pos.push(vertex(l));
                        pos.len() as u32 - 1
                    };
                    grid.push(id);
                }
            }
            let at = |ip: u32, iq: u32| grid[(ip * (dq + 1) + iq) as usize];
            for ip in 0..dp {
                for iq in 0..dq {
                    let (v00, v10, v11, v01) =
                        (at(ip, iq), at(ip + 1, iq), at(ip + 1, iq + 1), at(ip, iq + 1));
                    if side > 0 {
                        tris.push([v00, v10, v11]);
                        tris.push([v00, v11, v01]);
                    } else {
                        tris.push([v00, v11, v10]);
                        tris.push([v00, v01, v11]);
                    }
                }
            }
        }
    }

    // Flatten the underside (a monotone map of y: no folds) and put the lowest point at y = 0.
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for p in &pos {
        lo = lo.min(p.y);
        hi = hi.max(p.y);
    }
    let cut = lo + flat * (hi - lo);
    let mut lo2 = f32::INFINITY;
    for p in pos.iter_mut() {
        if p.y < cut {
            p.y = cut + (p.y - cut) * 0.3;
        }
        lo2 = lo2.min(p.y);
    }
    for p in pos.iter_mut() {
        p.y -= lo2;
    }
    (pos, tris)
}

// ---------------------------------------------------------------------------------------------
// Plant
// ---------------------------------------------------------------------------------------------

const PLANT_SALT: u64 = 0x0091_a7e5_eed0_0003;
const LEAF_SALT: u64 = 0x1eaf_5eed_0000_0004;
/// At most this many branches (the skeleton stops adding levels before exceeding it).
const MAX_BRANCHES: usize = 480;
const UP: Vec3 = Vec3::new(0.0, 1.0, 0.0);

/// One branch: the curve p(t) = p0 + (dir t + bend t^2) len, t in [0, 1], radius r0 -> r1.
struct Branch {
    level: u32,
    p0: Vec3,
    dir: Vec3,
    bend: Vec3,
    len: f32,
    r0: f32,
    r1: f32,
    /// A unit vector perpendicular to `dir`: the frames along the branch are built from it.
    n0: Vec3,
    kids: u32,
}

impl Branch {
    fn new(level: u32, p0: Vec3, dir: Vec3, bend: Vec3, len: f32, r0: f32, r1: f32) -> Branch {
        let a = if dir.y.abs() < 0.9 { UP } else { Vec3::new(1.0, 0.0, 0.0) };
        let n0 = (a - dir * a.dot(dir)).normalized();
        Branch { level, p0, dir, bend, len, r0, r1, n0, kids: 0 }
    }

    fn point(&self, t: f32) -> Vec3 {
        self.p0 + (self.dir * t + self.bend * (t * t)) * self.len
    }

    fn radius(&self, t: f32) -> f32 {
        self.r0 + (self.r1 - self.r0) * t
    }

    /// (tangent, normal, binormal) at t; binormal = tangent x normal.
    fn frame(&self, t: f32) -> (Vec3, Vec3, Vec3) {
        let tn = (self.dir + self.bend * (2.0 * t)).normalized();
        // `bend` is perpendicular to `dir` and at most 0.45 long: the tangent turns by less
        // than 42 degrees, so this projection never vanishes.
        let n = (self.n0 - tn * self.n0.dot(tn)).normalized();
        (tn, n, tn.cross(n))
    }
}

/// The part of `v` perpendicular to the unit vector `d`.
fn perp(v: Vec3, d: Vec3) -> Vec3 {
    v - d * v.dot(d)
}

/// Grows the plant's skeleton from `rng`: the trunk first, then one level of children after
/// another (the order of the draws does not depend on the triangle budget).
fn skeleton(rng: &mut Rng) -> Vec<Branch> {
    let max_levels = rng.int(3, 5);
    let trunk_kids = rng.int(3, 6);
    let kids_lo = rng.int(2, 3);
    let kids_hi = kids_lo + rng.int(0, 2);
    let angle = rng.range(0.45, 1.15); // branching angle, radians
    let len_ratio = rng.range(0.5, 0.78);
    let rad_ratio = rng.range(0.5, 0.72);
    let taper = rng.range(0.3, 0.55);
    let tropism = rng.range(-0.25, 0.45); // > 0 bends up, < 0 droops
    let cone = rng.range(-0.4, 0.6); // > 0: branches higher up are shorter
    let spread = rng.range(0.3, 0.9); // where along the parent children start
    let trunk_len = rng.range(0.4, 0.65);
    let thick = rng.range(0.03, 0.07);

    let lean = Vec3::new(rng.range(-0.12, 0.12), 0.0, rng.range(-0.12, 0.12));
    let tdir = (UP + lean).normalized();
    let tbend = perp(Vec3::new(rng.range(-0.15, 0.15), 0.0, rng.range(-0.15, 0.15)), tdir);
    let r0 = trunk_len * thick;
    let mut branches = vec![Branch::new(0, Vec3::ZERO, tdir, tbend, trunk_len, r0, r0 * taper)];
    let mut start = 0;
    for level in 1..max_levels {
        let end = branches.len();
        let most = if level == 1 { trunk_kids } else { kids_hi } as usize;
        if end + (end - start) * most > MAX_BRANCHES {
            break;
        }
        for pi in start..end {
            let k = if level == 1 { trunk_kids } else { rng.int(kids_lo, kids_hi) };
            let phase = rng.range(0.0, std::f32::consts::TAU);
            let parent = &branches[pi];
            let mut kids = Vec::with_capacity(k as usize);
            for c in 0..k {
                let s = (c as f32 + 0.5 + rng.range(-0.3, 0.3)) / k as f32;
                let t = spread + (0.97 - spread) * s;
                let (tn, n, b) = parent.frame(t);
                let (sa, ca) = sin_cos(phase + c as f32 * 2.399_963 + rng.range(-0.4, 0.4));
                let out = n * ca + b * sa;
                let (st, ct) = sin_cos(angle * rng.range(0.8, 1.2));
                let dir = (tn * ct + out * st).normalized();
                let bend = perp(UP, dir) * (tropism * rng.range(0.7, 1.0));
                let len = parent.len * len_ratio * (1.0 - cone * (t - 0.5)) * rng.range(0.85, 1.15);
                let r0 = parent.radius(t) * rad_ratio;
                kids.push(Branch::new(level, parent.point(t), dir, bend, len, r0, r0 * taper));
            }
            branches[pi].kids = k;
            branches.extend(kids);
        }
        start = end;
    }
    branches
}

/// Triangles of a tube with `s` sides and `g` rings (the last ring closed by a fan to the tip).
fn tube_tris(s: u32, g: u32) -> u64 {
    s as u64 * (2 * g as u64 - 1)
}

/// Sides and rings of a branch at `level` for resolution factor `f`.
fn tube_res(level: u32, f: f64) -> (u32, u32) {
    let mut sides = 14.0;
    let mut rings = 10.0;
    for _ in 0..level {
        sides *= 0.72;
        rings *= 0.8;
    }
    let s = (f * sides).round().clamp(3.0, 48.0) as u32;
    let g = (f * rings).round().clamp(1.0, 128.0) as u32;
    (s, g)
}

/// Triangles of a leaf with `k` segments along its midrib: a folded diamond for k = 1, else
/// four per segment between the base and tip pairs.
fn leaf_tris(k: u32) -> u64 {
    if k == 1 {
        2
    } else {
        4 * (k as u64 - 1)
    }
}

/// A branching plant about one unit tall (inside about [-0.5, 0.5] x [0, 1] x [-0.5, 0.5],
/// trunk base at the origin, +y up): a trunk branching recursively (three to five levels, from
/// the seed) into thinner tapered tubes, and leaves on the outermost twigs (bent, folded
/// diamonds of 2 to 4(k-1) triangles, one open surface each). The seed sets the branching
/// (levels, counts, angles, lengths, droop) and the leaves (size, width, angle, curl, count).
///
/// The triangle count is within a few triangles of `target_tris` (always below it by less than
/// one leaf) for targets from 2,000 to well beyond 2,000,000: about a quarter go to the tubes
/// (finer tubes for larger budgets; deeper levels are left out when the budget cannot pay for
/// even three-sided twigs) and the rest to leaves, more of them and finer ones for larger
/// budgets. Targets below 200 are taken as 200.
pub fn plant(seed: u64, target_tris: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let target = target_tris.max(200) as u64;
    let mut rng = Rng::new(seed ^ PLANT_SALT);
    let branches = skeleton(&mut rng);

    // Leaf style (drawn after the skeleton, independent of the budget).
    let leaf_len0 = rng.range(0.05, 0.12);
    let leaf_width = rng.range(0.15, 0.55);
    let leaf_skew = rng.range(-0.5, 0.5);
    let leaf_angle = rng.range(0.6, 1.3);
    let leaf_curl = rng.range(-0.35, 0.35);
    let leaf_fold = rng.range(0.0, 0.35);
    let leaf_tilt = rng.range(-0.2, 0.5);
    let leaf_min_k = rng.int(1, 2);
    let max_leaves = rng.int(8_000, 40_000) as u64;
    let leaf_from = rng.range(0.15, 0.5);

    // Levels rendered: the deepest ones go if even 3-sided, one-ring twigs cost over 40%.
    let levels = branches.iter().map(|b| b.level).max().unwrap_or(0) + 1;
    let mut per_level = vec![0u64; levels as usize];
    for b in &branches {
        per_level[b.level as usize] += 1;
    }
    let mut shown = levels;
    while shown > 1 && per_level[..shown as usize].iter().sum::<u64>() * 3 * 10 > target * 4 {
        shown -= 1;
    }
    let cost = |f: f64| -> u64 {
        (0..shown)
            .map(|l| {
                let (s, g) = tube_res(l, f);
                per_level[l as usize] * tube_tris(s, g)
            })
            .sum()
    };
    // The largest resolution whose tubes fit a quarter of the budget (bisection; cost is
    // monotone in f).
    let budget = target / 4;
    let (mut lo, mut hi) = (0.0f64, 64.0f64);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if cost(mid) <= budget {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let f = lo;
    let tube_total = cost(f);
    let leaf_budget = target - tube_total;
    let mut k = leaf_min_k;
    while k < 64 && leaf_budget / leaf_tris(k) > max_leaves {
        k += 1;
    }
    let n_leaves = leaf_budget / leaf_tris(k);

    // Leaves go on the twigs: the branches with no children shown.
    let twigs: Vec<usize> = (0..branches.len())
        .filter(|&i| {
            let b = &branches[i];
            b.level < shown && (b.level + 1 == shown || b.kids == 0)
        })
        .collect();
    let m = twigs.len() as u64;
    // Smaller leaves when there are many (total leaf area grows as sqrt(count)).
    let leaf_len = leaf_len0 * ((500.0 / n_leaves.max(1) as f32).min(1.0)).sqrt().sqrt();

    let verts_per_leaf = if k == 1 { 4 } else { 3 * (k as u64 - 1) + 2 };
    let nv_tubes: u64 = (0..shown)
        .map(|l| {
            let (s, g) = tube_res(l, f);
            per_level[l as usize] * (s as u64 * g as u64 + 1)
        })
        .sum();
    let nv = nv_tubes + n_leaves * verts_per_leaf;
    assert!(nv < u32::MAX as u64, "plant: target_tris too large");
    let mut pos: Vec<Vec3> = Vec::with_capacity(nv as usize);
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity((tube_total + n_leaves * leaf_tris(k)) as usize);

    // Tubes.
    let mut rings: Vec<Vec<(f32, f32)>> = Vec::new();
    for l in 0..shown {
        let (s, _) = tube_res(l, f);
        rings.push(
            (0..s)
                .map(|j| {
                    let (sn, cs) = sin_cos(std::f32::consts::TAU * j as f32 / s as f32);
                    (cs, sn)
                })
                .collect(),
        );
    }
    for b in branches.iter().filter(|b| b.level < shown) {
        let (s, g) = tube_res(b.level, f);
        let ring = &rings[b.level as usize];
        let base = pos.len() as u32;
        for i in 0..g {
            let t = i as f32 / g as f32;
            let (_, n, bn) = b.frame(t);
            let (c, r) = (b.point(t), b.radius(t));
            for &(cs, sn) in ring {
                pos.push(c + (n * cs + bn * sn) * r);
            }
        }
        let tip = pos.len() as u32;
        pos.push(b.point(1.0));
        // Rings run counterclockwise about the tangent: these triangles face outwards.
        for i in 0..g - 1 {
            for j in 0..s {
                let j1 = (j + 1) % s;
                let (a, b1, c, d) =
                    (base + i * s + j, base + i * s + j1, base + (i + 1) * s + j1, base + (i + 1) * s + j);
                tris.push([a, b1, c]);
                tris.push([a, c, d]);
            }
        }
        let last = base + (g - 1) * s;
        for j in 0..s {
            tris.push([last + j, last + (j + 1) % s, tip]);
        }
    }

    // Leaves.
    let mut lr = Rng::new(seed ^ LEAF_SALT);
    for (ti, &bi) in twigs.iter().enumerate() {
        let b = &branches[bi];
        let count = n_leaves / m + u64::from((ti as u64) < n_leaves % m);
        let phase = lr.range(0.0, std::f32::consts::TAU);
        for q in 0..count {
            let t = leaf_from + (1.0 - leaf_from) * ((q as f32 + lr.range(0.2, 0.8)) / count as f32);
            let (tn, n, bn) = b.frame(t);
            let (sa, ca) = sin_cos(phase + q as f32 * 2.399_963 + lr.range(-0.3, 0.3));
            let radial = n * ca + bn * sa;
            let (s_al, c_al) = sin_cos(leaf_angle * lr.range(0.8, 1.2));
            let d = (tn * c_al + radial * s_al - UP * (leaf_tilt * lr.range(0.5, 1.0))).normalized();
            let mut side = d.cross(radial);
            if side.length() < 1e-3 {
                side = tn.cross(radial);
            }
            let side = side.normalized();
            let nrm = side.cross(d);
            // A random twist of the blade about its midrib.
            let (stw, ctw) = sin_cos(lr.range(-0.6, 0.6));
            let (side, nrm) = (side * ctw + nrm * stw, nrm * ctw - side * stw);
            let len = leaf_len * lr.range(0.75, 1.25);
            let width = len * leaf_width * lr.range(0.8, 1.2);
            let curl = leaf_curl * len;
            let fold = leaf_fold;
            let base_pt = b.point(t) + radial * b.radius(t);
            let at =
                |u: f32, w: f32| base_pt + d * (len * u) + side * w + nrm * (curl * u * u + fold * w.abs());
            let half = |u: f32| width * 2.0 * u * (1.0 - u) * (1.0 + leaf_skew * (1.0 - 2.0 * u));
            let v0 = pos.len() as u32;
            if k == 1 {
                let w = half(0.5);
                pos.push(base_pt);
                pos.push(at(0.5, w));
                pos.push(at(0.5, -w));
                pos.push(at(1.0, 0.0));
                let (bv, l, r, tip) = (v0, v0 + 1, v0 + 2, v0 + 3);
                tris.push([bv, tip, l]);
                tris.push([bv, r, tip]);
            } else {
                // Base, then (left, mid, right) at each inner station, then the tip.
                pos.push(base_pt);
                for i in 1..k {
                    let u = i as f32 / k as f32;
                    let w = half(u);
                    pos.push(at(u, w));
                    pos.push(at(u, 0.0));
                    pos.push(at(u, -w));
                }
                pos.push(at(1.0, 0.0));
                let st = |i: u32, j: u32| v0 + 1 + 3 * (i - 1) + j; // j: 0 left, 1 mid, 2 right
                let tip = v0 + 1 + 3 * (k - 1);
                tris.push([v0, st(1, 1), st(1, 0)]);
                tris.push([v0, st(1, 2), st(1, 1)]);
                for i in 1..k - 1 {
                    tris.push([st(i, 0), st(i + 1, 1), st(i + 1, 0)]);
                    tris.push([st(i, 0), st(i, 1), st(i + 1, 1)]);
                    tris.push([st(i, 1), st(i + 1, 2), st(i + 1, 1)]);
                    tris.push([st(i, 1), st(i, 2), st(i + 1, 2)]);
                }
                tris.push([st(k - 1, 0), st(k - 1, 1), tip]);
                tris.push([st(k - 1, 1), st(k - 1, 2), tip]);
            }
        }
    }

    // Scale to one unit tall, at most half a unit from the trunk's axis in x and z.
    let (mut top, mut wide) = (0.0f32, 0.0f32);
    for p in &pos {
        top = top.max(p.y);
        wide = wide.max(p.x.abs()).max(p.z.abs());
    }
    let s = (1.0 / top).min(0.5 / wide);
    for p in pos.iter_mut() {
        *p *= s;
    }
    (pos, tris)
}

#[cfg(test)]
mod tests {
    use super::*;

    type Mesh = (Vec<Vec3>, Vec<[u32; 3]>);

    /// Indices in range, positions finite, every triangle of positive area (in f64).
    fn check_mesh(name: &str, (pos, tris): &Mesh) {
        assert!(!tris.is_empty(), "{name}: no triangles");
        for (i, p) in pos.iter().enumerate() {
            assert!(p.is_finite(), "{name}: vertex {i} is {p:?}");
        }
        let d = |a: Vec3, b: Vec3| [(b.x - a.x) as f64, (b.y - a.y) as f64, (b.z - a.z) as f64];
        for (i, t) in tris.iter().enumerate() {
            assert!(t.iter().all(|&v| (v as usize) < pos.len()), "{name}: triangle {i} {t:?} out of range");
            let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
            let (u, v) = (d(a, b), d(a, c));
            let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            let area2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
            assert!(area2 > 0.0, "{name}: triangle {i} {t:?} is degenerate: {a:?} {b:?} {c:?}");
        }
    }

    fn bounds(pos: &[Vec3]) -> (Vec3, Vec3) {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for &p in pos {
            lo = lo.min(p);
            hi = hi.max(p);
        }
        (lo, hi)
    }

    fn within(name: &str, got: usize, target: u32, tol: f64) {
        let err = (got as f64 - target as f64).abs() / target as f64;
        assert!(err <= tol, "{name}: {got} triangles for a target of {target} ({:.1}% off)", err * 100.0);
    }

    #[test]
    fn island_sin_cos_is_accurate() {
        for i in -2000..=2000 {
            let x = i as f32 * 0.0173;
            let (s, c) = sin_cos(x);
            assert!((s as f64 - (x as f64).sin()).abs() < 2e-7, "sin({x})");
            assert!((c as f64 - (x as f64).cos()).abs() < 2e-7, "cos({x})");
        }
    }

    #[test]
    fn island_rng_is_deterministic_and_uniform() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let mut sum = 0.0;
        for _ in 0..10_000 {
            let x = a.f32();
            assert_eq!(x.to_bits(), b.f32().to_bits());
            assert!((0.0..1.0).contains(&x));
            sum += x as f64;
        }
        assert!((sum / 10_000.0 - 0.5).abs() < 0.02);
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
        let mut r = Rng::new(3);
        for _ in 0..1000 {
            assert!((2..=5).contains(&r.int(2, 5)));
        }
    }

    #[test]
    fn island_plant_counts_and_validity() {
        for (seed, target) in
            [(1u64, 2_000u32), (2, 2_000), (3, 50_000), (4, 500_000), (5, 3_000), (6, 20_000)]
        {
            let m = plant(seed, target);
            within("plant", m.1.len(), target, 0.10);
            check_mesh("plant", &m);
            let (lo, hi) = bounds(&m.0);
            // Scaled until it is one unit tall or touches x or z = +-0.5.
            let wide = hi.x.max(hi.z).max(-lo.x).max(-lo.z);
            assert!(hi.y <= 1.0 + 1e-5 && (hi.y > 0.99 || wide > 0.499), "plant {seed}: {lo:?} {hi:?}");
            assert!(hi.y > 0.4, "plant {seed}: flat {hi:?}");
            assert!(lo.y >= -0.1, "plant {seed}: bottom {lo:?}");
            assert!(lo.x >= -0.5 - 1e-5 && hi.x <= 0.5 + 1e-5, "plant {seed}: x {lo:?} {hi:?}");
            assert!(lo.z >= -0.5 - 1e-5 && hi.z <= 0.5 + 1e-5, "plant {seed}: z {lo:?} {hi:?}");
        }
    }

    #[test]
    fn island_plant_many_seeds_small() {
        // Many seeds at the small end: counts, validity, and that the seeds differ in shape.
        let mut tops = Vec::new();
        for seed in 0..40u64 {
            let m = plant(seed, 2_000 + 37 * seed as u32);
            within("plant", m.1.len(), 2_000 + 37 * seed as u32, 0.10);
            check_mesh("plant", &m);
            let (lo, hi) = bounds(&m.0);
            assert!(lo.y >= -0.1, "plant {seed}: bottom {lo:?}");
            tops.push((hi.x - lo.x, hi.z - lo.z));
        }
        tops.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert!(tops[39].0 - tops[0].0 > 0.2, "plant widths hardly vary: {tops:?}");
    }

    #[test]
    fn island_plant_is_deterministic() {
        let a = plant(11, 50_000);
        let b = plant(11, 50_000);
        assert_eq!(a.1, b.1);
        assert!(a
            .0
            .iter()
            .zip(&b.0)
            .all(|(p, q)| p.to_array().map(f32::to_bits) == q.to_array().map(f32::to_bits)));
        let c = plant(12, 50_000);
        assert_ne!(a.0, c.0);
    }

    #[test]
    fn island_rock_counts_validity_and_closed() {
        for (seed, target) in [(1u64, 2_000u32), (2, 2_200), (3, 50_000), (4, 500_000), (5, 7_777)] {
            let m = rock(seed, target);
            within("rock", m.1.len(), target, 0.10);
            check_mesh("rock", &m);
            let (lo, hi) = bounds(&m.0);
            assert_eq!(lo.y, 0.0, "rock {seed}");
            assert!(hi.y > 0.2 && hi.y < 1.0, "rock {seed}: {lo:?} {hi:?}");
            assert!(lo.x > -0.8 && hi.x < 0.8 && lo.z > -0.8 && hi.z < 0.8, "rock {seed}: {lo:?} {hi:?}");
            assert!(hi.x - lo.x > 0.5 && hi.z - lo.z > 0.5, "rock {seed}: {lo:?} {hi:?}");
            if target <= 50_000 {
                // Closed and consistently wound: each directed edge once, its reverse once.
                let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
                for t in &m.1 {
                    for k in 0..3 {
                        *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
                    }
                }
                for (&(a, b), &n) in &edges {
                    assert_eq!(n, 1, "rock {seed}: edge {a}-{b} used {n} times in one direction");
                    assert_eq!(edges.get(&(b, a)), Some(&1), "rock {seed}: edge {a}-{b} is open");
                }
                // Every vertex is used.
                let mut used = vec![false; m.0.len()];
                m.1.iter().flatten().for_each(|&v| used[v as usize] = true);
                assert!(used.iter().all(|&u| u));
            }
        }
        for seed in 0..20 {
            let t = 2_000 + 613 * seed as u32;
            within("rock", rock(seed, t).1.len(), t, 0.10);
        }
    }

    #[test]
    fn island_rock_is_deterministic() {
        let a = rock(5, 50_000);
        let b = rock(5, 50_000);
        assert_eq!(a, b);
        assert_ne!(a.0, rock(6, 50_000).0);
    }

    #[test]
    fn island_terrain_matches_height_and_is_an_island() {
        let (size, n, seed) = (1000.0, 200, 9);
        let m = terrain(size, n, seed);
        assert_eq!(m.0.len(), 201 * 201);
        assert_eq!(m.1.len(), 2 * 200 * 200);
        check_mesh("terrain", &m);
        for p in &m.0 {
            assert_eq!(p.y.to_bits(), terrain_height(size, seed, p.x, p.z).to_bits());
        }
        let (lo, hi) = bounds(&m.0);
        assert_eq!((lo.x, hi.x, lo.z, hi.z), (-500.0, 500.0, -500.0, 500.0));
        assert!(hi.y > 0.05 * size && hi.y < 0.12 * size, "terrain peak {hi:?}");
        assert!(lo.y < 0.0);
        // Upward-facing triangles.
        for t in &m.1 {
            let (a, b, c) = (m.0[t[0] as usize], m.0[t[1] as usize], m.0[t[2] as usize]);
            assert!((b - a).cross(c - a).y > 0.0);
        }
        // Below sea level all along the border, for several seeds; some land in the middle.
        for seed in 0..8 {
            let mut land = 0;
            for i in 0..=100 {
                let s = -500.0 + 10.0 * i as f32;
                for (x, z) in [(s, -500.0), (s, 500.0), (-500.0, s), (500.0, s)] {
                    assert!(terrain_height(size, seed, x, z) < 0.0, "seed {seed} at {x},{z}");
                }
                for j in 0..=100 {
                    land += (terrain_height(size, seed, s, -500.0 + 10.0 * j as f32) > 0.0) as u32;
                }
            }
            assert!(land > 1000 && land < 6000, "seed {seed}: {land} of 10201 points on land");
        }
        let other = terrain(size, n, 10);
        assert_ne!(m.0, other.0);
        assert_eq!(m, terrain(size, n, seed));
    }

    /// `cargo test --release -p coray-gen island_timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn island_timing() {
        let t = std::time::Instant::now();
        let p = plant(1, 2_000_000);
        println!("plant 2M: {} tris, {} verts, {:?}", p.1.len(), p.0.len(), t.elapsed());
        let t = std::time::Instant::now();
        let r = rock(1, 2_000_000);
        println!("rock 2M: {} tris, {} verts, {:?}", r.1.len(), r.0.len(), t.elapsed());
        let t = std::time::Instant::now();
        let m = terrain(1000.0, 1000, 1);
        println!("terrain 1000^2: {} tris, {:?}", m.1.len(), t.elapsed());
        let t = std::time::Instant::now();
        let mut acc = 0.0;
        for i in 0..10_000_000u32 {
            acc +=
                terrain_height(1000.0, 1, (i % 4000) as f32 * 0.25 - 500.0, (i / 4000) as f32 * 0.4 - 500.0);
        }
        println!("terrain_height: 10M calls {:?} ({acc})", t.elapsed());
    }
}
