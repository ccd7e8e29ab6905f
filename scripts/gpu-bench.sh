#!/usr/bin/env bash
# On a machine with a real GPU: build, list adapters, check GPU-vs-CPU equivalence, print the
# throughput table. One script so a short device session is used well:
#   scripts/gpu-bench.sh            # build here, test, bench (10^6 and 10^7 lanes)
#   APTRIAL_BIN=path/to/aptrial scripts/gpu-bench.sh   # no toolchain there: bench a prebuilt binary
# Output goes to stdout and, when $OUT is set, to $OUT/gpu-bench.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
log="${OUT:-/tmp}/gpu-bench.txt"
exec > >(tee "$log") 2>&1
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>/dev/null || true

bin="${APTRIAL_BIN:-}"
if [ -z "$bin" ]; then
    cargo build --release --quiet
    bin=target/release/aptrial
    # equivalence on this adapter (fails, not skips, without one)
    # (the integration tests are one binary, tests/suite: its gpu, shader, twins and pinned areas)
    APTRIAL_REQUIRE_GPU=1 cargo test --release --quiet --test suite -- gpu:: shader:: twins:: pinned::
fi
"$bin" adapters

# whole runs: sampling, upload, kernel, readback, metrics (scenario 2C, three cohorts)
"$bin" bench --backend gpu --lanes 333334 --repeat 3       # 10^6 lanes, histograms on (as run)
"$bin" bench --backend gpu --lanes 333334 --repeat 3 --no-plots --precision f32   # and off
# the histograms' cost on this GPU, f32: with plots (the bin pass, shared workgroup counters, the
# default on a GPU), with the atomic-free private rows, and counted by the host
"$bin" bench --backend gpu --lanes 333334 --repeat 3 --precision f32
"$bin" bench --backend gpu --lanes 333334 --repeat 3 --precision f32 --gpu-binning private
"$bin" bench --backend gpu --lanes 333334 --repeat 3 --precision f32 --gpu-binning host
"$bin" bench --backend gpu --lanes 3333334 --repeat 2 --precision f32   # 10^7 lanes
"$bin" bench --backend cpu --lanes 333334 --repeat 1       # the host's CPUs, same run
# the GPU result equals the CPU's on the shipped trials (time in range to 0.01 points)
for t in trials/scenario2c.toml trials/scenario2d.toml; do
    "$bin" run "$t" --backend gpu --precision f32 --quiet --out /tmp/gpu-bench-g >/dev/null
    "$bin" run "$t" --backend cpu --precision f32 --quiet --out /tmp/gpu-bench-c >/dev/null
    python3 - "$t" <<'PY' || true
import json, sys
g = json.load(open('/tmp/gpu-bench-g/summary.json')); c = json.load(open('/tmp/gpu-bench-c/summary.json'))
for a, b in zip(g['cohorts'], c['cohorts']):
    d = abs(a['metrics']['tir_pct']['mean'] - b['metrics']['tir_pct']['mean'])
    print(f"{sys.argv[1]} cohort {a['index']}: TIR gpu {a['metrics']['tir_pct']['mean']:.3f} cpu {b['metrics']['tir_pct']['mean']:.3f} diff {d:.2e}")
PY
done
# the kernel against a bare RK4 shader on this adapter (the issue's ratio), when built here
if [ -z "${APTRIAL_BIN:-}" ]; then
    cargo bench --bench bare
fi
echo "wrote $log"
