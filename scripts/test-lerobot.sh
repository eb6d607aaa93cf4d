#!/usr/bin/env bash
# LeRobot's own check of the LeRobot export: makes the separate environment .venv-lerobot from
# scripts/requirements-lerobot.txt (once; ~8 GB with torch, some minutes), then runs the export tests with
# FAME_LEROBOT_PYTHON set, so tests/fixtures/check_lerobot.py opens every export with
# `LeRobotDataset(repo_id, root=DIR)` and compares each frame with the run. Not part of scripts/test.sh
# (which checks the same exports with pyarrow and `datasets` in the project's environment).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
venv="$root/.venv-lerobot"
req="$root/scripts/requirements-lerobot.txt"
stamp="$venv/.fame-requirements"
if ! { [ -f "$stamp" ] && cmp -s "$req" "$stamp" && [ -x "$venv/bin/python" ]; }; then
  echo "test-lerobot: creating $venv from $req" >&2
  [ -x "$venv/bin/python" ] || "${PYTHON:-python3}" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
  "$venv/bin/python" -c "import lerobot.datasets.lerobot_dataset"
  cp "$req" "$stamp"
fi
export PYO3_PYTHON="$root/.venv/bin/python" FAME_PYTHON="$root/.venv/bin/python" FAME_LEROBOT_PYTHON="$venv/bin/python"
cargo test --release --test dataset_export lerobot -- --nocapture 2>&1 | grep -v "^Generating"
