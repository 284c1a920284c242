// Variants of the fast kernel's AVX2 inner loop (crates/coproc/src/fast.rs, `bundle8`) written
// with intrinsics, timed side by side: rdtsc ticks per triangle (eight ray-triangle tests), the
// minimum over 400 calls of 512 triangles each (so a preempted call does not count). Used to
// judge reformulations of the loop before making them in the kernel; gcc's code, not rustc's,
// so only the ratios between variants mean anything. The argument scales the triangles (1:
// about the hit rate of `coray bench kernel`'s batches; 0.1: almost no ray passes the bounds),
// which matters only to the two-pass variants.
//
//   gcc -O2 -mavx2 -mfma benches/fast-loop.c -o /tmp/fast-loop && /tmp/fast-loop 1
//
// v0 is the kernel's loop; v4 leaves out the closer-hit test and the three blends (a bound,
// not a kernel). See docs/benchmarks.md ("The fast kernel") for the figures.
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <immintrin.h>
#include <x86intrin.h>
#define NT 512
static float pre[NT * 12] __attribute__((aligned(64)));
static float ray[64] __attribute__((aligned(64)));
#define EPS 1e-6f
#define LOADR                                                                          \
    __m256 ox = _mm256_load_ps(ray), oy = _mm256_load_ps(ray + 8), oz = _mm256_load_ps(ray + 16); \
    __m256 dx = _mm256_load_ps(ray + 24), dy = _mm256_load_ps(ray + 32), dz = _mm256_load_ps(ray + 40); \
    __m256 tmin = _mm256_load_ps(ray + 48);                                            \
    const __m256 zero = _mm256_setzero_ps(), sign = _mm256_set1_ps(-0.0f), inf = _mm256_set1_ps(INFINITY); \
    const __m256 neps = _mm256_set1_ps(-EPS), hi = _mm256_set1_ps(1.0f + EPS), epsv = _mm256_set1_ps(EPS); \
    (void)epsv; (void)zero;
#define COMMON(t)                                                                      \
    __m256 sx = _mm256_sub_ps(_mm256_set1_ps(t[0]), ox);                               \
    __m256 sy = _mm256_sub_ps(_mm256_set1_ps(t[1]), oy);                               \
    __m256 sz = _mm256_sub_ps(_mm256_set1_ps(t[2]), oz);                               \
    __m256 cx = _mm256_fmsub_ps(dy, sz, _mm256_mul_ps(dz, sy));                        \
    __m256 cy = _mm256_fmsub_ps(dz, sx, _mm256_mul_ps(dx, sz));                        \
    __m256 cz = _mm256_fmsub_ps(dx, sy, _mm256_mul_ps(dy, sx));                        \
    __m256 nx = _mm256_set1_ps(t[9]), ny = _mm256_set1_ps(t[10]), nz = _mm256_set1_ps(t[11]); \
    __m256 den = _mm256_fmadd_ps(dz, nz, _mm256_fmadd_ps(dy, ny, _mm256_mul_ps(dx, nx))); \
    __m256 un = _mm256_fmadd_ps(_mm256_set1_ps(t[8]), cz, _mm256_fmadd_ps(_mm256_set1_ps(t[7]), cy, _mm256_mul_ps(_mm256_set1_ps(t[6]), cx))); \
    __m256 vn = _mm256_fmadd_ps(_mm256_set1_ps(t[5]), cz, _mm256_fmadd_ps(_mm256_set1_ps(t[4]), cy, _mm256_mul_ps(_mm256_set1_ps(t[3]), cx))); \
    __m256 tn = _mm256_fmadd_ps(nz, sz, _mm256_fmadd_ps(ny, sy, _mm256_mul_ps(nx, sx))); \
    __m256 sg = _mm256_and_ps(den, sign);                                              \
    __m256 u = _mm256_xor_ps(un, sg), v = _mm256_xor_ps(vn, sg), tt = _mm256_xor_ps(tn, sg); \
    __m256 a = _mm256_andnot_ps(sign, den);

