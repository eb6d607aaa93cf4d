"""One install for Python users: the wheel ``scripts/build-wheel.sh`` builds carries the ``fame`` program.
A fresh virtual environment with only that wheel installed (and the packages it declares) has ``fame`` on
its PATH, runs ``fame run`` with it (a gymnasium id too: its bridge uses that environment), and
``fame.integrate`` finds it there: no FAME_BIN, no FAME_PYTHON, no build tree; ``fame.envs.make`` runs the
bridge's ids in it."""

import os
import subprocess
import sys
from pathlib import Path

from conftest import TINY_MINATAR

ROOT = Path(__file__).resolve().parents[2]


def test_the_wheel_carries_the_fame_program(tmp_path):
    built = subprocess.run(["bash", str(ROOT / "scripts/build-wheel.sh"), str(tmp_path / "wheels")], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr[-3000:]
    wheel = Path(built.stdout.strip().splitlines()[-1])
    assert wheel.is_file() and wheel.name.startswith("fame_crl-"), built.stdout

    venv = tmp_path / "venv"
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run([str(venv / "bin/python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", str(wheel)],
                         capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr[-3000:]
    assert (venv / "bin/fame").is_file()

    # Nothing of the build tree: its PATH, its variables and working directory are the fresh environment's.
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": os.environ.get("HOME", str(tmp_path))}
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_MINATAR)
    run = subprocess.run(["fame", "run", str(config), "--out", str(tmp_path / "run")], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    # The program's gymnasium bridge uses the environment it is installed in (gymnasium, a dependency of the
    # wheel): a PPO run on CartPole.
    cartpole = tmp_path / "cartpole.toml"
    cartpole.write_text('seed = 1\nmethod = "reset"\nsequence = ["gym/CartPole-v1"]\nsteps_per_task = 512\n'
                        '[learner]\nalgo = "ppo"\npreset = "cartpole"\n[eval]\nepisodes = 1\nepisode_cap = 20\n')
    run = subprocess.run(["fame", "run", str(cartpole), "--out", str(tmp_path / "cartpole")], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    # That environment, not the build tree's (which has metaworld): metaworld is missing here, and said.
    rollout = subprocess.run(["fame", "rollout", "--env", "metaworld/reach", "--seed", "0", "--steps", "5", "--out", str(tmp_path / "mw.parquet")],
                             capture_output=True, text=True, env=env, cwd=tmp_path)
    assert rollout.returncode != 0 and "metaworld" in rollout.stderr and str(venv / "bin/python") in rollout.stderr, rollout.stderr[-3000:]
    script = (
        "import fame, json\n"
        "r = fame.integrate('run', 'kl', variant='kl')\n"
        "meta = sorted(str(p.relative_to(r.run.path)) for p in r.run.path.glob('checkpoints/meta/*/model.safetensors'))\n"
        "e = fame.envs.make('gym/CartPole-v1'); e.reset(seed=1); obs = e.step(1)[0]\n"
        "try:\n    fame.envs.make('metaworld/reach'); missing = ''\nexcept ImportError as x:\n    missing = str(x)\n"
        "print(json.dumps({'binary': str(fame.runs.fame_binary()), 'meta': meta, 'obs': obs.shape, 'missing': missing}))\n"
    )
    out = subprocess.run([str(venv / "bin/python"), "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    import json

    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["binary"] == str(venv / "bin/fame")
    # The variant's two meta learners (polars, for reading the tables, is an extra the wheel does not need).
    assert result["meta"] == ["checkpoints/meta/task=00/model.safetensors", "checkpoints/meta/task=01/model.safetensors"]
    # The package's own bridge: gymnasium ids in this interpreter; a missing package named.
    assert result["obs"] == [4] and "metaworld" in result["missing"], result
