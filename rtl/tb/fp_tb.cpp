// The floating-point units against this host's IEEE-754 single precision (SSE: round to
// nearest even, subnormals kept), on random, edge-case and tie-producing operands.
// Usage: fp_tb [vectors] [seed]. Exit status 0 when every result matches bit for bit (any NaN
// matches any NaN).
#include "Vfp_tb_top.h"
#include "verilated.h"
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <xmmintrin.h>
#include <pmmintrin.h>
#ifdef CORAY_NARROW
#include "narrow.h"
#endif

static uint64_t rng_state;
static uint32_t rnd() {
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return (uint32_t)(rng_state >> 16);
}
static float f(uint32_t u) { float x; memcpy(&x, &u, 4); return x; }
static uint32_t u(float x) { uint32_t r; memcpy(&r, &x, 4); return r; }
static bool is_nan(uint32_t x) { return (x & 0x7f800000) == 0x7f800000 && (x & 0x7fffff); }

static const uint32_t SPECIAL[] = {
    0x00000000, 0x80000000, 0x7f800000, 0xff800000, 0x7fc00000, 0x7f800001, 0xffc00000,
    0x00000001, 0x80000001, 0x007fffff, 0x807fffff, 0x00800000, 0x80800000, 0x7f7fffff,
    0xff7fffff, 0x3f800000, 0xbf800000, 0x00400000, 0x7f000000, 0x3f800001, 0x33800000,
    0x34000000, 0x01000000, 0x5f800000, 0x1f800000, 0x7e800000, 0x00800001,
    // Subnormal powers of two (the reciprocal tells them apart before normalising).
    0x00000002, 0x00000100, 0x00010000, 0x00200000, 0x80000004, 0x80080000,
};
static const int NSPECIAL = sizeof(SPECIAL) / sizeof(SPECIAL[0]);

static uint32_t operand(uint32_t other, int cls) {
    uint32_t s = rnd() & 0x80000000u;
    switch (cls) {
    case 0: return rnd();
    case 1: return SPECIAL[rnd() % NSPECIAL];
    case 2: return s | ((rnd() % 4) << 23) | (rnd() & 0x7fffff);               // subnormal / tiny
    case 3: return s | ((250 + rnd() % 5) << 23) | (rnd() & 0x7fffff);         // near overflow
    case 4: {                                                                  // few mantissa bits
        uint32_t e = 100 + rnd() % 56;
        return s | (e << 23) | (rnd() & 0x7f0000);
    }
    case 5: {                                                                  // near the other
        int e = (int)((other >> 23) & 0xff) + (int)(rnd() % 27) - 13;
        if (e < 0) e = 0;
        if (e > 254) e = 254;
        uint32_t m = (rnd() % 2) ? (other & 0x7fffff) ^ (1u << (rnd() % 23)) : (rnd() & 0x7fffff);
        return s | ((uint32_t)e << 23) | m;
    }
    case 6: return other ^ 0x80000000u;                                        // exact cancellation
    case 7: {                                                                  // few bits, product underflows
        uint32_t e = rnd() % 70;
        uint32_t m = (1u << (rnd() % 23)) | (1u << (rnd() % 23));
        return s | (e << 23) | (rnd() % 2 ? m : m | (rnd() & 0x7f0000));
    }
    default: {                                                                 // product / reciprocal near underflow
        uint32_t e = 40 + rnd() % 50;
        return s | (e << 23) | (rnd() & 0x7fffff);
    }
    }
}