// The kernel's bounds on (u, v, T, |den|): `ok`, all ones where a lane passes.
#define BOUNDS                                                                         \
    __m256 ok = _mm256_cmp_ps(a, inf, _CMP_LT_OQ);                                     \
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_min_ps(u, v), _mm256_mul_ps(a, neps), _CMP_GE_OQ)); \
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_add_ps(u, v), _mm256_mul_ps(a, hi), _CMP_LE_OQ)); \
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(tt, _mm256_mul_ps(tmin, a), _CMP_GE_OQ));
// The best (T, |den|, index) per lane, and what a variant returns of it.
#define BEST_INIT                                                                      \
    __m256 bt = _mm256_set1_ps(1e30f), ba = _mm256_set1_ps(1.0f), bi = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
#define BEST_RETURN return _mm256_castps_si256(_mm256_add_ps(bi, _mm256_add_ps(bt, ba)));
// The kernel's closer-hit test: the fused difference against zero.
#define CLOSER                                                                         \
    __m256 diff = _mm256_fmsub_ps(tt, ba, _mm256_mul_ps(bt, a));                       \
    __m256 closer = _mm256_and_ps(ok, _mm256_cmp_ps(diff, zero, _CMP_LT_OQ));
// Its blends of T and |den|.
#define BLEND_TA                                                                       \
    bt = _mm256_blendv_ps(bt, tt, closer);                                             \
    ba = _mm256_blendv_ps(ba, a, closer);

// The triangle's index counted in a vector, blended into `bi` where `closer` (as fast.rs).
#define INDEX(bi, closer)                                                              \
    jv = _mm256_sub_epi32(jv, _mm256_set1_epi32(-1));                                  \
    bi = _mm256_blendv_ps(bi, _mm256_castsi256_ps(jv), closer);
// A variant that is one pass over the triangles with the kernel's best state: after COMMON(t),
// the variant's own statements (the bounds, `closer` and the blends).
#define ONE_PASS(name, ...)                                                            \
    __attribute__((noinline)) __m256i name(void) {                                     \
        LOADR                                                                          \
        BEST_INIT                                                                      \
        __m256i jv = _mm256_set1_epi32(-1);                                            \
        for (int j = 0; j < NT; j++) {                                                 \
            const float *t = pre + 12 * j;                                             \
            COMMON(t)                                                                  \
            __VA_ARGS__                                                                \
        }                                                                              \
        BEST_RETURN                                                                    \
    }

// V0: as in fast.rs
ONE_PASS(v0, BOUNDS CLOSER BLEND_TA INDEX(bi, closer))
// V5: bitwise select
ONE_PASS(v5, BOUNDS CLOSER
    bt = _mm256_xor_ps(bt, _mm256_and_ps(_mm256_xor_ps(bt, tt), closer));
    ba = _mm256_xor_ps(ba, _mm256_and_ps(_mm256_xor_ps(ba, a), closer));
    jv = _mm256_sub_epi32(jv, _mm256_set1_epi32(-1));
    bi = _mm256_xor_ps(bi, _mm256_and_ps(_mm256_xor_ps(bi, _mm256_castsi256_ps(jv)), closer));)
// V6: sign of diff as the mask
ONE_PASS(v6, BOUNDS
    __m256 diff = _mm256_fmsub_ps(tt, ba, _mm256_mul_ps(bt, a));
    __m256 closer = _mm256_and_ps(ok, diff);
    BLEND_TA INDEX(bi, closer))
// V7: only t and index blended by blendv, a by select
ONE_PASS(v7, BOUNDS CLOSER
    bt = _mm256_blendv_ps(bt, tt, closer);
    ba = _mm256_xor_ps(ba, _mm256_and_ps(_mm256_xor_ps(ba, a), closer));
    INDEX(bi, closer))
// V1: closer by two products compared (shorter chain)
ONE_PASS(v1, BOUNDS
    __m256 closer = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_mul_ps(tt, ba), _mm256_mul_ps(bt, a), _CMP_LT_OQ));
    BLEND_TA INDEX(bi, closer))
