#!/usr/bin/env bash
# Issue 18's table: each learner's update and whole loop beside its PyTorch twin, alternating in the same
# minutes (docs/BENCHMARKS.md, "The three learners beside PyTorch"). Sets up what it needs on a fresh clone:
# the project's environment (scripts/setup.sh), bench/.venv-torch (bench/setup-torch.sh) and a release build.
#
#   bench/side-by-side.sh [UPDATE_ROUNDS] [LOOP_ROUNDS]     (defaults 4 and 2)
set -euo pipefail
cd "$(dirname "$0")/.."
UPDATE_ROUNDS=${1:-4}
LOOP_ROUNDS=${2:-2}
export PYO3_PYTHON=${PYO3_PYTHON:-$PWD/.venv/bin/python} FAME_PYTHON=${FAME_PYTHON:-$PWD/.venv/bin/python}
T=${CARGO_TARGET_DIR:-$PWD/target}
B=$T/release
PY=bench/.venv-torch/bin/python
bash scripts/setup.sh
bash bench/setup-torch.sh
cargo build --release --workspace --examples -q
cargo build --release -q
# The test binary's path from cargo's own report (its text output names it relative to the clone unless
# CARGO_TARGET_DIR is set).
SAC=$(cargo test --release --workspace --test sac_maths --no-run --message-format=json 2>/dev/null \
  | python3 -c 'import json, sys; print(next(m["executable"] for m in map(json.loads, sys.stdin) if m.get("executable") and m["target"]["name"] == "sac_maths"))')
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
set +e
for _ in $(seq "$UPDATE_ROUNDS"); do
  date
  for t in 1 2; do
    $B/examples/dqn_update_bench 300 paper 10000 0.1 $t | tail -1 | sed "s/^/fame t=$t: /"
    $PY bench/dqn_torch/dqn_torch.py update 300 --threads $t 2>&1 | tail -1 | sed "s/^/torch t=$t: /"
  done
  "$SAC" bench_update_paper_size --ignored --nocapture 2>&1 | grep "SAC paper"
  for t in 1 2; do $PY bench/sac_torch/sac_torch.py update 200 --threads $t 2>&1 | tail -1 | sed "s/^/torch t=$t: /"; done
  for t in 1 2; do
    $B/examples/ppo_update_bench 3 --threads $t | grep "fame PPO" | sed "s/^/t=$t: /"
    $PY bench/ppo_torch/ppo_torch.py 3 --threads $t 2>&1 | tail -1
  done
done
for _ in $(seq "$LOOP_ROUNDS"); do
  date
  echo "== DQN loop (breakout, 2000 steps)"
  for t in 1 2; do
    FAME_UPDATE_THREADS=$t $B/examples/dqn_learn breakout 2000 0 paper 1 2>&1 | grep "env steps/s" | tail -1 | sed "s/^/fame t=$t: /"
    $PY bench/dqn_torch/dqn_torch.py env 2000 --threads $t 2>&1 | tail -1 | sed "s/^/torch t=$t: /"
  done
  echo "== PPO loop (Freeway mode 0, 4096 steps)"
  for t in 1 2; do
    rm -rf "$TMP/ppo"
    FAME_UPDATE_THREADS=$t $B/fame train --env "ale/Freeway?mode=0" --algo ppo --preset paper --steps 4096 --seed 0 --eval-episodes 1 --eval-cap 10 --out "$TMP/ppo" 2>&1 | grep -o "[0-9]* training steps/s" | sed "s/^/fame t=$t: /"
    $PY bench/ppo_torch/ppo_torch.py --loop 4096 --threads $t 2>&1 | tail -1 | sed "s/^/torch t=$t: /"
  done
  echo "== SAC loop (reach, 3000 steps, the 2000 updating ones)"
  sed 's/steps_per_task = 3000/steps_per_task = 1000/' bench/sac_torch/fame-reach-3k.toml > "$TMP/reach-1k.toml"
  for t in 1 2; do
    rm -rf "$TMP/sac-3k" "$TMP/sac-1k"
    s=$(date +%s.%N); FAME_UPDATE_THREADS=$t $B/fame run bench/sac_torch/fame-reach-3k.toml --out "$TMP/sac-3k" > /dev/null 2>&1; e=$(date +%s.%N)
    s1=$(date +%s.%N); FAME_UPDATE_THREADS=$t $B/fame run "$TMP/reach-1k.toml" --out "$TMP/sac-1k" > /dev/null 2>&1; e1=$(date +%s.%N)
    python3 -c "a=$e-$s; b=$e1-$s1; print(f'fame t=$t: 3k {a:.1f} s, 1k {b:.1f} s: {2000/(a-b):.0f} env steps/s over the updating steps')"
    $PY bench/sac_torch/sac_torch.py env 3000 --threads $t 2>&1 | tail -1 | sed "s/^/torch t=$t: /"
  done
done
date