// Two normal operands whose product is a tie when made subnormal, with a single bit i below
// the kept bits deciding it (the sticky bit): the normalised 48-bit product N (leading one at
// bit 47) is shifted right by k = i + d, and N mod 2^(24+k) = 2^(23+k) + 2^i. Built from a
// modular inverse: A = a1 2^ta, B = b1 2^tb with ta + tb = i - s (s the normalising shift),
// so that only 24 + d low bits of b1 are forced; false when no pair was found in a few tries.
static bool sticky_tie(uint32_t* pa, uint32_t* pb) {
    int d = 1 + rnd() % 4, i = rnd() % 24, k = i + d;  // i >= 24: k > 24, never a tie
    for (int tries = 0; tries < 64; tries++) {
        int s = rnd() % 2;
        if (i < s) continue;
        int ta = i - s < 22 ? i - s : 22, tb = i - s - ta;
        uint64_t a1 = ((uint64_t)(rnd() | 1u)) & ((1ull << (24 - ta)) - 1);
        a1 |= 1ull << (23 - ta);                      // A = a1 2^ta in [2^23, 2^24), a1 odd
        uint64_t T = (((1ull << (23 + k)) + (1ull << i)) >> s) >> (ta + tb);
        uint64_t inv = 1;                             // a1^-1 mod 2^64 (Newton)
        for (int j = 0; j < 6; j++) inv *= 2 - a1 * inv;
        uint64_t b1 = (inv * T) & ((1ull << (24 + d)) - 1);
        uint64_t A = a1 << ta, B = b1 << tb;
        if (B < (1ull << 23) || B >= (1ull << 24)) continue;
        uint64_t P = A * B;
        int sh = P >= (1ull << 47) ? 0 : 1;
        uint64_t low = (P << sh) & ((1ull << (24 + k)) - 1);
        if (low != (1ull << (23 + k)) + (1ull << i)) continue;
        int ea = 1 + rnd() % 120, eb = 127 - k + sh - ea;
        if (eb < 1 || eb > 254) continue;
        *pa = (rnd() & 0x80000000u) | ((uint32_t)ea << 23) | (uint32_t)(A & 0x7fffff);
        *pb = (rnd() & 0x80000000u) | ((uint32_t)eb << 23) | (uint32_t)(B & 0x7fffff);
        return true;
    }
    return false;
}

struct Want { uint32_t a, b, add, mul, rcp, round; };

