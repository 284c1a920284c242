#!/usr/bin/env bash
# Every test of coray: the Rust workspace (cargo test), the FPGA design where Verilator is
# installed (rtl/test.sh and the simulated co-processor, both precisions), and the Python
# package, built with maturin into a virtual environment under out/ and tested with pytest
# against the `coray` command. `.ci/run` runs this after its lints.
set -euo pipefail
cd "$(dirname "$0")"
step() {
    echo "== $(date +%H:%M:%S) $*" >&2
}
step cargo test
cargo test --workspace --locked
# The RTL: floating-point units and the Moller-Trumbore pipeline against the host's f32, then
# the whole core (random tasks, refusals, cycles) and an rtl-sim render against the CPU; then
# the same for the reduced-precision variant.
if command -v verilator >/dev/null; then
    step rtl/test.sh
    rtl/test.sh
    step FTZ=1 rtl/test.sh
    FTZ=1 rtl/test.sh 500000
    step coray-rtl sim tests
    cargo test --locked -p coray-rtl --features sim
    step rtl-sim render test
    cargo test --locked -p coray --features rtl-sim --test rtl_sim
    # The reduced-precision variant: its units and pipeline against the model in rtl/tb/narrow.h,
    # the core against the CPU's narrow kernel, a render against --backend cpu-narrow.
    step NARROW=1 rtl/test.sh
    NARROW=1 rtl/test.sh 500000
    step narrow coray-rtl sim tests and rtl-sim render
    CORAY_RTL_NARROW=1 cargo test --locked -p coray-rtl --features sim
    CORAY_RTL_NARROW=1 cargo test --locked -p coray --features rtl-sim --test rtl_sim
else
    echo "warning: verilator not found: RTL tests skipped" >&2
fi
# The Python package: `pip install .` (maturin builds crates/python in release) into a virtual
# environment kept in out/, then pytest against the `coray` command that cargo test built.
step python package
python=${PYTHON:-python3}
venv=out/test-venv
if [ ! -x "$venv/bin/python" ]; then
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --upgrade ".[test]" rtree
step pytest
CORAY_BIN="${CARGO_TARGET_DIR:-$PWD/target}/debug/coray" "$venv/bin/python" -m pytest -q python/tests
# The package's docstring examples, on the installed package.
"$venv/bin/python" -c 'import doctest, sys, coray, coray.distributed; sys.exit(doctest.testmod(coray).failed + doctest.testmod(coray.distributed).failed)'

step done
