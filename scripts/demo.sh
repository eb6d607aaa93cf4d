#!/usr/bin/env bash
# The main job on a small default: plays native MinAtar breakout into a run directory (steps, episodes,
# manifest), exports it as a rosbag2/MCAP bag and summarises it. Usage: scripts/demo.sh [OUT_DIR]
# (default: a new runs/demo-<time>; an existing run directory is never overwritten)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
# pyo3 builds against, and the gymnasium bridge runs, the project's Python.
export PYO3_PYTHON="$root/.venv/bin/python" FAME_PYTHON="$root/.venv/bin/python"
out="${1:-runs/demo-$(date +%Y%m%d-%H%M%S)}"
cargo build --release --bin fame
fame="${CARGO_TARGET_DIR:-$root/target}/release/fame"
"$fame" rollout --env minatar/breakout --seed 0 --steps 20000 --out "$out"
"$fame" mcap "$out"
"$fame" inspect "$out"
