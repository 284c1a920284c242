// The Moller-Trumbore pipeline against the scalar reference (mt_ref.h), one pair per cycle, on
// random, aimed (hits and near-edge misses), degenerate and non-finite inputs.
// Usage: mt_tb [pairs] [seed]. Exit status 0 when hit flags agree everywhere and t, u, v agree
// bit for bit on every hit.
#include "Vcoray_mt.h"
#include "mt_ref.h"
#ifdef CORAY_NARROW
#include "narrow.h"
#endif
#include "verilated.h"
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <vector>
#include <xmmintrin.h>

static uint64_t st;
static uint32_t rnd() { st ^= st << 13; st ^= st >> 7; st ^= st << 17; return (uint32_t)(st >> 16); }
static float uni(float lo, float hi) { return lo + (hi - lo) * (rnd() / 4294967296.0f); }
static uint32_t bits(float x) { uint32_t r; memcpy(&r, &x, 4); return r; }
static float fb(uint32_t u) { float x; memcpy(&x, &u, 4); return x; }

struct Case { float ray[8], tri[9]; };

static Case make_case() {
    Case c;
    int kind = rnd() % 10;
    for (int k = 0; k < 9; k++) c.tri[k] = uni(-2, 2);
    for (int k = 0; k < 3; k++) c.ray[k] = uni(-4, 4);
    // Aim at a point with barycentrics near the triangle (edges and corners included).
    float bu = uni(-0.05f, 1.05f), bv = uni(-0.05f, 1.05f);
    if (kind == 1) { bu = 0.5f; bv = 0.5f; }                       // on the shared edge u + v = 1
    if (kind == 2) { bu = 0.0f; bv = uni(0, 1); }                  // on an edge
    float pt[3];
    for (int k = 0; k < 3; k++) pt[k] = (1 - bu - bv) * c.tri[k] + bu * c.tri[3 + k] + bv * c.tri[6 + k];
    for (int k = 0; k < 3; k++) c.ray[3 + k] = pt[k] - c.ray[k];
    c.ray[6] = 0.0f;
    c.ray[7] = INFINITY;
    switch (kind) {
    case 3: for (int k = 3; k < 6; k++) c.ray[k] = uni(-1, 1); break;            // random direction
    case 4: for (int k = 0; k < 3; k++) c.tri[6 + k] = c.tri[3 + k]; break;         // degenerate
    case 5: for (int k = 0; k < 9; k++) c.tri[k] = 0; break;                        // the padding triangle
    case 6: c.ray[rnd() % 8] = (rnd() % 2) ? NAN : (rnd() % 2 ? INFINITY : -INFINITY); break;
    case 7: c.ray[6] = uni(0.5f, 1.5f); c.ray[7] = uni(0.5f, 1.5f); break;         // t near the interval
    case 8: for (int k = 0; k < 17; k++) { float* x = k < 8 ? &c.ray[k] : &c.tri[k - 8];
                *x = fb((bits(*x) & 0x807fffffu) | ((rnd() % 3) << 23)); } break; // tiny values
    case 9: for (int k = 0; k < 9; k++) c.tri[k] *= 1e18f; for (int k = 0; k < 6; k++) c.ray[k] *= 1e18f; break;
    default: break;
    }
    return c;
}

int main(int argc, char** argv) {
    long n = argc > 1 ? atol(argv[1]) : 1000000;
    st = argc > 2 ? strtoull(argv[2], 0, 0) : 0x243f6a8885a308d3ull;
    if (!st) st = 1;
#ifdef CORAY_FTZ
    _mm_setcsr(_mm_getcsr() | 0x8040);  // the FTZ variant against the host in DAZ + FTZ mode
    printf("mt_tb: FTZ variant (host in DAZ + FTZ mode)\n");
#endif
    Vcoray_mt top;
    std::vector<Case> cases(n);
    for (auto& c : cases) c = make_case();
    long got = 0, bad = 0, hits = 0;
    for (long i = 0; got < n && i < n + 1000; i++) {
        top.clk = 0;
        top.in_valid = i < n;
        top.in_tag = (uint32_t)i;
        const Case& c = cases[i < n ? i : 0];
        for (int k = 0; k < 8; k++) top.ray[k] = bits(c.ray[k]);
        for (int k = 0; k < 9; k++) top.tria[k] = bits(c.tri[k]);
        top.eval();
        top.clk = 1;
        top.eval();
        if (top.out_valid) {
            long j = got; long tag = top.out_tag;
            if (tag != (got & 0xffff)) { printf("mt_tb: out of order: tag %ld, expected %ld\n", tag, got & 0xffff); return 1; }
#ifdef CORAY_NARROW
            // The reduced-precision pipeline against the narrow model.
            uint32_t rw[8], tw[9];
            for (int k = 0; k < 8; k++) rw[k] = bits(cases[j].ray[k]);
            for (int k = 0; k < 9; k++) tw[k] = bits(cases[j].tri[k]);
            NarrowHit nw = mt_narrow(rw, tw);
            MtHit want{nw.hit, fb(nw.t), fb(nw.u), fb(nw.v)};
#else
            MtHit want = mt_ref(cases[j].ray, cases[j].tri);
#endif
            bool ok = want.hit == (bool)top.out_hit &&
                      (!want.hit || (bits(want.t) == top.out_t && bits(want.u) == top.out_u && bits(want.v) == top.out_v));
            hits += want.hit;
            if (!ok && bad++ < 10)
                printf("mt_tb: pair %ld: rtl hit %d t %08x u %08x v %08x, host hit %d t %08x u %08x v %08x\n", j,
                       top.out_hit, top.out_t, top.out_u, top.out_v, want.hit, bits(want.t), bits(want.u),
                       bits(want.v));
            got++;
        }
    }
    printf("mt_tb: %ld pairs (%ld hits): %ld mismatches\n", got, hits, bad);
    return bad || got != n ? 1 : 0;
}
