"""One install for Python users: the wheel ``scripts/build-wheel.sh`` builds carries the ``fame`` program.
A fresh virtual environment with only that wheel installed (and the packages it declares) has ``fame`` on
its PATH, runs ``fame run`` with it, and ``fame.integrate`` finds it there: no FAME_BIN, no build tree."""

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
    script = (
        "import fame, json\n"
        "r = fame.integrate('run', 'kl', variant='kl')\n"
        "meta = sorted(str(p.relative_to(r.run.path)) for p in r.run.path.glob('checkpoints/meta/*/model.safetensors'))\n"
        "print(json.dumps({'binary': str(fame.runs.fame_binary()), 'meta': meta}))\n"
    )
    out = subprocess.run([str(venv / "bin/python"), "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    import json

    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["binary"] == str(venv / "bin/fame")
    # The variant's two meta learners (polars, for reading the tables, is an extra the wheel does not need).
    assert result["meta"] == ["checkpoints/meta/task=00/model.safetensors", "checkpoints/meta/task=01/model.safetensors"]