// V2: V0 with e = a*eps shared: min >= -e, u+v <= a + e
ONE_PASS(v2,
    __m256 e = _mm256_mul_ps(a, epsv);
    __m256 ok = _mm256_cmp_ps(a, inf, _CMP_LT_OQ);
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_min_ps(u, v), _mm256_xor_ps(e, sign), _CMP_GE_OQ));
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_sub_ps(_mm256_add_ps(u, v), a), e, _CMP_LE_OQ));
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(tt, _mm256_mul_ps(tmin, a), _CMP_GE_OQ));
    CLOSER BLEND_TA INDEX(bi, closer))
// V3: V0 with two best states (even, odd triangles): triangle `jj` into state (bt, ba, bi).
#define HALF(jj, bt, ba, bi)                                                           \
    {                                                                                  \
        const float *t = pre + 12 * (jj);                                              \
        COMMON(t)                                                                      \
        BOUNDS                                                                         \
        __m256 diff = _mm256_fmsub_ps(tt, ba, _mm256_mul_ps(bt, a));                   \
        __m256 closer = _mm256_and_ps(ok, _mm256_cmp_ps(diff, zero, _CMP_LT_OQ));      \
        bt = _mm256_blendv_ps(bt, tt, closer);                                         \
        ba = _mm256_blendv_ps(ba, a, closer);                                          \
        INDEX(bi, closer)                                                              \
    }
__attribute__((noinline)) __m256i v3(void) {
    LOADR
    __m256 bt0 = _mm256_set1_ps(1e30f), ba0 = _mm256_set1_ps(1.0f), bi0 = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
    __m256 bt1 = bt0, ba1 = ba0, bi1 = bi0;
    __m256i jv = _mm256_set1_epi32(-1);
    for (int j = 0; j < NT; j += 2) {
        HALF(j, bt0, ba0, bi0)
        HALF(j + 1, bt1, ba1, bi1)
    }
    return _mm256_castps_si256(_mm256_add_ps(_mm256_add_ps(bi0, bi1), _mm256_add_ps(_mm256_add_ps(bt0, ba0), _mm256_add_ps(bt1, ba1))));
}
// V4: no closer test at all (lower bound: the common part + ok only)
__attribute__((noinline)) __m256i v4(void) {
    LOADR
    __m256 acc = zero;
    for (int j = 0; j < NT; j++) {
        const float *t = pre + 12 * j;
        COMMON(t)
        BOUNDS
        acc = _mm256_or_ps(acc, ok);
    }
    return _mm256_castps_si256(acc);
}

// V9: pass 1 finds the candidates (any lane ok), compacting (T, |den|, j) branch-free; pass 2
// runs the closer test over the candidates only, in triangle order.
static float ct[NT * 8] __attribute__((aligned(64))), ca[NT * 8] __attribute__((aligned(64)));
static int cj[NT + 1];
static long n9;
__attribute__((noinline)) __m256i v9(void) {
    LOADR
    const __m256 nan = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
    n9 = 0; long n = 0;
    for (int j = 0; j < NT; j++) {
        const float *t = pre + 12 * j;
        COMMON(t)
        BOUNDS
        _mm256_store_ps(ct + 8 * n, _mm256_or_ps(tt, _mm256_andnot_ps(ok, nan)));
        _mm256_store_ps(ca + 8 * n, a);
        cj[n] = j;
        n += _mm256_movemask_ps(ok) != 0;
    }
    n9 = n;
    BEST_INIT
    for (long k = 0; k < n; k++) {
        __m256 tt = _mm256_load_ps(ct + 8 * k), a = _mm256_load_ps(ca + 8 * k);
        __m256 diff = _mm256_fmsub_ps(tt, ba, _mm256_mul_ps(bt, a));
        __m256 closer = _mm256_cmp_ps(diff, zero, _CMP_LT_OQ);
        BLEND_TA
        bi = _mm256_blendv_ps(bi, _mm256_castsi256_ps(_mm256_set1_epi32(cj[k])), closer);
    }
    BEST_RETURN
}