int main(int argc, char** argv) {
    long n = argc > 1 ? atol(argv[1]) : 2000000;
    rng_state = argc > 2 ? strtoull(argv[2], 0, 0) : 0x9e3779b97f4a7c15ull;
    if (!rng_state) rng_state = 1;
#ifdef CORAY_FTZ
    // The RTL's FTZ variant against the host in DAZ + FTZ mode.
    _mm_setcsr(_mm_getcsr() | 0x8040);
    printf("fp_tb: FTZ variant (host in DAZ + FTZ mode)\n");
#endif
    Vfp_tb_top top;
    top.eval();
    const int LAT_ADD = top.lat_add, LAT_MUL = top.lat_mul, LAT_RCP = top.lat_rcp;
    std::deque<Want> hist;
    long bad_add = 0, bad_mul = 0, bad_rcp = 0, bad_le = 0, bad_round = 0, checked = 0;
    const int MAXLAT = 64;
    for (long i = 0; i < n + MAXLAT; i++) {
        uint32_t a, b;
        if (i < n) {
            int ca = rnd() % 9, cb = rnd() % 9;
            if (cb == 7) ca = 7;
            a = operand(0, ca == 5 || ca == 6 ? 0 : ca);
            b = operand(a, cb);
            if (rnd() % 16 == 1) {
                // Products just below the smallest normal that round up to it (after-rounding
                // tininess: x86 does not flush these in FTZ mode).
                uint32_t k = rnd() % 64;
                a = (rnd() & 0x80000000u) | (0x3f7fff80u + 2 * k + (rnd() % 3));
                b = (rnd() & 0x80000000u) | (0x00800040u - k - (rnd() % 3));
            }
            if (rnd() % 16 == 0) {
                // Sparse mantissas whose product lands just below the normal range: the
                // rounding depends on bits shifted out when the product is made subnormal.
                uint32_t ea = 30 + rnd() % 70, eb = 126 - ea + rnd() % 5 - 2;
                a = (rnd() & 0x80000000u) | (ea << 23) | 1u | (1u << (rnd() % 23));
                b = (rnd() & 0x80000000u) | (eb << 23) | 1u | (1u << (rnd() % 23));
            }
            if (rnd() % 16 == 3) sticky_tie(&a, &b);
#ifdef CORAY_NARROW
            if (rnd() % 8 == 4) {
                // Significands of about 10 bits: products of 20 bits and sums a few bits apart,
                // so that rounding to the narrow width meets ties; low bits set at times (the
                // units ignore them).
                uint32_t ea = 100 + rnd() % 56, eb = (rnd() % 2) ? ea - 3 + rnd() % 7 : 100 + rnd() % 56;
                a = (rnd() & 0x80000000u) | (ea << 23) | (rnd() & 0x7fe000u);
                b = (rnd() & 0x80000000u) | (eb << 23) | (rnd() & 0x7fe000u);
                if (rnd() % 4 == 0) a |= rnd() & 0x3f;
                // Inputs of the rounder that are ties at the narrow width.
                if (rnd() % 4 == 1) a = (a & ~0x3fu) | 0x20u;
            }
#endif
            if (rnd() % 16 == 2) {
                // The same, anywhere in the subnormal range (shifts by up to 26 bits; such
                // sparse products never make a tie that a lone low bit decides: sticky_tie does).
                uint32_t ea = 30 + rnd() % 70, eb = 128 - ea - rnd() % 27;
                a = (rnd() & 0x80000000u) | (ea << 23) | (1u << (rnd() % 23)) | (1u << (rnd() % 23));
                b = (rnd() & 0x80000000u) | (eb << 23) | (1u << (rnd() % 23)) | (rnd() % 2);
            }
        } else {
            a = b = 0;
        }
        top.a = a;
        top.b = b;
        top.clk = 0;
        top.eval();
        // The compare is combinational: check it on the operands now.
        bool want_le = f(a) <= f(b);
        if (i < n && (bool)top.le != want_le) {
            if (bad_le++ < 10) printf("le   %08x %08x: rtl %d host %d\n", a, b, top.le, want_le);
        }
#ifdef CORAY_NARROW
        // The reduced-precision units against the model (narrow.h); a few operands first get
        // few-bit significands, so that sums and products are ties at the narrow width.
        Want w{a, b, nadd(a, b), nmul(a, b), nrcp(a), nfrom(a)};
#else
        Want w{a, b, u(f(a) + f(b)), u(f(a) * f(b)), u(1.0f / f(a)), 0};
#endif
        hist.push_front(w);
        if (hist.size() > MAXLAT + 1) hist.pop_back();
        top.clk = 1;
        top.eval();
        // The registered compare: its answer for these operands now.
        if (i < n && (bool)top.le_reg != want_le) {
            if (bad_le++ < 10) printf("le_r %08x %08x: rtl %d host %d\n", a, b, top.le_reg, want_le);
        }
        // After this edge, the output of an L-cycle unit belongs to the operands of L-1 cycles ago.
        auto check = [&](int lat, uint32_t got, uint32_t Want::*field, long& bad, const char* name) {
            long idx = i - (lat - 1);
            if (idx < 0 || idx >= n || (size_t)(lat - 1) >= hist.size()) return;
            const Want& x = hist[lat - 1];
            uint32_t want = x.*field;
            if (got == want || (is_nan(got) && is_nan(want))) return;
            if (bad++ < 10) printf("%s %08x %08x: rtl %08x host %08x\n", name, x.a, x.b, got, want);
        };
        check(LAT_ADD, top.add_y, &Want::add, bad_add, "add ");
        check(LAT_MUL, top.mul_y, &Want::mul, bad_mul, "mul ");
        check(LAT_MUL, top.mul3_y, &Want::mul, bad_mul, "mul3");
        check(LAT_RCP, top.rcp_y, &Want::rcp, bad_rcp, "rcp ");
#ifdef CORAY_NARROW
        check(top.lat_round, top.round_y, &Want::round, bad_round, "rnd ");
#endif
        if (i < n) checked++;
    }
#ifdef CORAY_NARROW
    printf("fp_tb: narrow variant, %d fraction bits: %ld operand pairs: round %ld mismatches\n", CORAY_FRAC, checked,
           bad_round);
#endif
    printf("fp_tb: %ld operand pairs: add %ld, mul %ld, rcp %ld, le %ld mismatches\n", checked, bad_add,
           bad_mul, bad_rcp, bad_le);
    return bad_add || bad_mul || bad_rcp || bad_le || bad_round ? 1 : 0;
}
