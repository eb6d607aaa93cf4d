"""fame.curate / integrate / export / evaluate: the fame binary's batch jobs from Python, on fresh small runs
(conftest.py's tiny MinAtar FAME run, and a tiny SAC run on Meta-World made here, about 15-30 s)."""

import hashlib
import json
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import fame

pl = pytest.importorskip("polars")

SAC = (Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "sac-tiny.toml").read_text()


@pytest.fixture(scope="module")
def sac_run(make_run, tmp_path_factory) -> Path:
    """A two-task SAC FAME run on Meta-World (reach, button-press), 2 evaluation episodes per checkpoint."""
    return make_run(SAC, tmp_path_factory.mktemp("sac"))


@pytest.fixture(scope="module")
def mini_run(minatar_run, tmp_path_factory) -> Path:
    """This module's copy of the session's tiny MinAtar run (jobs write into it)."""
    out = tmp_path_factory.mktemp("jobs-minatar") / "run"
    shutil.copytree(minatar_run, out)
    return out


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / run.name
    shutil.copytree(run, out)
    return out


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _means(run: fame.Run):
    keys = ["checkpoint_role", "checkpoint_task_position", "eval_task_position"]
    return run.evals().group_by(keys).agg(pl.col("return").mean(), pl.len()).sort(keys).collect()


def _check_variant(source: Path, divergence: str, variant: str, episodes: int):
    run = fame.open_run(source)
    before = _digests(source / "checkpoints" / "meta")
    evals_before = _digests(source / "evals")
    result = fame.integrate(source, divergence, variant=variant)
    assert isinstance(result, fame.JobResult) and result.job == "integrate"
    assert result.run.path == source / "variants" / variant and result.source.path == source
    assert result.run.parent is not None and result.run.parent.path == source
    assert variant in run.variants()
    assert f"divergence {divergence}" in result.summary and str(result) == result.summary
    assert "mean evaluation return" in result.summary
    tasks = len(run.manifest["sequence"])
    evals = result.run.evals().collect()
    assert evals.height == tasks * tasks * episodes  # meta checkpoint after each task x task x episode
    assert evals["checkpoint_role"].unique().to_list() == ["meta"]
    assert sorted(evals["checkpoint_task_position"].unique().to_list()) == list(range(tasks))
    assert sorted(evals["eval_task_position"].unique().to_list()) == list(range(tasks))
    assert [c["task"] for c in result.run.checkpoints() if c["role"] == "meta"] == list(range(tasks))
    assert [r["after_task"] for r in result.run.integration()] == list(range(tasks))
    # The run's own meta learners and evaluations are untouched.
    assert _digests(source / "checkpoints" / "meta") == before
    assert _digests(source / "evals") == evals_before
    return result


def test_integrate_kl_into_a_variant_of_the_sac_run(sac_run):
    _check_variant(sac_run, "kl", "kl", episodes=2)
    assert json.loads((sac_run / "variants" / "kl" / "variant.json").read_text())["divergence"] == "kl"


def test_integrate_q_l2_into_a_variant_of_the_minatar_run(mini_run):
    _check_variant(mini_run, "q-l2", "ql2", episodes=3)


def test_curate_then_integrate_the_variant(mini_run):
    curated = fame.curate(mini_run, last_n=300, variant="n300")
    assert curated.job == "curate" and curated.run.path == mini_run / "variants" / "n300"
    assert "meta buffer after task 1: 600 samples" in curated.summary
    counts = curated.run.meta_buffer().group_by("after_task").len().sort("after_task").collect()
    assert counts.rows() == [(0, 300), (1, 600)]
    # The variant's Run stands for the run with variant="n300"; its spaces are the run's.
    obs = fame.observations(curated.run.meta_buffer().collect()["observation"], curated.run.spaces()["observation"])
    assert obs.shape == (900, 10, 10, 7) and obs.dtype == np.bool_
    integrated = fame.integrate(curated.run, "kl", epochs=1)
    assert integrated.command[2:] == [str(mini_run), "--divergence=kl", "--epochs=1", "--variant=n300"]
    assert integrated.run.path == curated.run.path
    assert "300 samples from 1 task," in integrated.summary
    assert integrated.run.evals().collect().height == 2 * 2 * 3


