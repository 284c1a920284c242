#!/usr/bin/env bash
# The GPU benchmark, for a machine with an NVIDIA (or any Vulkan) GPU and its driver, run from
# the repository root with the bundle from benches/gpu-prepare.sh in .gpu-bundle. In under ten
# minutes it: installs the carried Vulkan loader, generates the scenes, checks the GPU
# co-processor's images (batch mode and device mode) against the CPU co-processor's, and prints
# tests per second through the protocol (transfers included) and rays per second per render. Output in $OUT (or out/gpu).
set -uo pipefail
B=${BUNDLE:-.gpu-bundle}
R=${OUT:-out/gpu}
mkdir -p "$R"
exec > >(tee "$R/gpu.log") 2>&1
if ! ldconfig -p | grep -q libvulkan.so.1; then
    for f in "$B"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
if [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ] && [ -z "${VK_DRIVER_FILES:-}" ]; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi
C="$B/coray"
SIZE=${SIZE:-1920x1080}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>/dev/null || true
echo "== scenes"
$C gen dragons -o "$R/dragons" --size "$SIZE" --multisample 1 2>&1 | tail -1
$C gen colony -o "$R/colony" --size "$SIZE" --multisample 1 2>&1 | tail -1
if [ -f "$B/dragon_vrip.ply.gz" ]; then
    mkdir -p "$R/dragon"
    gunzip -c "$B/dragon_vrip.ply.gz" > "$R/dragon/dragon_vrip.ply"
    $C meshconv "$R/dragon/dragon_vrip.ply" -o "$R/dragon/dragon.object" 2>&1 | tail -1
    cat > "$R/dragon/dragon.scene" <<'XML'
<scene><resource rel="object" id="d" source="dragon.object"/>
<instance rsrc="d"><transform type="translate" x="0.0" y="-0.12" z="0.0"/></instance>
<light><position x="0.5" y="0.8" z="1"/><color name="ambient" r="0.05" g="0.05" b="0.05"/><color name="diffuse" r="1" g="0.9" b="0.8"/></light>
</scene>
XML
    cat > "$R/dragon/dragon.view" <<'XML'
<view><buffer width="640" height="360"/><camera fov="40" near="0.01" multisample="1"><transform type="translate" x="0" y="0" z="-0.45"/></camera></view>
XML
fi
echo "== kernel: CPU levels and the GPU through the protocol"
$C bench kernel --runs 3 --backend gpu --json "$R/kernel.json"
for s in dragons colony dragon; do
    [ -f "$R/$s/$s.scene" ] || continue
    echo "== $s: deferred render, CPU co-processor against GPU co-processor"
    $C render --deferred --backend cpu -s "$R/$s/$s.scene" -v "$R/$s/$s.view" -o "$R/$s-cpu.hdfb" --profile
    $C render --deferred --backend gpu -s "$R/$s/$s.scene" -v "$R/$s/$s.view" -o "$R/$s-gpu.hdfb" --profile
    $C diff "$R/$s-cpu.hdfb" "$R/$s-gpu.hdfb" --max-differing 0.005
    echo "== $s: the GPU with every task carrying its triangles (protocol version 1) against held ones"
    $C render --deferred --backend gpu --triangles inline -s "$R/$s/$s.scene" -v "$R/$s/$s.view" -o "$R/$s-gpu-inline.hdfb"
    $C diff "$R/$s-gpu.hdfb" "$R/$s-gpu-inline.hdfb" --max-differing 0
    echo "== $s: device mode (camera rays, both grid tiers and shadow rays on the GPU)"
    $C render --backend gpu-wavefront -s "$R/$s/$s.scene" -v "$R/$s/$s.view" -o "$R/$s-wavefront.hdfb"
    $C diff "$R/$s-cpu.hdfb" "$R/$s-wavefront.hdfb" --max-differing 0.005
    $C stats --no-direct --backend gpu -s "$R/$s/$s.scene" -v "$R/$s/$s.view" --json "$R/$s-stats.json" | tail -8
done
echo "== done"
