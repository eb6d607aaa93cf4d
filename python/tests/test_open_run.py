"""fame.open_run over a run directory written by the fame binary (`fame rollout`)."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import fame
from conftest import TINY_MINATAR, find_binary

pl = pytest.importorskip("polars")

STEPS = 500


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "rollout"
    done = subprocess.run(
        [str(find_binary()), "rollout", "--env", "minatar/breakout?sticky=0", "--steps", str(STEPS), "--seed", "3",
         "--out", str(out)],
        capture_output=True, text=True,
    )
    assert done.returncode == 0, done.stderr
    return out


def test_manifest(run_dir):
    run = fame.open_run(run_dir)
    assert run.manifest["method"] == "rollout"
    assert run.manifest["seed"] == 3
    assert run.spaces()["observation"]["shape"] == [10, 10, 4]
    assert run.tables() == ["steps", "episodes"]


def test_steps_and_episodes(run_dir):
    run = fame.open_run(run_dir)
    steps = run.steps()
    assert isinstance(steps, pl.LazyFrame)
    df = steps.collect()
    assert df.height == STEPS
    for column in ["index", "episode_index", "frame_index", "task_position", "task_name", "observation", "action",
                   "reward", "terminated", "truncated", "task"]:
        assert column in df.columns, column
    assert df["task"].dtype.is_integer() and df["task"].unique().to_list() == [0]
    assert df["index"].to_list() == list(range(STEPS))
    episodes = run.episodes().collect()
    assert "task" in episodes.columns
    assert episodes.height == df["episode_index"].n_unique()
    assert episodes.height == df.filter(pl.col("terminated") | pl.col("truncated")).height
    # Predicate pushdown on the partition column.
    assert run.steps().filter(pl.col("task") == 1).collect().height == 0


def test_stored_observations_replay_natively(run_dir):
    """The stored trajectory is what fame.envs gives for the same id, seed and actions."""
    run = fame.open_run(run_dir)
    df = run.steps().sort("index").collect()
    obs = fame.observations(df["observation"], run.spaces()["observation"])
    assert obs.shape == (STEPS, 10, 10, 4) and obs.dtype == np.bool_
    env = fame.make("minatar/breakout?sticky=0")
    current, _ = env.reset(seed=int(df["seed"][0]))
    for i, row in enumerate(df.select("action", "reward", "terminated", "truncated").iter_rows()):
        assert np.array_equal(obs[i], current), f"observation of step {i}"
        current, reward, terminated, truncated, _ = env.step(row[0])
        assert (reward, terminated) == (row[1], row[2]), f"step {i}"
        if terminated or truncated:
            current, _ = env.reset()


def test_missing_tables_and_records(run_dir, tmp_path):
    run = fame.open_run(run_dir)
    with pytest.raises(FileNotFoundError, match="evals"):
        run.evals()
    with pytest.raises(FileNotFoundError, match="meta_buffer"):
        run.meta_buffer()
    assert run.checkpoints() == [] and run.warmup() == [] and run.integration() == [] and run.variants() == []
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        fame.open_run(tmp_path)


def test_hidden_parts_checkpoints_and_warmup(run_dir, tmp_path):
    """A copy of the run with a writer's temporary part, a checkpoint and a warm-up record added."""
    import shutil

    run_copy = tmp_path / "run"
    shutil.copytree(run_dir, run_copy)
    part = next((run_copy / "steps" / "task=00").glob("part-*.parquet"))
    shutil.copy(part, part.parent / ".part-00001.parquet.tmp")
    ckpt = run_copy / "checkpoints" / "fast" / "task=00"
    ckpt.mkdir(parents=True)
    (ckpt / "model.safetensors").write_bytes(b"")
    (ckpt / "card.json").write_text(json.dumps({"learner": "dqn", "role": "fast", "task_position": 0}))
    (run_copy / "checkpoints" / "meta" / ".task=00.tmp").mkdir(parents=True)
    (run_copy / "warmup").mkdir()
    (run_copy / "warmup" / "task=00.json").write_text(json.dumps({"choice": "reset"}))
    run = fame.open_run(run_copy)
    assert run.steps().collect().height == STEPS
    [c] = run.checkpoints()
    assert (c["role"], c["task"], c["card"]["learner"]) == ("fast", 0, "dqn")
    assert c["files"] == ["card.json", "model.safetensors"]
    assert run.warmup() == [{"task": 0, "choice": "reset"}]


