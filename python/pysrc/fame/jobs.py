"""fame's batch jobs from Python: ``curate``, ``integrate``, ``export`` and ``evaluate`` over a run directory.

Each function runs the ``fame`` binary's subcommand of the same name (``evaluate`` is ``fame eval``) as a
subprocess, found as :func:`fame.runs.fame_binary` finds it, waits for it and returns a :class:`JobResult`:
the :class:`~fame.runs.Run` the job wrote (the variant's with ``variant=``, else the run's) and the command's
text summary. The jobs do not run inside the extension module: linking the pipeline (polars, arrow, candle,
ort) into ``fame._native`` would roughly double the package's build. While the subprocess runs, the calling
thread waits without holding the GIL, so a notebook can run several jobs at once in threads (e.g. a
``concurrent.futures.ThreadPoolExecutor`` over divergences, each into its own variant). Interrupting the
wait (Ctrl-C, a notebook's stop button) kills the subprocess.

Failures raise with fame's own message (its stderr, ``error: ...``) as the exception text, unchanged. The
class comes from the kind fame prints as its last line, ``fame-error: KIND`` (also the exception's ``kind``),
not from the message:

- :class:`JobValueError` (a ``ValueError``): ``config``, a bad setting or argument
  (``error: integrating RUN: config unknown divergence ...``), or a command line fame rejects (exit status 2);
- :class:`JobNotFoundError` (a ``FileNotFoundError``): ``not-found``, no run directory there, no such variant,
  or another missing file;
- :class:`JobRefusedError` (a ``JobRuntimeError``): ``refused``, fame would not write there to keep data safe
  (another job is writing the run, a symbolic link, a directory fame did not write);
- :class:`JobDataError` (a ``JobRuntimeError``): ``damaged``, a file of the run is not what it should be;
- :class:`JobRuntimeError` (a ``RuntimeError``): anything else (``failed``: ONNX Runtime or the gymnasium
  bridge cannot be loaded, a learner failed, ...). An older fame that prints no kind is classified from its
  message as before.

``run`` may be a path or a :class:`~fame.runs.Run`; a variant's Run (``variants/<name>/``) stands for its run
with ``variant=<name>`` (a different ``variant=`` with it is a plain ``ValueError``, raised before running).

All three are :class:`JobError` too, with the ``command``, ``returncode``, ``stdout`` and ``stderr`` of the
failed subprocess. The environment is passed on unchanged: ``$FAME_PYTHON`` names the Python environment of
the gymnasium bridge (Meta-World runs) and of the ONNX Runtime wheel, ``$ORT_DYLIB_PATH`` a runtime library.
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Literal

from .runs import Run, fame_binary

__all__ = [
    "JobResult",
    "JobError",
    "JobValueError",
    "JobNotFoundError",
    "JobRuntimeError",
    "JobRefusedError",
    "JobDataError",
    "curate",
    "integrate",
    "export",
    "evaluate",
    "export_dataset",
]


@dataclass(frozen=True, repr=False)
class JobResult:
    """What a batch job returns.

    - ``job``: the subcommand (``"curate"``, ``"integrate"``, ``"export"``, ``"eval"``);
    - ``run``: the :class:`~fame.runs.Run` the job wrote into: ``source.variant(variant)`` with a variant,
      else ``source``;
    - ``source``: the run directory the job read;
    - ``summary``: the command's text summary (its standard output), e.g. integrate's losses per task and
      the meta learner's mean evaluation return; ``str(result)`` is the summary;
    - ``log``: its standard error (progress, warnings; usually empty);
    - ``command``: the command line that ran; ``seconds``: its wall-clock time.
    """

    job: str
    run: Run
    source: Run
    summary: str
    log: str
    command: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def __str__(self) -> str:
        return self.summary

    def __repr__(self) -> str:
        return f"JobResult(job={self.job!r}, run={self.run!r}, seconds={self.seconds:.1f})"


class JobError(Exception):
    """A failed ``fame`` job: the message is fame's (its stderr, stripped); the subprocess's ``command``,
    ``returncode``, ``stdout`` and ``stderr`` are attributes."""

    command: list[str]
    returncode: int
    stdout: str
    stderr: str
    kind: str | None

    def __init__(self, message: str, *, command: list[str], returncode: int, stdout: str, stderr: str,
                 kind: str | None = None) -> None:
        super().__init__(message)
        self.command = command
        self.returncode = returncode
        self.stdout = stdout
        self.stderr = stderr
        self.kind = kind


class JobValueError(JobError, ValueError):
    """A bad argument: fame reported a configuration error, named one of the given options, or rejected the
    command line."""


class JobNotFoundError(JobError, FileNotFoundError):
    """No run directory (or variant, or file of it) where the job looked."""


class JobRuntimeError(JobError, RuntimeError):
    """Any other failure of the job."""


class JobRefusedError(JobRuntimeError):
    """fame refused to write, to keep data safe: another job is writing there, a symbolic link, or a directory it
    did not write."""


class JobDataError(JobRuntimeError):
    """A file of the run is damaged or not what it should be."""


# The kind of a failure, fame's last line on stderr.
_KIND = re.compile(r"^fame-error: ([a-z-]+)\s*$", re.MULTILINE)
_BY_KIND = {"config": JobValueError, "not-found": JobNotFoundError, "refused": JobRefusedError, "damaged": JobDataError}


# fame prints `error: {context}: {cause}: ...` (anyhow's chain). A configuration error's cause starts with
# `config ` (PipelineError::Config); clap's usage errors exit with 2.
_CONFIG = re.compile(r"(?:^error: |: )config ")
_NOT_FOUND = ("manifest is missing", "no such variant of the run", "(os error 2)")


def _error_class(returncode: int, message: str, options: Iterable[str], kind: str | None = None) -> type[JobError]:
    if kind in _BY_KIND:
        return _BY_KIND[kind]
    first = message.splitlines()[0] if message else ""
    if returncode == 2 or _CONFIG.search(first):
        return JobValueError
    if any(s in first for s in _NOT_FOUND):
        return JobNotFoundError
    if any(re.search(rf"(?:^error: |: ){re.escape(o)}\b", first) for o in options):
        return JobValueError
    return JobRuntimeError


def _target(run: str | os.PathLike[str] | Run, variant: str | None) -> tuple[Path, str | None]:
    """The run directory and the variant a job is for. A variant's Run (``variants/<name>/``) stands for its
    run with ``variant=<name>``."""
    path = run.path if isinstance(run, Run) else Path(run)
    parent = path.parent
    in_variants = parent.name == "variants" and (parent.parent / "manifest.json").exists()
    if in_variants and not (path / "manifest.json").exists():
        if variant is not None and variant != path.name:
            raise ValueError(f"{path} is the variant {path.name!r} of {parent.parent}: pass that run with "
                             f"variant={variant!r}, or this variant without variant=")
        return parent.parent, path.name
    return path, variant


def _option(flag: str, value: object) -> list[str]:
    # `--flag=value`: a value that starts with `-` stays a value (clap then says what is wrong with it).
    return [] if value is None else [f"{flag}={value}"]


def _run_job(job: str, run: str | os.PathLike[str] | Run, variant: str | None, options: list[str],
             binary: str | os.PathLike[str] | None, *, result_variant: bool = True) -> JobResult:
    path, variant = _target(run, variant)
    options = [*options, *_option("--variant", variant)]
    cmd = [str(fame_binary(binary)), *job.split(), str(path), *options]
    start = time.perf_counter()
    # subprocess.run waits in communicate() (poll/read), which releases the GIL; on an exception while
    # waiting (KeyboardInterrupt) it kills the child.
    done = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        kinds = _KIND.findall(done.stderr)
        kind = kinds[-1] if kinds else None
        message = done.stderr.strip() or f"{' '.join(cmd)} exited with status {done.returncode}"
        flags = [o.split("=", 1)[0] for o in options]
        cls = _error_class(done.returncode, message, flags, kind)
        raise cls(message, command=cmd, returncode=done.returncode, stdout=done.stdout, stderr=done.stderr, kind=kind)
    source = Run(path)
    target = source.variant(variant) if variant is not None and result_variant else source
    return JobResult(job=job, run=target, source=source, summary=done.stdout, log=done.stderr, command=cmd,
                     seconds=seconds)


def curate(run: str | os.PathLike[str] | Run, *, last_n: int | None = None, capacity: int | None = None,
           policy: Literal["balanced", "fifo"] | None = None, variant: str | None = None,
           binary: str | os.PathLike[str] | None = None) -> JobResult:
    """``fame curate``: rebuilds the meta buffers of ``run`` from its stored steps, keeping the last ``last_n``
    steps of each task, at most ``capacity`` samples with the ``policy`` (``balanced`` or ``fifo``); the run's own
    settings for what is not given.

    With ``variant``, writes ``variants/<variant>/meta_buffer/`` and leaves the run's files alone (fame refuses to
    replace a run's existing meta buffers); follow with :func:`integrate` with the same variant. Returns a
    :class:`JobResult` whose ``run`` is the variant's (or the run's) :class:`~fame.runs.Run`; the summary lists the
    samples per task. Raises :class:`JobValueError`, :class:`JobNotFoundError` or :class:`JobRuntimeError` (see the
    module)."""
    options = [*_option("--last-n", last_n), *_option("--capacity", capacity), *_option("--policy", policy)]
    return _run_job("curate", run, variant, options, binary)


def integrate(run: str | os.PathLike[str] | Run, divergence: Literal["kl", "q-l2", "q-l2-all", "wd"] | str, *,
              variant: str | None = None, actions: Literal["behaviour", "greedy"] | None = None,
              epochs: int | None = None, binary: str | os.PathLike[str] | None = None) -> JobResult:
    """``fame integrate``: trains the chain of meta learners of ``run`` from its stored meta buffers and fast
    checkpoints under ``divergence`` (``kl``, ``q-l2`` or ``q-l2-all`` for DQN runs; ``kl`` or ``wd`` for SAC runs),
    then evaluates them.

    With ``variant``, writes ``variants/<variant>/`` (checkpoints/meta, evals, integration records, variant.json)
    and leaves the run's own files untouched; it uses the variant's meta buffers when :func:`curate` made them.
    ``actions``: ``behaviour`` (the stored actions) or ``greedy`` (relabelled by each task's fast learner);
    ``epochs`` over each meta buffer; the run's settings for what is not given. Returns a :class:`JobResult` whose
    ``run`` is the variant's (or the run's) :class:`~fame.runs.Run`: ``result.run.evals()`` has the new meta
    learners' evaluations. Raises :class:`JobValueError` (e.g. an unknown divergence, or ``q-l2`` on a SAC run),
    :class:`JobNotFoundError` or :class:`JobRuntimeError` (see the module)."""
    options = [*_option("--divergence", divergence), *_option("--actions", actions), *_option("--epochs", epochs)]
    return _run_job("integrate", run, variant, options, binary)


def export(run: str | os.PathLike[str] | Run, *, variant: str | None = None,
           binary: str | os.PathLike[str] | None = None) -> JobResult:
    """``fame export``: writes ``model.onnx`` beside every checkpoint's ``model.safetensors`` (of the variant with
    ``variant``). Returns a :class:`JobResult` whose ``run`` is the variant's (or the run's)
    :class:`~fame.runs.Run`; the summary lists the files written. Raises :class:`JobValueError`,
    :class:`JobNotFoundError` or :class:`JobRuntimeError`."""
    return _run_job("export", run, variant, [], binary)


def evaluate(run: str | os.PathLike[str] | Run, *, variant: str | None = None, episodes: int | None = None,
             learners: str | Iterable[str] | None = None, sample: bool = False,
             binary: str | os.PathLike[str] | None = None) -> JobResult:
    """``fame eval``: evaluates the checkpoints of ``run`` (or of the variant) through ONNX Runtime on every task,
    with the run's evaluation settings and seeds, exporting missing models first, and rewrites its ``evals`` table.
    ``episodes`` per checkpoint and task (the run's ``eval.episodes`` by default); ``learners``: the roles to
    evaluate (``"fast"``, ``["meta"]``, ...; all by default), the rows of other roles are kept; ``sample``: draw the
    actions of PPO policies from their logits instead of taking the argmax (``--sample``). Returns a
    :class:`JobResult` whose ``run`` is the variant's (or the run's) :class:`~fame.runs.Run`; the summary is the
    table of mean returns per checkpoint and task. ONNX Runtime is the ``onnxruntime`` wheel of ``$FAME_PYTHON`` (or
    ``$ORT_DYLIB_PATH``); failing to load it raises :class:`JobRuntimeError` with fame's advice."""
    if learners is not None and not isinstance(learners, str):
        learners = ",".join(learners)
    options = [*_option("--episodes", episodes), *_option("--learners", learners), *(["--sample"] if sample else [])]
    return _run_job("eval", run, variant, options, binary)


