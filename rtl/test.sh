#!/usr/bin/env bash
# The RTL unit tests under Verilator: the floating-point units against the host's f32, and the
# Moller-Trumbore pipeline against the scalar reference. Builds into out/rtl/.
# Usage: rtl/test.sh [vectors]
set -euo pipefail
cd "$(dirname "$0")"
here=$(pwd)
n=${1:-2000000}
# FTZ=1: the flush-to-zero variant (CORAY_FTZ), against the host in DAZ + FTZ mode.
variant=; defs=()
if [ "${FTZ:-0}" = 1 ]; then variant=_ftz; defs=(+define+CORAY_FTZ -CFLAGS -DCORAY_FTZ); fi
# NARROW=1: the reduced-precision variant (CORAY_NARROW, FRAC fraction bits, default 17), against
# the model in tb/narrow.h.
if [ "${NARROW:-0}" = 1 ]; then
    frac=${FRAC:-17}
    variant=_narrow$frac; defs=(+define+CORAY_NARROW +define+CORAY_FRAC=$frac -CFLAGS "-DCORAY_NARROW -DCORAY_FTZ -DCORAY_FRAC=$frac")
fi
# INREG=1: every floating-point unit registers its operands first (CORAY_FP_INREG).
if [ "${INREG:-0}" = 1 ]; then variant=${variant}_inreg; defs+=(+define+CORAY_FP_INREG); fi
command -v verilator >/dev/null || { echo "rtl/test.sh: verilator not found (Debian: apt-get install verilator)" >&2; exit 1; }
out=$here/../out/rtl
mkdir -p "$out"
# A second elaboration of every RTL file by Icarus Verilog: Verilator 5.006 and Yosys both
# accept a net declared twice in one module (and then drive the wrong one); Icarus refuses it.
if command -v iverilog >/dev/null; then
    for d in "" -DCORAY_FTZ -DCORAY_MUL_DSP4 -DCORAY_FP_INREG -DCORAY_NARROW; do
        iverilog -g2005 $d -I"$here" -o /dev/null "$here"/coray_fp.v "$here"/coray_mt.v "$here"/coray_core.v \
            "$here"/synth/coray_synth_top.v "$here"/synth/coray_mt_top.v "$here"/synth/coray_units_top.v "$here"/tb/fp_tb_top.v \
            || { echo "rtl/test.sh: Icarus Verilog refuses the design (${d:-IEEE})" >&2; exit 1; }
    done
    echo "iverilog: the design elaborates (IEEE, FTZ, DSP4, INREG, NARROW)"
else
    echo "iverilog not found (Debian: apt-get install iverilog): second elaboration skipped"
fi
build() { # top, testbench, sources... (env: TAG names the build, GEN adds -G parameters)
    local top=$1 tb=$2
    shift 2
    local name=$top$variant${TAG:-}
    verilator --cc --exe --build -j 2 -O3 -Wall -Wno-DECLFILENAME -Wno-UNUSEDSIGNAL -Wno-UNUSEDPARAM \
        -I$here --top-module "$top" -Mdir "$out/obj_$name" -CFLAGS "-O2 -ffp-contract=off -I$(pwd)/tb" \
        ${GEN:-} "${defs[@]}" "${@/#/$here/}" "$here/$tb" -o "$top" >"$out/build_$name.log" 2>&1 \
        || { cat "$out/build_$name.log" >&2; exit 1; }
}
build fp_tb_top tb/fp_tb.cpp coray_fp.v tb/fp_tb_top.v
"$out/obj_fp_tb_top$variant/fp_tb_top" "$n" 0x1234567
echo
build coray_mt tb/mt_tb.cpp coray_fp.v coray_mt.v
"$out/obj_coray_mt$variant/coray_mt" "$((n / 4))" 0x89abcdef
echo
# The narrow multiplier as synthesis builds it (SYNTHESIS defined: the ECP5 DSP block
# instantiated with its own registers), against a model of the block in that mode.
if [ "${NARROW:-0}" = 1 ]; then
    defs+=(+define+SYNTHESIS)
    TAG=_dsp build fp_tb_top tb/fp_tb.cpp coray_fp.v tb/fp_tb_top.v tb/mult18x18d.v
    echo -n "the DSP block instance: "
    "$out/obj_fp_tb_top${variant}_dsp/fp_tb_top" "$((n / 4))" 0x7654321 | tail -1
fi
# The pipeline with half its multipliers making the mantissa product from three DSP blocks (not
# in the narrow variant, whose products are one block each).
[ "${NARROW:-0}" = 1 ] && exit 0
TAG=_mul3 GEN=-GMUL3=14 build coray_mt tb/mt_tb.cpp coray_fp.v coray_mt.v
echo -n "MUL3=14: "
"$out/obj_coray_mt${variant}_mul3/coray_mt" "$((n / 20))" 0x2468ace1
