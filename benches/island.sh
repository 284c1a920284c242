#!/usr/bin/env bash
# The island at scale (`coray gen island`): how long generating it takes, then `coray render`
# at its view (800x600, 16 spp) with the memory table, its peak resident memory, time to the
# first tile and the whole render; then the same render under a memory limit of half the size
# of the scene's mapped files (a cgroup v1 memory controller, which needs root; skipped
# otherwise), with its time and the image compared byte for byte.
#
#   benches/island.sh [--scale F] [--dir DIR] [--limit-share 0.5] [--no-limit] [--indexed]
#
# --indexed: the mesh BVHs with indexed leaves (`coray gen island --indexed`, or `coray bvh
# --indexed` on a scene generated without). The scene stays in DIR (default out/island-F, or
# out/island-F-indexed) for reruns; delete it to generate again.
set -euo pipefail
cd "$(dirname "$0")/.."
scale=1 dir= share=0.5 limit=1 indexed=
while [ $# -gt 0 ]; do
    case "$1" in
        --scale) scale=$2; shift 2 ;;
        --dir) dir=$2; shift 2 ;;
        --limit-share) share=$2; shift 2 ;;
        --no-limit) limit=0; shift ;;
        --indexed) indexed=--indexed; shift ;;
        *) echo "unknown argument $1" >&2; exit 2 ;;
    esac
done
dir=${dir:-out/island-$scale${indexed:+-indexed}}
mkdir -p out
cargo build --release --locked -q -p coray
coray=$PWD/target/release/coray
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores, $(free -g | awk '/Mem:/{print $2}') GiB"
peak() { grep -o 'Maximum resident set size (kbytes): [0-9]*' "$1" | awk '{printf "%.0f MB", $NF/1024}'; }
if [ ! -f "$dir/island.scene" ]; then
    /usr/bin/time -v "$coray" gen island -o "$dir" --scale "$scale" $indexed 2> out/island-gen.log
    echo "gen: $(grep '^wrote' out/island-gen.log); peak $(peak out/island-gen.log)"
fi
# A folder from an earlier build may hold an instance BVH this build refuses (then rebuilt at
# every load): store it anew where it does not fit (a no-op where it does).
"$coray" bvh $indexed "$dir/island.scene" > /dev/null
echo "files: $(du -sh "$dir" | cut -f1) in $dir"
/usr/bin/time -v "$coray" render -s "$dir/island.scene" -v "$dir/island.view" -o "$dir/render.hdfb" --memory \
    > out/island-render.log 2>&1
echo "render: $(grep '^loaded' out/island-render.log)"
echo "  $(grep '^rendered' out/island-render.log); peak $(peak out/island-render.log)"
sed -n '/^memory of the scene/,/^per distinct/p' out/island-render.log
"$coray" fbconv "$dir/render.hdfb" "$dir/island.png"
if [ "$limit" = 1 ]; then
    cg=/sys/fs/cgroup/memory/coray-island
    if [ "$(id -u)" != 0 ] || [ ! -d /sys/fs/cgroup/memory ]; then
        echo "memory limit: skipped (needs root and the cgroup v1 memory controller)"
        exit 0
    fi
    # The mapped files: blobs, stored BVHs, the instance table and its stored BVH.
    mapped=$(du -cb "$dir"/*.blob "$dir"/*.bvh "$dir"/*.instances "$dir"/*.ibvh | tail -1 | cut -f1)
    bytes=$(python3 -c "print(int($mapped * $share))")
    mkdir -p "$cg"
    echo 0 > "$cg/memory.swappiness" 2>/dev/null || true
    echo "$bytes" > "$cg/memory.limit_in_bytes"
    sync
    echo 3 > /proc/sys/vm/drop_caches || true
    sh -c "echo \$\$ > $cg/cgroup.procs; exec /usr/bin/time -v $coray render -s $dir/island.scene -v $dir/island.view -o $dir/limited.hdfb" \
        > out/island-limited.log 2>&1
    echo "limited to $((bytes / 1000000)) MB ($share of $((mapped / 1000000)) MB mapped):"
    echo "  $(grep '^rendered' out/island-limited.log); peak $(peak out/island-limited.log)"
    echo "  cgroup peak $(($(cat "$cg/memory.max_usage_in_bytes") / 1000000)) MB, failcnt $(cat "$cg/memory.failcnt")"
    if cmp -s "$dir/render.hdfb" "$dir/limited.hdfb"; then echo "  same image"; else echo "  IMAGE DIFFERS"; fi
    rmdir "$cg" 2>/dev/null || true
fi