def export_dataset(run: str | os.PathLike[str] | Run, out: str | os.PathLike[str], *,
                   format: Literal["hf", "minari", "lerobot"] = "hf", tasks: Iterable[int] | None = None,
                   phase: Literal["train", "warmup", "all"] | None = None, dataset_id: str | None = None,
                   fps: int | None = None, binary: str | os.PathLike[str] | None = None) -> JobResult:
    """``fame dataset export``: the run's steps and episodes as a dataset other tools load: ``format="hf"``, a
    Hugging Face dataset directory at ``out`` (``datasets.load_dataset(out, "steps", split="task_00")``);
    ``format="minari"``, a Minari dataset under ``out`` (``MINARI_DATASETS_PATH=out``, then
    ``minari.load_dataset(dataset_id)``, by default ``fame/<run id>-v0``); ``format="lerobot"``, a LeRobot v3
    dataset at ``out`` (``LeRobotDataset(repo_id, root=out)``; ``fps`` sets its timestamps, 1 by default).
    ``tasks``: only these task positions; ``phase``: only the ``train`` or ``warmup`` steps. ``out`` must be
    new, empty or an earlier export (:class:`JobRefusedError` otherwise). Returns a :class:`JobResult` whose
    ``run`` is the run read."""
    options = ["--format", format, *_option("--out", os.fspath(out)), *_option("--phase", phase),
               *_option("--dataset-id", dataset_id), *_option("--fps", None if fps is None else str(int(fps)))]
    if tasks is not None:
        options += ["--tasks", ",".join(str(int(k)) for k in tasks)]
    return _run_job("dataset export", run, None, options, binary)
