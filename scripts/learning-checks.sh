#!/usr/bin/env bash
# Slow learning checks (not part of scripts/test.sh): fixed seeds and budgets that must reach stated results.
#   fame-demo   configs/minatar-demo.toml, seed 0 (~7 min on 2 cores): at the end of the run the meta learner's
#               mean evaluation return over the earlier tasks (all but the last) must be at least 1.0 above the
#               last fast learner's (catastrophic forgetting of the fast learner, retention by integration), and
#               the meta learner must beat a random-policy level on breakout (> 1.0; random scores ~0.5).
#   ppo-cartpole  `fame train --algo ppo --preset cartpole` on gym/CartPole-v1, seed 0, 300k steps (4 envs;
#               ~20 s on 2 cores; seeds 0, 1 and 2 all reached 500): the greedy evaluation of the final
#               checkpoint (the run's 10 episodes, evals table) must average at least 450 (the maximum is 500;
#               a random policy scores ~22).
#   sac-reach   configs/metaworld-reach-sac.toml: SAC (2x64) on Meta-World reach, seed 0, 40k steps (~3 min): the
#               deterministic evaluation (10 episodes of 200 steps) must succeed in at least 8 of 10 episodes
#               and return at least 1500 on average (measured 1809 and 10/10; a random policy ~280 and 0/10).
#   metaworld-demo  configs/metaworld-demo.toml, seed 0 (~8 min): at the end the meta actor must succeed on
#               reach and drawer-close (success rate >= 0.8 each) and retain the earlier tasks' return at least
#               500 above the last fast learner's (measured 1793 vs 539).
# Usage: scripts/learning-checks.sh [fame-demo] [ppo-cartpole] [sac-reach] [metaworld-demo]   (all when none is named)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
export PYO3_PYTHON="$root/.venv/bin/python" FAME_PYTHON="$root/.venv/bin/python"
cargo build --release --bin fame
fame="${CARGO_TARGET_DIR:-$root/target}/release/fame"
checks="${*:-fame-demo ppo-cartpole sac-reach metaworld-demo}"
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
    ppo-cartpole)
      "$fame" train --env gym/CartPole-v1 --algo ppo --preset cartpole --steps 300000 --seed 0 --out "$out/ppo-cartpole"
      "$root/.venv/bin/python" - "$out/ppo-cartpole" <<'PY'
import sys, polars as pl
evals = pl.scan_parquet(f"{sys.argv[1]}/evals/*.parquet").filter(pl.col("checkpoint_role") == "fast").collect()
mean, n = evals["return"].mean(), evals.height
print(f"PPO on CartPole-v1 after 300k steps: greedy evaluation {mean:.1f} over {n} episodes (min {evals['return'].min():.0f})")
assert n == 10, f"expected the run's 10 evaluation episodes, found {n}"
assert mean >= 450, f"the PPO policy averages {mean:.1f} < 450 on CartPole-v1"
print("ppo-cartpole: PASS")
PY
      ;;
    sac-reach)
      "$fame" run configs/metaworld-reach-sac.toml --out "$out/sac-reach"
      "$root/.venv/bin/python" - "$out/sac-reach" <<'PY'
import sys, polars as pl
evals = pl.read_parquet(f"{sys.argv[1]}/evals/*.parquet")
mean, wins, n = evals["return"].mean(), int(evals["success"].sum()), evals.height
print(f"SAC on reach after 40k steps: deterministic return {mean:.0f}, success {wins}/{n}")
assert n == 10 and wins >= 8, f"success {wins}/{n} < 8/10"
assert mean >= 1500, f"return {mean:.0f} < 1500"
print("sac-reach: PASS")
PY
      ;;
    metaworld-demo)
      "$fame" run configs/metaworld-demo.toml --seed 0 --out "$out/metaworld-demo" --summary-json "$out/metaworld-demo.json"
      "$root/.venv/bin/python" - "$out/metaworld-demo" "$out/metaworld-demo.json" <<'PY'
import json, sys, polars as pl
s = json.load(open(sys.argv[2]))
fast, meta = s["final_fast"][:-1], s["final_meta"][:-1]
mf, mm = sum(fast) / len(fast), sum(meta) / len(meta)
evals = pl.read_parquet(f"{sys.argv[1]}/evals/*.parquet")
last = evals["checkpoint_task_position"].max()
rates = (evals.filter((pl.col("checkpoint_role") == "meta") & (pl.col("checkpoint_task_position") == last))
         .group_by("eval_task_position").agg(pl.col("success").cast(pl.Float64).mean()).sort("eval_task_position")["success"].to_list())
print(f"earlier tasks at the end: fast {mf:.0f}, meta {mm:.0f}; meta success per task {rates}")
assert mm >= mf + 500, "the meta actor does not retain the earlier tasks better than the last fast learner"
assert rates[0] >= 0.8 and rates[1] >= 0.8, "the meta actor does not succeed on reach and drawer-close"
print("metaworld-demo: PASS")
PY
      ;;
    *) echo "unknown check $check (fame-demo, ppo-cartpole, sac-reach, metaworld-demo)"; exit 2 ;;
  esac
done
