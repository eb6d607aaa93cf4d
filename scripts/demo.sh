#!/usr/bin/env bash
# The main job on a small default: a FAME continual run on three native MinAtar games
# (configs/minatar-demo.toml, ~6-7 minutes on 2 cores): adaptive meta warm-up, fast-learner training with
# every step stored, meta-buffer curation and KL integration after each task, evaluation of every
# checkpoint on every task; then the checkpoints exported to ONNX and re-evaluated through ONNX Runtime,
# the metrics, the rosbag2/MCAP export and a summary of the run directory.
# Usage: scripts/demo.sh [OUT_DIR]   (default: a new runs/demo-<time>; an existing run is never overwritten)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
# pyo3 builds against, and the gymnasium bridge runs, the project's Python.
export PYO3_PYTHON="$root/.venv/bin/python" FAME_PYTHON="$root/.venv/bin/python"
out="${1:-runs/demo-$(date +%Y%m%d-%H%M%S)}"
cargo build --release --bin fame
fame="${CARGO_TARGET_DIR:-$root/target}/release/fame"
"$fame" run configs/minatar-demo.toml --out "$out"
"$fame" export "$out"
"$fame" eval "$out"
"$fame" metrics "$out"
"$fame" mcap "$out"
"$fame" inspect "$out"
