#!/usr/bin/env bash
# Our stack (hsam bench workload, tch) against shared/bench/torch_reference.py
# (PyTorch 2.11.0, the same libtorch), alternating A B A B in one run.
# Needs a Python with torch==2.11.0: TORCH_PYTHON=/path/to/python (default: .venv-bench-torch/bin/python,
# created here with `pip install torch==2.11.0`, ~3 GB with its CUDA dependencies).
# hsam runs with --numerics native: PyTorch picks its kernels for the CPU, so ours must too.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${TORCH_PYTHON:-.venv-bench-torch/bin/python}
if [ ! -x "$py" ]; then
  python3 -m venv .venv-bench-torch
  .venv-bench-torch/bin/pip install -q torch==2.11.0
  py=.venv-bench-torch/bin/python
fi
scripts/with-libtorch cargo build --release -q
ref=../shared/bench/torch_reference.py
threads=${THREADS:-2}
for round in 1 2; do
  echo "round $round torch: $("$py" "$ref" --threads "$threads")"
  echo "round $round tch:   $(scripts/with-libtorch target/release/hsam --numerics native bench workload --threads "$threads")"
done
