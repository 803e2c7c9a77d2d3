#!/usr/bin/env bash
# One prepared run on a machine with a GPU: build, the OpenCL tests and the cost benchmark on the
# GPU's OpenCL device, PoCL's numbers beside them when it is there. Writes to ${OUT:-gpu_out}.
# Usage: bench/gpu_check.sh [device selector, default NVIDIA]   (see `rqecal devices`)
set -euo pipefail
cd "$(dirname "$0")/.."
selector=${1:-NVIDIA}
out=${OUT:-gpu_out}
mkdir -p "$out"
{ nvidia-smi -L || true; clinfo -l || true; } >"$out/devices.txt" 2>&1
cmake -S . -B build-gpu -DCMAKE_BUILD_TYPE=Release >"$out/configure.txt" 2>&1
cmake --build build-gpu -j"$(nproc)" >"$out/build.txt" 2>&1
build-gpu/rqecal devices | tee -a "$out/devices.txt"
export RQECAL_OPENCL_DEVICE="$selector"
build-gpu/tests/rqecal_tests --gtest_filter='OpenCl*:Cost*:AllBackends*' 2>&1 |
  tee "$out/tests.txt" | tail -3
build-gpu/bench/bench_cost --benchmark_filter='InCache|OpenClGrid' --benchmark_min_time=1 2>&1 |
  tee "$out/bench_gpu.txt" | grep '^BM_'