@pytest.fixture(scope="module")
def continual_run(minatar_run):
    """A two-task FAME run (conftest.py's TINY_MINATAR): warm-up, checkpoints, meta buffers, integration,
    evaluations. Read only here."""
    return minatar_run


def test_continual_run_tables(continual_run):
    run = fame.open_run(continual_run)
    assert run.tables() == ["steps", "episodes", "evals", "meta_buffer"]
    assert [t["status"] for t in run.manifest["sequence"]] == ["complete", "complete"]
    phases = run.steps().group_by("task", "phase").len().sort("task", "phase").collect()
    assert phases.rows() == [(0, "train", 1200), (1, "train", 750), (1, "warmup", 450)]
    evals = run.evals().collect()
    assert {"checkpoint_role", "checkpoint_task_position", "eval_task_position", "return"} <= set(evals.columns)
    assert "task" not in evals.columns  # evals/ is not partitioned
    assert evals.height > 0
    meta = run.meta_buffer().collect()
    assert sorted(meta["after_task"].unique().to_list()) == [0, 1]
    assert {"source_task_position", "observation", "action"} <= set(meta.columns)
    obs = fame.observations(meta["observation"], run.spaces()["observation"])
    assert obs.shape == (meta.height, 10, 10, 7)


def test_continual_run_records(continual_run):
    run = fame.open_run(continual_run)
    ckpts = run.checkpoints()
    assert [(c["role"], c["task"]) for c in ckpts] == [("fast", 0), ("fast", 1), ("meta", 0), ("meta", 1)]
    assert all("model.safetensors" in c["files"] and c["card"]["role"] == c["role"] for c in ckpts)
    assert all(c["card"]["task_position"] == c["task"] for c in ckpts)
    [warmup] = run.warmup()  # the first task has no warm-up
    assert warmup["task"] == 1 and "decision" in warmup and "returns" in warmup
    assert [r["after_task"] for r in run.integration()] == [0, 1]


def test_metrics_through_the_binary(continual_run, run_dir):
    m = fame.metrics([continual_run], binary=find_binary())
    [r] = m["runs"]
    assert r["method"] == "fame" and len(r["performance"]) == 2
    assert m["frame"].height == 1 and "average_performance" in m["frame"].columns
    # The meta learner's curve: a point at each task's end, the tasks met so far being 1 then 2.
    curves = m["curves"]
    assert curves["task_position"].to_list() == [0, 1] and curves["run_step"].to_list() == [1200, 2400]
    assert curves["seen_tasks"][0] == r["matrix"][0][0]
    with pytest.raises(RuntimeError, match="performance matrix"):
        fame.metrics(run_dir, binary=find_binary())  # a rollout has no evaluations


def test_evals_keep_intermediate_checkpoints_apart(make_run, tmp_path):
    """With ``eval.checkpoint_every``, ``evals()`` is still one row set per end-of-task checkpoint; the
    intermediate checkpoints' rows come with ``intermediate=True``, marked by ``checkpoint_step``."""
    config = TINY_MINATAR.replace("episode_cap = 60", "episode_cap = 60\ncheckpoint_every = 500")
    run = fame.open_run(make_run(config, tmp_path))
    ends = run.evals().collect()
    every = run.evals(intermediate=True).collect()
    # 2 tasks x (fast + meta) at the ends x 2 eval tasks x 3 episodes; fast at steps 500 and 1000 of each task too.
    assert ends.height == 2 * 2 * 2 * 3 and ends["checkpoint_step"].null_count() == ends.height
    steps = every.filter(pl.col("checkpoint_step").is_not_null())
    assert steps.height == 2 * 2 * 2 * 3
    assert sorted(steps["checkpoint_step"].unique().to_list()) == [500, 1000]
    assert set(steps["checkpoint_role"].to_list()) == {"fast"}
    assert (tmp_path / "run/checkpoints/fast/task=01/step=0000500/model.safetensors").is_file()