def test_errors_carry_fames_message(sac_run, mini_run, tmp_path, monkeypatch):
    with pytest.raises(ValueError) as bad:
        fame.integrate(mini_run, "bogus", variant="bogus")
    assert isinstance(bad.value, fame.JobError) and bad.value.returncode == 1
    message = str(bad.value)
    assert message == bad.value.stderr.strip()  # fame's text, unchanged
    assert message.startswith("error: ") and "config unknown divergence `bogus`" in message
    assert "bogus" not in fame.open_run(mini_run).variants()

    with pytest.raises(ValueError, match=r"^error: .*divergence `q-l2`.*SAC meta learner is an actor"):
        fame.integrate(sac_run, "q-l2", variant="ql2")

    with pytest.raises(FileNotFoundError, match="manifest is missing; is this a fame run directory") as missing:
        fame.integrate(tmp_path / "nowhere", "kl")
    assert isinstance(missing.value, fame.JobNotFoundError) and str(missing.value).startswith("error: ")
    with pytest.raises(FileNotFoundError, match="no such variant of the run"):
        fame.export(mini_run, variant="nope")

    with pytest.raises(ValueError, match=r"^error: --learners foo"):
        fame.evaluate(mini_run, learners=["meta", "foo"])
    with pytest.raises(ValueError, match=r"invalid value '-1' for '--epochs"):
        fame.integrate(mini_run, "kl", variant="neg", epochs=-1)  # clap's usage error (status 2)
    with pytest.raises(ValueError, match="already has meta learners"):
        fame.integrate(mini_run, "kl")  # no variant: fame will not replace the run's own meta learners

    with pytest.raises(ValueError, match="sampled evaluation needs a categorical policy"):
        fame.evaluate(_copy(mini_run, tmp_path / "sampled"), sample=True)  # a DQN run has no logits

    monkeypatch.setenv("ORT_DYLIB_PATH", str(tmp_path / "no-libonnxruntime.so"))
    with pytest.raises(RuntimeError, match="ORT_DYLIB_PATH") as ort:
        fame.evaluate(_copy(mini_run, tmp_path))
    assert isinstance(ort.value, fame.JobRuntimeError)
    assert not isinstance(ort.value, (ValueError, FileNotFoundError))


@pytest.mark.parametrize("which", ["minatar", "sac"])
def test_export_then_evaluate_equals_the_loop(which, mini_run, sac_run, tmp_path):
    run_dir = _copy(mini_run if which == "minatar" else sac_run, tmp_path)
    run = fame.open_run(run_dir)
    loop = _means(run)
    exported = fame.export(run)  # a Run is accepted too
    assert exported.run.path == run_dir and "4 checkpoints exported" in exported.summary
    assert all("model.onnx" in c["files"] for c in run.checkpoints())
    evaluated = fame.evaluate(run_dir)
    assert evaluated.job == "eval" and "mean evaluation return (ONNX Runtime)" in evaluated.summary
    assert "exported" not in evaluated.summary  # nothing left to export
    ort = _means(evaluated.run)
    assert ort.select(pl.exclude("return")).equals(loop.select(pl.exclude("return")))
    np.testing.assert_allclose(ort["return"].to_numpy(), loop["return"].to_numpy(), rtol=1e-3, atol=1e-9)


def test_observations_of_the_sac_run(sac_run):
    run = fame.open_run(sac_run)
    spaces = run.spaces()
    assert spaces["observation"]["dtype"] == "f32"
    steps = run.steps().sort("index").collect()
    obs = fame.observations(steps["observation"], spaces["observation"])
    assert obs.shape == (steps.height, 39) and obs.dtype == np.float32
    assert np.array_equal(obs[5], np.asarray(steps["observation"][5].to_list(), dtype=np.float32))
    # pyarrow columns and plain lists decode the same.
    assert np.array_equal(fame.observations(steps.to_arrow()["observation"], spaces["observation"]), obs)
    assert np.array_equal(fame.observations(steps["observation"].to_list()[:3], spaces["observation"]), obs[:3])
    actions = fame.observations(steps["action"], spaces["action"])
    assert actions.shape == (steps.height, 4) and actions.dtype == np.float32 and np.all(np.abs(actions) <= 1)
    final = fame.observations(run.episodes().collect()["final_observation"], spaces["observation"])
    assert final.shape[1:] == (39,)
    with pytest.raises(ValueError, match="expected 39"):
        fame.observations([[0.0] * 38], spaces["observation"])


