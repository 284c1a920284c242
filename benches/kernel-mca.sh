#!/usr/bin/env bash
# The batch kernel's inner loop under LLVM's machine-code analyser: how many cycles per
# iteration (sixteen ray-triangle tests for the AVX-512 kernels, eight for AVX2) the processor
# model needs at best, and which execution ports bound it. `coray bench kernel` measures what
# the kernel reaches; this says what it could reach, as a fraction of the FMA peak counted the
# same way (46 flops per test for the exact kernels, 39 for the fast one, which is also given
# in the exact kernel's 46; an FMA counts as 2; a 512-bit FMA peak of 64 flops per cycle on two
# FMA ports).
#
#   benches/kernel-mca.sh [BINARY] [MCPU] [PEAK]
#       defaults: target/release/coray, skylake-avx512, 64 (the FMA peak in flops per cycle: 64
#       for two 512-bit FMA ports, 32 for two 256-bit ones, as on an AVX2-only processor)
#
# Mind the model: LLVM's znver3 puts each 256-bit FMA on both of Zen 3's FMA pipes (one per
# cycle, where the processor starts two), so its cycle counts for FMA-heavy loops are high.
#
# Needs objdump (binutils) and llvm-mca (Debian's `llvm` package; installed here if missing and
# apt-get is available). The loop is found, in each kernel function of the binary's
# disassembly, as the backward branch whose body holds the most vector multiply-adds; its
# instructions go to llvm-mca as one block.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/coray}
mcpu=${2:-skylake-avx512}
peak=${3:-64}
[ -x "$bin" ] || { echo "no binary at $bin: run cargo build --release first" >&2; exit 1; }
if ! command -v llvm-mca >/dev/null; then
    if command -v apt-get >/dev/null; then
        apt-get install -y -qq llvm >/dev/null
    fi
    command -v llvm-mca >/dev/null || { echo "llvm-mca not found (Debian: apt-get install llvm)" >&2; exit 1; }
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
objdump -d --no-show-raw-insn -M att "$bin" >"$tmp/all.s"
# One entry per compiled instance (a kernel generic over its program compiles once for each).
awk '/^[0-9a-f]+ <.*>:$/ { p = index($0, "kernel3x868bundle16") || index($0, "kernel3x867bundle8") || index($0, "4fast3x868bundle16") || index($0, "4fast3x867bundle8") } p' \
    "$tmp/all.s" >"$tmp/fns.s"
python3 - "$tmp/fns.s" "$tmp" <<'PY'
import re, sys
fns, cur = [], None
for line in open(sys.argv[1]).read().splitlines():
    m = re.match(r'^([0-9a-f]+) <(.*)>:$', line)
    if m:
        cur = (m.group(2), [])
        fns.append(cur)
        continue
    m = re.match(r'\s+([0-9a-f]+):\s+(.*)', line)
    if m and cur:
        cur[1].append((int(m.group(1), 16), m.group(2).split('#')[0].strip()))
for k, (name, ins) in enumerate(fns):
    # The loop over triangles: of the backward branches, the one whose body holds the most
    # vector multiply-adds (the answers' loop after it is scalar), the shorter on a tie.
    best, score = None, None
    for a, t in ins:
        m = re.match(r'j\w+\s+([0-9a-f]+)', t)
        if m:
            target = int(m.group(1), 16)
            if target < a:
                fmas = sum(1 for b, u in ins if target <= b <= a and u.startswith('vf') and ('%ymm' in u or '%zmm' in u))
                key = (fmas, -(a - target))
                if score is None or key > score:
                    best, score = (target, a), key
    if best is None:
        continue
    body = []
    for a, t in ins:
        if best[0] <= a <= best[1]:
            t = re.sub(r'<[^>]*>', '', t).strip()
            # llvm-mca needs no targets: every branch is modelled as not taken but the last.
            body.append('jne 0' if t.startswith('j') else t)
    fast = 'fast3x86' in name
    kind = ('fast' if fast else 'bundle') + ('16' if 'bundle16' in name else '8')
    open(f'{sys.argv[2]}/loop{k}.s', 'w').write('\n'.join(body) + '\n')
    open(f'{sys.argv[2]}/loop{k}.name', 'w').write(f'{kind} {name}\n')
PY
for f in "$tmp"/loop*.s; do
    read -r sym name <"${f%.s}.name"
    lanes=16
    case $sym in *8) lanes=8 ;; esac
    if ! llvm-mca -mcpu="$mcpu" -iterations=500 "$f" >"$tmp/mca.txt" 2>/dev/null; then
        echo "$sym (${name: -20}): llvm-mca cannot model it on $mcpu (an instruction set it lacks, e.g. AVX-512 on znver3)"
        continue
    fi
    python3 - "$tmp/mca.txt" "$sym" "$lanes" "$(wc -l <"$f")" "$mcpu" "$name" "$peak" <<'PY'
import re, sys
text, sym, lanes, n, mcpu, name = open(sys.argv[1]).read(), sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5], sys.argv[6]
peak = float(sys.argv[7])
it = int(re.search(r'Iterations:\s+(\d+)', text).group(1))
cycles = int(re.search(r'Total Cycles:\s+(\d+)', text).group(1)) / it
flops = 39 if sym.startswith('fast') else 46
# Against the FMA peak in flops per cycle (PEAK), as `coray bench kernel` reports every level.
frac = lanes * flops / cycles / peak
extra = f"; {100 * frac * 46 / flops:.1f}% counting 46" if flops != 46 else ""
print(f"{sym} ({name[-20:]}): {n} instructions per iteration, {cycles:.1f} cycles per iteration on {mcpu} "
      f"({lanes} tests): at best {100 * frac:.1f}% of a {peak:g}-flop-per-cycle FMA peak ({flops} flops per test{extra})")
m = re.search(r'Resource pressure per iteration:\n(.*)\n(.*)\n', text)
names = re.findall(r'^\[([\d.]+)\]\s+- (\S+)', text, re.M)
if m and names:
    vals = m.group(2).split()
    busy = sorted(((float(v), names[i][1]) for i, v in enumerate(vals) if v != '-'), reverse=True)[:3]
    print("  busiest resources: " + ", ".join(f"{r} {v:.1f} cycles" for v, r in busy))
PY
done
