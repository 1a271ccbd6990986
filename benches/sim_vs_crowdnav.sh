#!/usr/bin/env bash
# Simulator throughput against a Python CrowdNav-style step, in one run, on
# this machine; then the peak memory of the paper's 500-episode evaluation.
# Usage: benches/sim_vs_crowdnav.sh   (builds hsam; installs numpy + pyrvo in .venv-bench)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q
if [ ! -x .venv-bench/bin/python ]; then
  python3 -m venv .venv-bench
  .venv-bench/bin/pip install -q numpy
  .venv-bench/bin/pip install -q --no-deps pyrvo==0.4.3
fi
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
rust=$(./target/release/hsam bench sim --json --steps "${STEPS:-200000}")
echo "$rust"
py=$(.venv-bench/bin/python benches/crowdnav_step.py --json --steps "${PY_STEPS:-3000}")
echo "$py"
RUST="$rust" PY="$py" python3 - <<'PY'
import json, os
rust = [json.loads(l) for l in os.environ["RUST"].splitlines()]
py = json.loads(os.environ["PY"])
r = next(x for x in rust if x["config"] == py["config"])
print(f"5r10h20p: hsam {r['env_steps_per_s']:.0f} env-steps/s ({r['env_steps_per_s_with_obs']:.0f} with observations) on one core")
print(f"  vs Python CrowdNav-style {py['crowdnav_steps_per_s']:.0f}/s: {r['env_steps_per_s'] / py['crowdnav_steps_per_s']:.0f}x "
      f"({r['env_steps_per_s_with_obs'] / py['crowdnav_steps_per_s']:.0f}x with observations)")
print(f"  vs Python with one shared RVO2 sim {py['shared_sim_steps_per_s']:.0f}/s: {r['env_steps_per_s'] / py['shared_sim_steps_per_s']:.0f}x")
PY
echo "500-episode evaluation, all classical methods, three configs:"
/usr/bin/env time -f "wall %e s, peak RSS %M KiB" ./target/release/hsam eval --episodes 500 --quiet > /dev/null 2> >(tail -2 >&2) || \
  ./target/release/hsam eval --episodes 500 --quiet > /dev/null