// V10: pass 1 stores each triangle's ok mask (a byte); pass 2 repeats the whole test for the
// triangles some lane passed, in order, and keeps the closest.
static unsigned char cm[NT];
__attribute__((noinline)) __m256i v10(void) {
    LOADR
    for (int j = 0; j < NT; j++) {
        const float *t = pre + 12 * j;
        COMMON(t)
        BOUNDS
        cm[j] = _mm256_movemask_ps(ok);
    }
    BEST_INIT
    for (int j = 0; j < NT; j++) {
        if (!cm[j]) continue;
        const float *t = pre + 12 * j;
        COMMON(t)
        BOUNDS
        CLOSER
        BLEND_TA
        bi = _mm256_blendv_ps(bi, _mm256_castsi256_ps(_mm256_set1_epi32(j)), closer);
    }
    BEST_RETURN
}

// V11: software-pipelined: the numerators of triangle j+1 computed beside the tests of j.
#define FRONT(t, U, V, TT, A)                                                          \
    {                                                                                  \
        COMMON(t)                                                                      \
        U = u; V = v; TT = tt; A = a;                                                  \
    }
__attribute__((noinline)) __m256i v11(void) {
    LOADR
    BEST_INIT
    __m256i jv = _mm256_set1_epi32(-1);
    __m256 pu, pv, pt, pa;
    FRONT(pre, pu, pv, pt, pa)
    for (int j = 0; j < NT; j++) {
        __m256 u = pu, v = pv, tt = pt, a = pa;
        const float *tn1 = pre + 12 * (j + 1 < NT ? j + 1 : j);
        FRONT(tn1, pu, pv, pt, pa)
        BOUNDS
        CLOSER
        BLEND_TA
        INDEX(bi, closer)
    }
    BEST_RETURN
}
typedef __m256i (*fn)(void);
int main(int argc, char **argv) {
    srand(1);
    float sc = argc > 1 ? atof(argv[1]) : 1.0f;
    for (int j = 0; j < NT; j++) {
        float p[9];
        for (int i = 0; i < 3; i++) p[i] = (float)rand() / RAND_MAX - 0.5f;
        for (int i = 3; i < 9; i++) p[i] = p[i % 3] + sc * ((float)rand() / RAND_MAX - 0.5f);
        float e1[3] = {p[3] - p[0], p[4] - p[1], p[5] - p[2]}, e2[3] = {p[6] - p[0], p[7] - p[1], p[8] - p[2]};
        float *q = pre + 12 * j;
        q[0] = p[0]; q[1] = p[1]; q[2] = p[2];
        for (int i = 0; i < 3; i++) { q[3 + i] = e1[i]; q[6 + i] = -e2[i]; }
        q[9] = e1[1] * e2[2] - e1[2] * e2[1]; q[10] = e1[2] * e2[0] - e1[0] * e2[2]; q[11] = e1[0] * e2[1] - e1[1] * e2[0];
    }
    for (int i = 0; i < 8; i++) { ray[i] = 0; ray[8 + i] = 0; ray[16 + i] = -3; ray[48 + i] = 0; }
    for (int i = 0; i < 8; i++) { ray[24 + i] = 0.1f * ((float)rand() / RAND_MAX - 0.5f); ray[32 + i] = 0.1f * ((float)rand() / RAND_MAX - 0.5f); ray[40 + i] = 1; }
    fn f[] = {v0, v1, v2, v3, v4, v5, v6, v7, v9, v10, v11};
    const char *nm[] = {"v0 the kernel", "v1 products compared", "v2 shared eps |den|", "v3 two best states", "v4 no closer test", "v5 xor selects", "v6 sign as mask", "v7 one xor select", "v9 compacted pass", "v10 masks, redo", "v11 sw pipelined"};
    double best[11];
    for (int k = 0; k < 11; k++) best[k] = 1e30;
    volatile int sink = 0;
    for (int rep = 0; rep < 400; rep++)
        for (int k = 0; k < 11; k++) {
            uint64_t t0 = __rdtsc();
            __m256i r = f[k]();
            uint64_t t1 = __rdtsc();
            sink += _mm256_extract_epi32(r, 0);
            double c = (double)(t1 - t0) / NT;
            if (c < best[k]) best[k] = c;
        }
    v9();
    printf("triangles some lane passes: %ld of %d\n", n9, NT);
    for (int k = 0; k < 11; k++) printf("%-22s %.2f ticks per triangle (8 tests)\n", nm[k], best[k]);
    return 0;
}
