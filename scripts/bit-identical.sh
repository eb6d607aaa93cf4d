#!/usr/bin/env bash
# Proves that a refactor changes no output: runs the same small set of runs with two fame binaries into
# WORKDIR/{before,after}/NAME (one run at a time), fingerprints each (scripts/fingerprint.py: every table,
# checkpoint and JSON record, times and versions excluded) and diffs the fingerprints.
#
# Usage: scripts/bit-identical.sh BEFORE_BIN AFTER_BIN [WORKDIR]   (WORKDIR default /tmp/fame-bit-identical)
#   ONLY="sac ppo"   run only these names (default: all of $ALL below)
#   SIDES=before     run only the before half (AFTER_BIN may then be -); SIDES=after runs the after half
#                    and diffs it against the before fingerprints already in WORKDIR
# Exit status: 0 when every fingerprint matches, 1 on any difference (printed), other on a failed run.
#
# Names: demo (configs/minatar-demo.toml, FAME), sac and ppo (tests/fixtures/*-tiny.toml), sac-METHOD and
# ppo-METHOD (the same configs with --method: average, progressivenet, componet; packnet, ...),
# dqn-fame, dqn-reset, dqn-finetune, dqn-largebuffer, dqn-multihead (WORKDIR/configs/minatar-small.toml:
# the demo with 4000 steps per task and scaled-down warm-up, meta and eval). dqn-fame is also exported to
# ONNX and re-evaluated through ONNX Runtime (`fame export`, `fame eval`), fingerprinted again as dqn-fame+onnx.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ $# -ge 2 ] || { sed -n 2,17p "$0" >&2; exit 2; }
declare -A bin=([before]="$1" [after]="$2")
work="$(mkdir -p "${3:-/tmp/fame-bit-identical}" && cd "${3:-/tmp/fame-bit-identical}" && pwd)"
ALL="demo sac ppo sac-average sac-progressivenet sac-componet ppo-packnet ppo-progressivenet ppo-componet dqn-fame dqn-reset dqn-finetune dqn-largebuffer dqn-multihead"
only="${ONLY:-$ALL}"
sides="${SIDES:-before after}"
py="$root/.venv/bin/python"
# The gymnasium bridge (Meta-World, CartPole) and ONNX Runtime's library come from the project's Python.
export PYO3_PYTHON="$py" FAME_PYTHON="$py"

# The small DQN config, derived from the demo (each run well under a minute on 2 cores).
mkdir -p "$work/configs"
small="$work/configs/minatar-small.toml"
sed -e 's/^name = "minatar-demo"$/name = "minatar-small"/' \
    -e 's/^steps_per_task = 30000$/steps_per_task = 4000/' \
    -e 's/^learning_starts = 1000$/learning_starts = 500/' \
    -e 's/^steps = 600$/steps = 200/' -e 's/^bc_steps = 5000$/bc_steps = 500/' \
    -e 's/^last_n = 3000$/last_n = 500/' -e 's/^capacity = 100000$/capacity = 5000/' -e 's/^epochs = 20$/epochs = 3/' \
    -e 's/^episodes = 10$/episodes = 3/' -e 's/^episode_cap = 300$/episode_cap = 100/' \
    -e '/^# PT-DQN/,$d' "$root/configs/minatar-demo.toml" >"$small"
# The demo itself without its [ptdqn] section (the last), which a binary from before PT-DQN refuses.
demo="$work/configs/minatar-demo.toml"
sed -e '/^# PT-DQN/,$d' "$root/configs/minatar-demo.toml" >"$demo"
[ "$(grep -cE '^(steps_per_task = 4000|bc_steps = 500|epochs = 3|episodes = 3)$' "$small")" = 4 ] \
  || { echo "configs/minatar-demo.toml changed: update the derivation of $small" >&2; exit 2; }

# run SIDE NAME: the run NAME with SIDE's binary into WORKDIR/SIDE/NAME, fingerprinted to NAME.fp.json.
run() {
  local side="$1" name="$2" fame="${bin[$1]}" out="$work/$1/$2" t0=$SECONDS args
  case "$name" in
    demo) args=("$demo") ;;
    sac) args=("$root/tests/fixtures/sac-tiny.toml") ;;
    ppo) args=("$root/tests/fixtures/ppo-tiny.toml") ;;
    sac-*) args=("$root/tests/fixtures/sac-tiny.toml" --method "${name#sac-}") ;;
    ppo-*) args=("$root/tests/fixtures/ppo-tiny.toml" --method "${name#ppo-}") ;;
    dqn-*) args=("$small" --method "${name#dqn-}") ;;
    *) echo "unknown run name: $name" >&2; exit 2 ;;
  esac
  rm -rf "$out" "$out+onnx.fp.json"
  mkdir -p "$work/$side"
  echo "== $side $name" >&2
  (cd "$work" && "$fame" run "${args[@]}" --out "$out") >"$out.log" 2>&1 || { tail -20 "$out.log" >&2; exit 3; }
  "$py" "$root/scripts/fingerprint.py" "$out" >"$out.fp.json"
  if [ "$name" = dqn-fame ]; then
    (cd "$work" && "$fame" export "$out" && "$fame" eval "$out") >>"$out.log" 2>&1 || { tail -20 "$out.log" >&2; exit 3; }
    "$py" "$root/scripts/fingerprint.py" "$out" >"$out+onnx.fp.json"
  fi
  echo "$side $name $((SECONDS - t0))s" | tee -a "$work/$side/times.txt" >&2
}

for side in $sides; do
  for name in $only; do run "$side" "$name"; done
done
case " $sides " in *" after "*) ;; *) echo "fingerprints in $work/before/*.fp.json (no diff: SIDES=$sides)" >&2; exit 0 ;; esac

status=0
for name in $only; do
  for f in "$name" $([ "$name" = dqn-fame ] && echo dqn-fame+onnx); do
    diff=$("$py" "$root/scripts/fingerprint.py" --diff "$work/before/$f.fp.json" "$work/after/$f.fp.json") && rc=0 || rc=$?
    if [ "$rc" = 0 ]; then echo "same: $f" >&2; else echo "DIFFERENT: $f" >&2; echo "$diff" | sed "s|^|  $f: |"; status=1; fi
  done
done
[ "$status" = 0 ] && echo "all fingerprints identical" >&2 || echo "differences found (above)" >&2
exit "$status"
