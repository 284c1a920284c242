#!/usr/bin/env bash
# Paired renders: A and B in turn N times (the order alternating), and the median and quartiles
# of the per-pair wall-time ratios A/B. On a noisy machine a drift in speed hits both runs of a
# pair alike, so the ratio moves less than either time.
#
#   benches/render-pairs.sh N SCENE VIEW "BINARY ARGS..." "BINARY ARGS..."
#   benches/render-pairs.sh 15 out/colony4/colony.scene out/colony4/colony.view \
#       "target/release/coray --deferred" "target/release/coray --accel grid"
set -euo pipefail
n=${1:?usage: benches/render-pairs.sh N SCENE VIEW "A..." "B..."}
scene=${2:?scene}
view=${3:?view}
a=${4:?A}
b=${5:?B}
t=$(mktemp)
run() {
    local bin=${1%% *} args=${1#"${1%% *}"}
    # shellcheck disable=SC2086
    /usr/bin/time -o "$t" -f "%e" "$bin" render -s "$scene" -v "$view" $args -o "/tmp/render-pair-$2.hdfb" >/dev/null 2>&1
    tail -1 "$t"
}
for i in $(seq "$n"); do
    if (( i % 2 )); then ta=$(run "$a" A); tb=$(run "$b" B); else tb=$(run "$b" B); ta=$(run "$a" A); fi
    echo "$ta $tb"
done | python3 -c '
import statistics as st, sys
p = [tuple(map(float, l.split())) for l in sys.stdin if l.strip()]
r = sorted(x / y for x, y in p)
q = st.quantiles(r, n=4) if len(r) > 1 else [r[0]] * 3
print(f"A/B median {st.median(r):.3f} (quartiles {q[0]:.3f}, {q[2]:.3f}); A median {st.median(x for x, _ in p):.3f} s, B median {st.median(y for _, y in p):.3f} s; {len(p)} pairs")'
rm -f "$t"
