#!/usr/bin/env bash
# CMAKE_ARGS for building llama-cpp-python from source (PyPI ships no wheel).
# On x86-64 Linux the default native build can select AMX kernels that the CPU advertises but
# the VM does not enable (illegal instruction at the first matmul; docs/facts.md), so build for the
# vector extensions /proc/cpuinfo lists and never for AMX. Elsewhere keep llama.cpp's defaults.
set -euo pipefail
if [[ "$(uname -s)" == Linux && "$(uname -m)" == x86_64 ]]; then
  flags="$(grep -m1 '^flags' /proc/cpuinfo || true)"
  has() { [[ " $flags " == *" $1 "* ]] && echo ON || echo OFF; }
  echo "-DGGML_NATIVE=OFF -DGGML_AVX2=$(has avx2) -DGGML_FMA=$(has fma) -DGGML_F16C=$(has f16c)" \
       "-DGGML_AVX512=$(has avx512f) -DGGML_AMX_TILE=OFF -DGGML_AMX_INT8=OFF -DGGML_AMX_BF16=OFF" \
       "-DLLAVA_BUILD=OFF"
else
  echo "-DLLAVA_BUILD=OFF"
fi
