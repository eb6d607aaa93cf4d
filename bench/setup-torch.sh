#!/usr/bin/env bash
# The PyTorch side of the benchmarks (bench/side-by-side.sh): bench/.venv-torch with torch and the Python
# environments its loop peers play (minatar, ale-py, metaworld and mujoco), from the pinned lists of
# bench/*_torch/requirements.txt. Idempotent: a second run returns at once. PyPI's default Linux torch wheel
# is a CUDA build (~3 GB with its nvidia-* dependencies); it runs on CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=bench/.venv-torch
reqs=(bench/dqn_torch/requirements.txt bench/ppo_torch/requirements.txt bench/sac_torch/requirements.txt)
stamp="$venv/.requirements"
want=$(cat "${reqs[@]}" | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
[ -x "$venv/bin/python" ] || python3.11 -m venv "$venv" 2>/dev/null || python3 -m venv "$venv"
"$venv/bin/pip" install --quiet $(printf -- '-r %s ' "${reqs[@]}")
echo "$want" > "$stamp"
