"""The notebooks of notebooks/ run top to bottom on a fresh two-task run written by the fame binary."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import TINY_MINATAR, find_binary

# Pinned in scripts/requirements.txt: a missing one is a failure, not a skip. matplotlib is imported by the
# notebooks' own kernel (test_envs.py keeps it out of this process).
import nbclient
import nbformat
import ipykernel  # noqa: F401

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"

# conftest's tiny MinAtar run, with its own name, seed and budget.
TINY = TINY_MINATAR.replace('name = "tiny"', 'name = "notebooks"').replace("seed = 3", "seed = 5").replace(
    "steps_per_task = 1200", "steps_per_task = 1500")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A two-task FAME run with the variant `ql2` (meta integration under the Q-value L2 distance)."""
    root = tmp_path_factory.mktemp("notebooks")
    (root / "tiny.toml").write_text(TINY)
    out = root / "run"
    for args in (["run", str(root / "tiny.toml"), "--out", str(out)],
                 ["integrate", str(out), "--divergence", "q-l2", "--variant", "ql2"]):
        done = subprocess.run([str(find_binary()), *args], capture_output=True, text=True)
        assert done.returncode == 0, f"fame {' '.join(args)}: {done.stderr}"
    return out


@pytest.fixture
def kernel_env(run_dir, monkeypatch):
    """The kernel is this interpreter (the venv's): `python3` resolves to sys.executable through ipykernel's
    own kernel spec; the notebooks read FAME_RUN / FAME_VARIANT, and figures go to Agg."""
    from jupyter_client.kernelspec import KernelSpecManager

    spec = KernelSpecManager().get_kernel_spec("python3")
    assert spec.argv[0] in ("python", "python3", sys.executable), spec.argv
    monkeypatch.setenv("FAME_RUN", str(run_dir))
    monkeypatch.setenv("FAME_VARIANT", "ql2")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # The kernel imports fame from the same place as this process does.
    pythonpath = os.pathsep.join(p for p in [str(Path(__import__("fame").__file__).parents[1]),
                                             os.environ.get("PYTHONPATH", "")] if p)
    monkeypatch.setenv("PYTHONPATH", pythonpath)
    return run_dir


def _execute(name, tmp_path):
    path = NOTEBOOKS / name
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None
               for c in nb.cells if c.cell_type == "code"), f"{name} is stored with outputs: clear them"
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=120, allow_errors=False,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, errors
    return nb


def _text(nb):
    out = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            out.append(o.get("text", "") + str(o.get("data", {}).get("text/plain", "")))
    return "\n".join(out)


def test_analyse_run(kernel_env, tmp_path):
    nb = _execute("analyse_run.ipynb", tmp_path)
    text = _text(nb)
    assert "method fame" in text
    assert "forgetting" in text
    assert "variant ql2" in text and "no variant to compare" not in text


def test_parquet_without_fame(kernel_env, tmp_path):
    nb = _execute("parquet_without_fame.ipynb", tmp_path)
    text = _text(nb)
    assert "steps and" in text and "in all three readers" in text
    assert "(5, 10, 10, 7)" in text
