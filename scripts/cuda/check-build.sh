#!/usr/bin/env bash
# Checks that the `cuda` cargo feature compiles on a machine with no CUDA toolkit and no GPU:
#   nvcc 13.0.88 with its crt and nvvm, the CUDA 13.0 runtime headers and CCCL (cub, thrust)
#   from PyPI's NVIDIA wheels (about 105 MB, 270 MB unpacked) into target/cuda/ (or
#   $CONDEX_CUDA_DIR), then `cargo check --features cuda` of the binary and its tests.
# candle compiles its CUDA kernels with nvcc in its build script (tens of minutes on 2
# cores). Nothing is linked, so no CUDA library is needed; a binary that runs needs a
# machine with the CUDA driver and libraries (docs/performance.md).
# CUDA_COMPUTE_CAP picks the GPU generation the kernels are built for (default 90: H100, H200).
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_CUDA_DIR:-$repo/target/cuda}"
cuda="$dir/nvidia/cu13"
if [ ! -x "$cuda/bin/nvcc" ]; then
  mkdir -p "$dir/wheels"
  python3 -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
    --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 --python-version 3.11 -d "$dir/wheels" \
    nvidia-cuda-nvcc==13.0.88 nvidia-cuda-crt==13.0.88 nvidia-nvvm==13.0.88 nvidia-cuda-runtime==13.0.96 nvidia-cuda-cccl==13.0.85
  for wheel in "$dir"/wheels/*.whl; do
    python3 -m zipfile -e "$wheel" "$dir"
  done
  # zip archives keep no permissions: the compiler's programs must run.
  chmod +x "$cuda"/bin/* "$cuda"/nvvm/bin/*
fi
"$cuda/bin/nvcc" --version | grep -m1 release
export PATH="$cuda/bin:$PATH" CUDA_ROOT="$cuda" CUDA_COMPUTE_CAP="${CUDA_COMPUTE_CAP:-90}"
cd "$repo"
cargo check -p condex-cli --features cuda --tests --target-dir target/cuda-check
echo "the cuda feature compiles (kernels for compute capability $CUDA_COMPUTE_CAP)"
