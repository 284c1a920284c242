#!/usr/bin/env bash
# Real scenes through `coray import` and a first render: import time and peak memory, load
# time, render time and peak memory, and the triangle and instance counts against a counter
# that shares no code with coray (benches/count_pbrt.py, a pbrt-v4 reader of its own;
# benches/count_gltf.py, which reads the glTF JSON's accessor counts and node graph itself).
#
# The scenes are not fetched here (their repositories are large and none is ours to commit):
# pass their entry files. docs/benchmarks.md ("Real scenes") names the ones it reports on and
# where they come from.
#
# usage: benches/real-scenes.sh [--out DIR] SCENE.{pbrt,pbrt.gz,gltf,glb}...
set -euo pipefail
cd "$(dirname "$0")/.."
out=out/real-scenes
if [ "${1:-}" = --out ]; then
    out=$2
    shift 2
fi
[ $# -gt 0 ] || { sed -n 2,11p "$0" | sed 's/^# \{0,1\}//'; exit 2; }
cargo build --release --quiet
python3 -c 'import numpy' 2>/dev/null || pip install --quiet numpy
mkdir -p "$out"
coray=target/release/coray
field() { grep -m1 "^$1" /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//'; }
simd=$(grep -qw avx512f /proc/cpuinfo && echo AVX-512 || (grep -qw avx2 /proc/cpuinfo && echo AVX2 || echo "no AVX2"))
echo "cpu: $(field 'model name') (family $(field 'cpu family'), model $(field 'model[[:space:]]*:' || true)), $simd, $(nproc) threads; $(date -u +%F)"
echo
echo "| scene | triangles (coray / counter) | instances (coray / counter) | instanced triangles | import s | import peak MiB | load s | render | render s | render peak MiB |"
echo "|---|---|---|---|---|---|---|---|---|---|"
status=0
for scene in "$@"; do
    base=$(basename "$scene")
    name=${base%%.*}
    dir=$out/$name
    rm -rf "$dir"
    /usr/bin/time -f '%e %M' -o "$dir.import.time" "$coray" import "$scene" -o "$dir" 2>"$dir.import.log" \
        || { echo "$scene: import failed (see $dir.import.log)" >&2; status=1; continue; }
    read -r import_s import_kb <"$dir.import.time"
    summary=$(grep '^imported ' "$dir.import.log")
    tris=$(sed -E 's/.*\(([0-9]+) triangles\).*/\1/' <<<"$summary")
    insts=$(sed -E 's/.*triangles\), ([0-9]+) instances.*/\1/' <<<"$summary")
    case "$base" in
        *.gltf | *.glb)
            python3 benches/count_gltf.py "$scene" --json >"$dir.count.json"
            want=$(python3 -c 'import json,sys; c=json.load(open(sys.argv[1])); print(c["distinct_triangles_used_meshes"], c["instances"], c["instanced_triangles_total"])' "$dir.count.json")
            ;;
        *)
            python3 benches/count_pbrt.py "$scene" --json >"$dir.count.json"
            # Shapes outside object definitions are one more instance (coray's object "world").
            want=$(python3 -c 'import json,sys; c=json.load(open(sys.argv[1])); print(c["distinct_triangles"], c["instances"] + (c["non_instanced_triangles"] > 0), c["instanced_triangles_total"])' "$dir.count.json")
            ;;
    esac
    read -r want_tris want_insts want_total <<<"$want"
    if [ "$tris" != "$want_tris" ] || [ "$insts" != "$want_insts" ]; then
        echo "$scene: coray imported $tris triangles and $insts instances, the counter says $want_tris and $want_insts" >&2
        status=1
    fi
    stem=${base%.gz}
    stem=${stem%.*}
    /usr/bin/time -f '%e %M' -o "$dir.render.time" "$coray" render -s "$dir/$stem.scene" -v "$dir/$stem.view" \
        -o "$dir/$stem.png" 2>"$dir.render.log" \
        || { echo "$scene: render failed (see $dir.render.log)" >&2; status=1; continue; }
    read -r _ render_kb <"$dir.render.time"
    load_s=$(sed -nE 's/^loaded .* in ([0-9.]+) s .*/\1/p' "$dir.render.log")
    what=$(sed -nE 's/^rendered ([0-9]+x[0-9]+ at [0-9]+ spp) in ([0-9.]+) s.*/\1/p' "$dir.render.log")
    render_s=$(sed -nE 's/^rendered .* in ([0-9.]+) s on.*/\1/p' "$dir.render.log")
    printf '| %s | %s / %s | %s / %s | %s | %s | %d | %s | %s | %s | %d |\n' "$base" "$tris" "$want_tris" \
        "$insts" "$want_insts" "$want_total" "$import_s" $((import_kb / 1024)) "$load_s" "$what" "$render_s" \
        $((render_kb / 1024))
done
echo
echo "images: $out/*/*.png"
exit $status
