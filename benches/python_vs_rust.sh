#!/usr/bin/env bash
# The Python package's throughput beside the Rust step and a Python CrowdNav-style
# step, in one run, on this machine (BENCHMARKS.md, "Python package").
# Usage: benches/python_vs_rust.sh   (builds hsam and the package; venv .venv-bench)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/with-libtorch cargo build --release -q -p hsam-cli
if [ ! -x .venv-bench/bin/python ]; then
  python3 -m venv .venv-bench
fi
.venv-bench/bin/pip install -q -r python/requirements-test.txt
.venv-bench/bin/pip install -q --no-deps pyrvo==0.4.3
.venv-bench/bin/pip install -q ./python
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
scripts/with-libtorch ./target/release/hsam bench sim --json --steps "${STEPS:-200000}" | grep 5r10h20p
.venv-bench/bin/python benches/crowdnav_step.py --json --steps "${PY_STEPS:-3000}"
.venv-bench/bin/python benches/python_env.py --seconds "${SECONDS_EACH:-10}"
RAYON_NUM_THREADS=1 .venv-bench/bin/python benches/python_env.py --seconds "${SECONDS_EACH:-10}"
