#!/usr/bin/env bash
# Slow learning checks (not part of scripts/test.sh): fixed seeds and budgets that must reach stated results.
#   fame-demo   configs/minatar-demo.toml, seed 0 (~7 min on 2 cores): at the end of the run the meta learner's
#               mean evaluation return over the earlier tasks (all but the last) must be at least 1.0 above the
#               last fast learner's (catastrophic forgetting of the fast learner, retention by integration), and
#               the meta learner must beat a random-policy level on breakout (> 1.0; random scores ~0.5).
# Usage: scripts/learning-checks.sh [fame-demo]   (all checks when none is named)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
export PYO3_PYTHON="$root/.venv/bin/python" FAME_PYTHON="$root/.venv/bin/python"
cargo build --release --bin fame
fame="${CARGO_TARGET_DIR:-$root/target}/release/fame"
checks="${*:-fame-demo}"
out="runs/checks-$(date +%Y%m%d-%H%M%S)"
for check in $checks; do
  case "$check" in
    fame-demo)
      "$fame" run configs/minatar-demo.toml --seed 0 --out "$out/fame-demo" --summary-json "$out/fame-demo.json"
      "$root/.venv/bin/python" - "$out/fame-demo.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
fast, meta = s["final_fast"][:-1], s["final_meta"][:-1]
mf, mm = sum(fast) / len(fast), sum(meta) / len(meta)
print(f"earlier tasks at the end: fast {mf:.2f}, meta {mm:.2f}; meta on breakout {s['final_meta'][0]:.2f}")
assert mm >= mf + 1.0, "the meta learner does not retain the earlier tasks better than the last fast learner"
assert s["final_meta"][0] > 1.0, "the meta learner does not play breakout above the random level"
print("fame-demo: PASS")
PY
      ;;
    *) echo "unknown check $check (fame-demo)"; exit 2 ;;
  esac
done