def test_two_integrate_jobs_in_threads(sac_run):
    """The jobs wait without the GIL: both run at once while this thread keeps running Python."""
    before = _digests(sac_run / "checkpoints" / "meta")
    spans = {}

    def job(divergence):
        start = time.monotonic()
        result = fame.integrate(sac_run, divergence, variant=f"thread-{divergence}")
        spans[divergence] = (start, time.monotonic())
        return result

    with ThreadPoolExecutor(2) as pool:
        futures = [pool.submit(job, d) for d in ("wd", "kl")]
        longest_gap, last = 0.0, time.monotonic()
        while not all(f.done() for f in futures):
            time.sleep(0.01)
            now = time.monotonic()
            longest_gap, last = max(longest_gap, now - last), now
        results = [f.result(timeout=120) for f in futures]
    assert [r.run.path.name for r in results] == ["thread-wd", "thread-kl"]
    assert all(r.run.evals().collect().height == 2 * 2 * 2 for r in results)
    (a0, a1), (b0, b1) = spans["wd"], spans["kl"]
    assert a0 < b1 and b0 < a1, spans  # they overlapped
    assert longest_gap < 1.0, longest_gap  # this thread was never blocked while they ran
    assert _digests(sac_run / "checkpoints" / "meta") == before


def test_a_run_exports_as_a_dataset_and_failures_come_typed(mini_run, tmp_path):
    """fame.export_dataset writes a Hugging Face dataset that `datasets` loads with the run's steps; a failure's
    class comes from fame's `fame-error:` line: refused (a directory of other files), damaged (a manifest that is
    not JSON), not found (no run)."""
    datasets = pytest.importorskip("datasets")
    out = tmp_path / "hf"
    result = fame.export_dataset(mini_run, out, format="hf", phase="train")
    assert "steps: task_00" in result.summary
    loaded = datasets.load_dataset(str(out), "steps", split="task_00", cache_dir=str(tmp_path / "cache"))
    steps = fame.open_run(mini_run).steps().filter((pl.col("task_position") == 0) & (pl.col("phase") == "train")).collect()
    assert loaded.num_rows == steps.height and loaded["index"] == steps["index"].to_list()

    # LeRobot v3 at 15 frames a second: its frames are the run's steps, in order, timestamps frame_index / 15.
    lerobot = tmp_path / "lerobot"
    result = fame.export_dataset(mini_run, lerobot, format="lerobot", tasks=[0], fps=15)
    frames = pl.read_parquet(lerobot / "data" / "*" / "*.parquet")
    task0 = fame.open_run(mini_run).steps().filter(pl.col("task_position") == 0).collect()
    assert frames.height == task0.height and f"frames {task0.height}" in result.summary
    assert sorted(frames["fame.index"].to_list()) == task0["index"].to_list()
    assert frames["timestamp"].to_list() == [float(np.float32(i / 15)) for i in frames["frame_index"].to_list()]

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(fame.JobRefusedError) as refused:
        fame.export_dataset(mini_run, foreign)
    assert refused.value.kind == "refused" and str(refused.value).endswith("fame-error: refused")
    assert (foreign / "notes.txt").read_text() == "mine"

    broken = _copy(mini_run, tmp_path / "broken")
    (broken / "manifest.json").write_text("{ not json")
    with pytest.raises(fame.JobDataError) as damaged:
        fame.curate(broken)
    assert damaged.value.kind == "damaged" and "manifest is malformed" in str(damaged.value)
    with pytest.raises(fame.JobNotFoundError):
        fame.export(tmp_path / "nowhere")
