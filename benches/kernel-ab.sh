#!/usr/bin/env bash
# Two builds of coray side by side: `coray bench kernel` from each in turn, ROUNDS times, and the
# medians of tests per second and of the fraction of the FMA peak (each run measures the peak
# right before its kernel, so the fraction follows the shared machine's clock). On a noisy
# machine this is how a change to a kernel is judged: the same hour, alternating, medians.
#
#   benches/kernel-ab.sh OLD_BINARY NEW_BINARY [ROUNDS] [LEVEL] [extra bench args...]
#       defaults: 8 rounds, level fast-avx2; for example
#       benches/kernel-ab.sh out/coray-before target/release/coray 8 fast-avx512 --any-hit
set -euo pipefail
old=${1:?usage: benches/kernel-ab.sh OLD NEW [ROUNDS] [LEVEL] [bench args]}
new=${2:?usage: benches/kernel-ab.sh OLD NEW [ROUNDS] [LEVEL] [bench args]}
rounds=${3:-8}
level=${4:-fast-avx2}
shift $(($# < 4 ? $# : 4))
for b in "$old" "$new"; do
    [ -x "$b" ] || { echo "no binary at $b" >&2; exit 1; }
done
for _ in $(seq "$rounds"); do
    for b in "$old" "$new"; do
        printf '%s\t' "$b"
        "$b" bench kernel --level "$level" --runs 3 "$@" | grep -E '"threads":1[,}]' | grep "\"kernel\":\"$level\""
    done
done | python3 -c '
import json, statistics as st, sys
runs = {}
for line in sys.stdin:
    b, j = line.rstrip("\n").split("\t", 1)
    d = json.loads(j)
    runs.setdefault(b, []).append((d["tests_per_second"], d["fraction_of_fma_peak"], d.get("fraction_in_exact_flops", d["fraction_of_fma_peak"])))
base = None
for b, v in runs.items():
    rate = st.median(x[0] for x in v)
    base = base or rate
    print(f"{b}: median {rate / 1e6:.0f} M tests/s ({rate / base:.2f} times the first), "
          f"{100 * st.median(x[1] for x in v):.1f}% of the FMA peak in its own flops, "
          f"{100 * st.median(x[2] for x in v):.1f}% in 46-flop tests; {len(v)} rounds")
'
