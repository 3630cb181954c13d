#!/usr/bin/env bash
# The whole GPU measurement (issue 7): run unchanged on a CUDA machine with a CUDA JAX
# (pip install -U "jax[cuda12]"); a few minutes. Extra arguments go to gpu_all.py
# (--quick for ~1 minute). Results: bench/results/gpu_gpu_<device kind>.json.
set -euo pipefail
cd "$(dirname "$0")/.."
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
python -c "import jax; print(jax.__version__, jax.devices())"
python bench/gpu_all.py "$@"
