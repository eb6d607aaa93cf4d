"""``fame.open_sweep``: a real ``fame sweep`` (two cells on a local Ray instance) read back as polars frames."""

import json
import subprocess

import pytest

import fame
from conftest import TINY_MINATAR


def test_a_sweep_reads_as_frames_with_the_grid_values_as_columns(fame_bin, tmp_path):
    (tmp_path / "base.toml").write_text(TINY_MINATAR)
    (tmp_path / "s.toml").write_text('base = "base.toml"\n[grid]\nmethod = ["reset"]\nseed = [3, 4]\n')
    out = tmp_path / "out"
    done = subprocess.run([str(fame_bin), "sweep", str(tmp_path / "s.toml"), "--out", str(out), "--cpus", "2"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    sweep = fame.open_sweep(out)
    cells = sweep.cells()
    assert cells["cell"].to_list() == ["method=reset,seed=3", "method=reset,seed=4"]
    assert cells["seed"].to_list() == [3, 4] and cells["status"].to_list() == ["complete", "complete"]
    assert sweep.grid == {"method": ["reset"], "seed": [3, 4]}
    evals = sweep.table("evals").collect()
    by_cell = {name: run.evals().collect() for name, run in sweep.runs().items()}
    assert evals.height == sum(f.height for f in by_cell.values())
    assert evals.columns[:3] == ["cell", "grid.method", "grid.seed"]
    for name, frame in by_cell.items():
        mine = evals.filter(evals["cell"] == name).drop(["cell", "grid.method", "grid.seed"])
        assert mine.equals(frame.select(mine.columns)), name
    with pytest.raises(FileNotFoundError, match="not a sweep directory"):
        fame.open_sweep(tmp_path)
    assert json.loads((out / "sweep.json").read_text())["cells"][0]["versions"]["fame"] == fame.__version__
