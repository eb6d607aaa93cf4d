#!/usr/bin/env bash
# The test suite: sets up the project's Python environment (idempotent), then builds and runs every test of
# the workspace with the one optimised profile. Slow learning checks are not part of it (see README.md).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
# pyo3 builds against, and the gymnasium bridge runs, the project's Python.
export PYO3_PYTHON="$root/.venv/bin/python" FAME_PYTHON="$root/.venv/bin/python"
# The design's layering (docs/DESIGN.md): no source file imports a file that imports it, in any crate.
python3 scripts/module-graph.py
cargo test --release --workspace "$@"
# The Python package `fame` (python/, its own cargo workspace and target directory, see python/README.md):
# built and installed into .venv, then its tests, which use the fame binary the line above built.
(
  cd python
  VIRTUAL_ENV="$root/.venv" CARGO_TARGET_DIR="${FAME_PYTHON_TARGET:-$HOME/.cache/fame-python-target}" \
    "$root/.venv/bin/maturin" develop --release --quiet
)
FAME_BIN="${CARGO_TARGET_DIR:-$root/target}/release/fame" "$root/.venv/bin/python" -m pytest python/tests -q
