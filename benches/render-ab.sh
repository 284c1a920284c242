#!/usr/bin/env bash
# Whole renders side by side: each configuration in turn, N rounds, then the medians of wall,
# user and system time and of the page faults per configuration (`/usr/bin/time`), and the
# sorted wall times. How docs/benchmarks.md compares the deferred tracer with the direct one.
#
#   benches/render-ab.sh N SCENE VIEW "LABEL:BINARY ARGS..." ...
#   benches/render-ab.sh 11 out/colony4/colony.scene out/colony4/colony.view \
#       "deferred:target/release/coray --deferred" "direct:target/release/coray --accel grid"
#
# Each configuration's last image is left in /tmp/render-ab-LABEL.hdfb (compare them with cmp).
set -euo pipefail
n=${1:?usage: benches/render-ab.sh N SCENE VIEW "LABEL:BINARY ARGS..." ...}
scene=${2:?scene}
view=${3:?view}
shift 3
t=$(mktemp)
declare -A res
for _ in $(seq "$n"); do
    for spec in "$@"; do
        lab=${spec%%:*}; rest=${spec#*:}; bin=${rest%% *}; args=${rest#"$bin"}
        # shellcheck disable=SC2086
        /usr/bin/time -o "$t" -f "%e %U %S %R" "$bin" render -s "$scene" -v "$view" $args \
            -o "/tmp/render-ab-$lab.hdfb" >/dev/null 2>&1
        res[$lab]+="$(tail -1 "$t");"
    done
done
rm -f "$t"
for spec in "$@"; do
    lab=${spec%%:*}
    echo "${res[$lab]}" | tr ';' '\n' | grep . | LAB=$lab python3 -c '
import os, statistics as st, sys
rows = [list(map(float, l.split())) for l in sys.stdin]
m = [st.median(c) for c in zip(*rows)]
walls = sorted(r[0] for r in rows)
lab = os.environ["LAB"]
print(f"{lab}: wall {m[0]:.3f} s, user {m[1]:.2f} s, sys {m[2]:.2f} s, page faults {m[3]:.0f} (medians of {len(rows)}; walls {walls})")'
done
