#!/usr/bin/env bash
# Idempotent set-up of the project-local Python environment (.venv) with the pinned
# packages of scripts/requirements.txt. A second run only checks the stamp and returns.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
req="$root/scripts/requirements.txt"
stamp="$venv/.fame-requirements"
python="${PYTHON:-python3}"

if [ -f "$stamp" ] && cmp -s "$req" "$stamp" && [ -x "$venv/bin/python" ]; then
  exit 0
fi
echo "setup: creating $venv from $req" >&2
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
# Check that what the Rust side loads is really there.
"$venv/bin/python" - <<'PY'
import glob, os, onnxruntime
libs = glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so*"))
assert libs, "onnxruntime wheel has no libonnxruntime.so"
import minatar, gymnasium, metaworld, ale_py, pyarrow, polars, duckdb, mcap, rosbags, datasets, minari, ray  # noqa: F401
PY
cp "$req" "$stamp"
echo "setup: done" >&2
