// The reduced-precision format of the CORAY_NARROW variant as a model: F fraction bits, 8
// exponent bits, flush to zero, round to nearest even. A value is an f32 bit pattern whose low
// 23 - F bits are zero. Each operation is the exact result rounded once: the operands' sum,
// product and reciprocal are formed in double precision (exact for sums and products of narrow
// values, except sums whose smaller operand lies too far below the larger to matter; within
// 2^-53 for the reciprocal, far from any rounding boundary of the narrow format), then rounded.
// The same model is coray_geom::narrow in Rust.
#pragma once
#include <cmath>
#include <cstdint>
#include <cstring>

#ifndef CORAY_FRAC
#define CORAY_FRAC 17
#endif

static inline float nf(uint32_t u) { float x; memcpy(&x, &u, 4); return x; }
static inline uint32_t nu(float x) { uint32_t r; memcpy(&r, &x, 4); return r; }

// x rounded to the narrow format (x exact or within the bounds above).
static inline uint32_t nround(double x, int frac = CORAY_FRAC) {
    if (std::isnan(x)) return 0x7fc00000u;
    uint32_t sign = std::signbit(x) ? 0x80000000u : 0;
    if (std::isinf(x)) return sign | 0x7f800000u;
    if (x == 0) return sign;
    uint64_t b;
    memcpy(&b, &x, 8);
    int e = (int)((b >> 52) & 0x7ff) - 1023;           // x is normal in double precision here
    uint64_t m = (b & ((1ull << 52) - 1)) | (1ull << 52); // 53-bit significand
    int drop = 52 - frac;
    uint64_t keep = m >> drop, rest = m & ((1ull << drop) - 1), half = 1ull << (drop - 1);
    if (rest > half || (rest == half && (keep & 1))) keep++;
    if (keep >> (frac + 1)) { keep >>= 1; e++; }
    if (e > 127) return sign | 0x7f800000u;
    if (e < -126) return sign;                          // tininess after rounding: flushed
    return sign | ((uint32_t)(e + 127) << 23) | (uint32_t)((keep & ((1ull << frac) - 1)) << (23 - frac));
}

// An operand as the units read it: exponent 0 is a zero; the low 23 - F bits are ignored.
static inline double nin(uint32_t a, int frac = CORAY_FRAC) {
    if (((a >> 23) & 0xff) == 0) return (a >> 31) ? -0.0 : 0.0;
    uint32_t low = (1u << (23 - frac)) - 1;
    if (((a >> 23) & 0xff) == 0xff) return (a & 0x7fffff & ~low) ? NAN : ((a >> 31) ? -INFINITY : INFINITY);
    return (double)nf(a & ~low);
}

static inline uint32_t nadd(uint32_t a, uint32_t b) { return nround(nin(a) + nin(b)); }
static inline uint32_t nmul(uint32_t a, uint32_t b) { return nround(nin(a) * nin(b)); }
static inline uint32_t nrcp(uint32_t a) { return nround(1.0 / nin(a)); }
// f32 to the narrow format (the pipeline's inputs): subnormals are zeros.
static inline uint32_t nfrom(uint32_t a) {
    if (((a >> 23) & 0xff) == 0) return a & 0x80000000u;
    return nround((double)nf(a));
}
// The compare with flushed operands (as coray_fle in the FTZ variant).
static inline bool nle(uint32_t a, uint32_t b) {
    float x = ((a >> 23) & 0xff) == 0 ? 0.0f : nf(a), y = ((b >> 23) & 0xff) == 0 ? 0.0f : nf(b);
    return x <= y;
}

// Moller-Trumbore in the narrow format, operation for operation as coray_mt computes it (and
// coray_geom::narrow::intersect_triangle_narrow): the inputs rounded first, the interval f32.
struct NarrowHit { bool hit; uint32_t t, u, v; };

static inline NarrowHit mt_narrow(const uint32_t* ray /* o, d, tmin, tmax */, const uint32_t* tri) {
    const uint32_t S = 0x80000000u;
    uint32_t o[3], d[3], v0[3], v1[3], v2[3];
    for (int k = 0; k < 3; k++) {
        o[k] = nfrom(ray[k]);
        d[k] = nfrom(ray[3 + k]);
        v0[k] = nfrom(tri[k]);
        v1[k] = nfrom(tri[3 + k]);
        v2[k] = nfrom(tri[6 + k]);
    }
    uint32_t e1[3], e2[3], s[3];
    for (int k = 0; k < 3; k++) {
        e1[k] = nadd(v1[k], v0[k] ^ S);
        e2[k] = nadd(v2[k], v0[k] ^ S);
        s[k] = nadd(o[k], v0[k] ^ S);
    }
    auto cross = [&](const uint32_t* x, const uint32_t* y, uint32_t* r) {
        r[0] = nadd(nmul(x[1], y[2]), nmul(x[2], y[1]) ^ S);
        r[1] = nadd(nmul(x[2], y[0]), nmul(x[0], y[2]) ^ S);
        r[2] = nadd(nmul(x[0], y[1]), nmul(x[1], y[0]) ^ S);
    };
    auto dot = [&](const uint32_t* x, const uint32_t* y) {
        return nadd(nadd(nmul(x[0], y[0]), nmul(x[1], y[1])), nmul(x[2], y[2]));
    };
    uint32_t p[3], q[3];
    cross(d, e2, p);
    cross(s, e1, q);
    uint32_t det = dot(e1, p);
    uint32_t inv = nrcp(det);
    uint32_t u = nmul(dot(s, p), inv), v = nmul(dot(d, q), inv), t = nmul(dot(e2, q), inv);
    uint32_t uv = nadd(u, v);
    bool det_ok = (det & 0x7fffffffu) != 0 && ((det >> 23) & 0xff) != 0xff;
    const uint32_t NEG_EPS = 0xB58637BDu, ONE_EPS = 0x3F800008u;
    bool hit = det_ok && nle(NEG_EPS, u) && nle(u, ONE_EPS) && nle(NEG_EPS, v) && nle(uv, ONE_EPS) &&
               nle(ray[6], t) && nle(t, ray[7]);
    return NarrowHit{hit, t, u, v};
}
