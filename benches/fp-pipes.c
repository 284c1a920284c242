// Which of the processor's vector pipes an instruction uses, measured beside the FMAs that the
// batch kernel is made of: each line times 16 independent 256-bit FMAs per iteration plus the
// named extra instructions, in rdtsc ticks per iteration (16 FMAs alone take 8 cycles on two
// FMA pipes; an extra that shares their pipes adds time, one that does not adds none).
//
//   gcc -O2 -mavx2 -mfma benches/fp-pipes.c -o /tmp/fp-pipes
//   for i in $(seq 15); do /tmp/fp-pipes; done | sort -k1,1 -k2,2n | awk '!s[$1]++'   # minimum per line
#include <stdint.h>
#include <stdio.h>
#include <x86intrin.h>

static float mem[64] __attribute__((aligned(64)));
#define F1 "vfmadd231ps %%ymm14,%%ymm15,%%ymm"
#define FMA16                                                                              \
    F1 "0\n" F1 "1\n" F1 "2\n" F1 "3\n" F1 "4\n" F1 "5\n" F1 "6\n" F1 "7\n" F1 "0\n" F1 "1\n" \
    F1 "2\n" F1 "3\n" F1 "4\n" F1 "5\n" F1 "6\n" F1 "7\n"
#define X8(i) i i i i i i i i
#define X16(a, b) X8(a b)
#define ADD16 X16("vaddps %%ymm10,%%ymm11,%%ymm8\n", "vaddps %%ymm10,%%ymm11,%%ymm9\n")
#define T(name, extra)                                                                     \
    {                                                                                      \
        uint64_t t0 = __rdtsc();                                                           \
        for (long n = 0; n < N; n++) asm volatile(FMA16 extra ::"r"(mem) : "memory");      \
        printf("%-22s %.2f\n", name, (double)(__rdtsc() - t0) / N);                        \
    }

int main(void) {
    const long N = 5000000;
    T("fma16", "")
    T("+16_broadcast", X16("vbroadcastss 4(%0),%%ymm12\n", "vbroadcastss 8(%0),%%ymm13\n"))
    T("+16_cmp", X16("vcmpltps %%ymm10,%%ymm11,%%ymm12\n", "vcmpltps %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_blendv", X16("vblendvps %%ymm12,%%ymm10,%%ymm11,%%ymm8\n", "vblendvps %%ymm12,%%ymm10,%%ymm11,%%ymm9\n"))
    T("+16_and", X16("vandps %%ymm10,%%ymm11,%%ymm12\n", "vandps %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_min", X16("vminps %%ymm10,%%ymm11,%%ymm12\n", "vminps %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_add", ADD16)
    T("+16_add+16_broadcast", ADD16 X16("vbroadcastss 4(%0),%%ymm12\n", "vbroadcastss 8(%0),%%ymm13\n"))
    T("+16_add+16_cmp", ADD16 X16("vcmpltps %%ymm10,%%ymm11,%%ymm12\n", "vcmpltps %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_add+16_min", ADD16 X16("vminps %%ymm10,%%ymm11,%%ymm12\n", "vminps %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_add+16_and", ADD16 X16("vandps %%ymm10,%%ymm11,%%ymm12\n", "vandps %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_add+16_psubd", ADD16 X16("vpsubd %%ymm10,%%ymm11,%%ymm12\n", "vpsubd %%ymm10,%%ymm11,%%ymm13\n"))
    T("+16_add+16_memsub", ADD16 X16("vsubps 32(%0),%%ymm11,%%ymm12\n", "vsubps 64(%0),%%ymm11,%%ymm13\n"))
    T("+32_broadcast", X16("vbroadcastss 4(%0),%%ymm12\n vbroadcastss 8(%0),%%ymm13\n", "vbroadcastss 12(%0),%%ymm8\n vbroadcastss 16(%0),%%ymm9\n"))
    return 0;
}
