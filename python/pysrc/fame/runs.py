"""A fame run directory from Python: ``fame.open_run(path)``.

The layout is storage/README.md's: ``manifest.json``, Hive-partitioned Parquet tables (``steps/task=NN/``,
``episodes/task=NN/``, ``evals/``, ``meta_buffer/after_task=NN/``), ``checkpoints/{fast,meta}/task=NN/`` with
``card.json``, ``warmup/task=NN.json``, ``integration/after_task=NN.json`` and ``variants/<name>/``. The tables
come back as polars LazyFrames (``pl.scan_parquet(..., hive_partitioning=True)``), with the partition column
(``task`` or ``after_task``) as an integer; files being written (``.part-NNNNN.parquet.tmp``) are never read.

Observations are ``fixed_size_binary`` columns (bool and u8 boxes: one byte per element in C order of the
space's shape) or ``fixed_size_list<float32>`` columns (f32 boxes, e.g. Meta-World): :func:`observations`
turns a column of either (or of discrete actions) into one ``numpy`` array.

``fame.metrics(runs)`` runs the ``fame`` binary (``fame metrics --format json``): ``$FAME_BIN``, else
``$CARGO_TARGET_DIR/release/fame``, else ``target/release/fame`` of the workspace, else ``fame`` on ``PATH``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sysconfig
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["Run", "open_run", "observations", "metrics", "fame_binary"]

_TABLES = {"steps": "task", "episodes": "task", "evals": None, "meta_buffer": "after_task"}


def _pl():
    try:
        import polars
    except ImportError as e:  # pragma: no cover - polars is in the project's environment
        raise ImportError("fame.open_run needs polars (pip install polars)") from e
    return polars


def _parquet_files(root: Path) -> list[str]:
    """The complete Parquet parts under ``root``, sorted (hidden temporary files are skipped)."""
    if not root.is_dir():
        return []
    files = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        files.extend(os.path.join(dirpath, f) for f in filenames if f.endswith(".parquet") and not f.startswith("."))
    return sorted(files)


class Run:
    """A run directory: the manifest, the tables as polars LazyFrames, checkpoints and records."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"no run directory at {self.path}")
        manifest = self.path / "manifest.json"
        # A variant directory (variants/<name>/) has no manifest of its own: its variant.json (written by
        # `fame integrate`) or curate.json (by `fame curate`) describes it, and it sits in its run's variants/.
        self.manifest: dict[str, Any] = json.loads(manifest.read_text()) if manifest.exists() else {}
        #: The run a variant belongs to (``variants/<name>/`` of it), or None for a run.
        self.parent: Run | None = None
        if not manifest.exists():
            in_run = self.path.parent.name == "variants" and (self.path.parent.parent / "manifest.json").exists()
            if in_run:
                self.parent = Run(self.path.parent.parent)
            elif not (self.path / "variant.json").exists():
                raise FileNotFoundError(f"{self.path} is not a run directory: it has no manifest.json")

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    # Tables -------------------------------------------------------------------------------------------------
    def table(self, name: str):
        """The table ``name`` (steps, episodes, evals, meta_buffer) as a polars LazyFrame.

        Raises ``FileNotFoundError`` naming the directory when the run has no complete part of it.
        """
        if name not in _TABLES:
            raise ValueError(f"unknown table {name!r}: the tables are {', '.join(_TABLES)}")
        pl = _pl()
        root = self.path / name
        files = _parquet_files(root)
        if not files:
            raise FileNotFoundError(f"{root} holds no Parquet parts: the run has no {name} table (yet)")
        partitioned = _TABLES[name] is not None
        return pl.scan_parquet(files, hive_partitioning=partitioned)

    def steps(self):
        """One row per environment step, with the partition column ``task``."""
        return self.table("steps")

    def episodes(self):
        """One row per finished episode, with the partition column ``task``."""
        return self.table("episodes")

    def evals(self, intermediate: bool = False):
        """Checkpoint x evaluated task x episode, of the checkpoints at the tasks' ends; with
        ``intermediate=True`` also of those taken within tasks (``eval.checkpoint_every``), whose
        ``checkpoint_step`` is not null.
        """
        evals = self.table("evals")
        # Parts of format version 1 have no `checkpoint_step`: every checkpoint there is a task's end.
        if intermediate or "checkpoint_step" not in evals.collect_schema().names():
            return evals
        return evals.filter(_pl().col("checkpoint_step").is_null())

    def meta_buffer(self):
        """What the meta learner is trained on after each task, with the partition column ``after_task``."""
        return self.table("meta_buffer")

    def tables(self) -> list[str]:
        """The tables the run has parts of."""
        return [name for name in _TABLES if _parquet_files(self.path / name)]

    # Records ------------------------------------------------------------------------------------------------
    def checkpoints(self) -> list[dict[str, Any]]:
        """The complete checkpoints: ``{"role", "task", "path", "files", "card"}``, by role then task."""
        out = []
        for role_dir in sorted((self.path / "checkpoints").glob("*")):
            if not role_dir.is_dir() or role_dir.name.startswith("."):
                continue
            for task_dir in sorted(role_dir.glob("task=*")):
                card = task_dir / "card.json"
                if not task_dir.is_dir() or not card.exists():
                    continue
                out.append(
                    {
                        "role": role_dir.name,
                        "task": int(task_dir.name.split("=", 1)[1]),
                        "path": task_dir,
                        "files": sorted(p.name for p in task_dir.iterdir()),
                        "card": json.loads(card.read_text()),
                    }
                )
        return out

    def _records(self, folder: str, key: str) -> list[dict[str, Any]]:
        out = []
        for f in sorted((self.path / folder).glob(f"{key}=*.json")):
            m = re.fullmatch(rf"{key}=(\d+)\.json", f.name)
            if m:
                out.append({key: int(m.group(1)), **json.loads(f.read_text())})
        return out

    def warmup(self) -> list[dict[str, Any]]:
        """The adaptive warm-up records (``warmup/task=NN.json``), each with its ``task``, in task order."""
        return self._records("warmup", "task")

    def integration(self) -> list[dict[str, Any]]:
        """The meta integration records (``integration/after_task=NN.json``), in task order."""
        return self._records("integration", "after_task")

    def metrics_json(self) -> dict[str, Any] | None:
        """``metrics.json`` as written by ``fame metrics --save``, or None."""
        f = self.path / "metrics.json"
        return json.loads(f.read_text()) if f.exists() else None

    def variants(self) -> list[str]:
        """The names of the run's offline variants (``variants/<name>/``)."""
        return sorted(p.name for p in (self.path / "variants").glob("*") if p.is_dir() and not p.name.startswith("."))

    def variant(self, name: str) -> "Run":
        """The variant ``name`` as a Run over ``variants/<name>/`` (its own tables, checkpoints, records)."""
        path = self.path / "variants" / name
        if not path.is_dir():
            raise FileNotFoundError(f"{self.path} has no variant {name!r} (variants: {self.variants()})")
        return Run(path)

    def spaces(self) -> dict[str, Any]:
        """The run's spaces from the manifest, e.g. ``{"observation": {"kind": "box", ...}, "action": ...}``
        (a variant's are its run's)."""
        if "spaces" not in self.manifest and self.parent is not None:
            return self.parent.spaces()
        return self.manifest.get("spaces", {})


def open_run(path: str | os.PathLike) -> Run:
    """Opens the run directory at ``path`` (see :class:`Run`)."""
    return Run(path)


def observations(column: Iterable[Any], space: dict[str, Any]) -> np.ndarray:
    """A stored column of a space (e.g. ``df["observation"]`` with ``run.spaces()["observation"]``, or
    ``df["action"]`` with ``run.spaces()["action"]``) as one array of shape ``(rows, *space["shape"])``.

    - box of ``bool`` or ``u8`` (MinAtar planes, Atari frames): the ``fixed_size_binary`` values, one byte per
      element in C order, as that dtype (bool for MinAtar planes);
    - box of ``f32`` (Meta-World's 39 floats, continuous actions): the ``fixed_size_list<float32>`` values
      (polars ``Array(Float32, n)``) as float32;
    - discrete: the ``int64`` actions, shape ``(rows,)``.

    ``column`` is a polars Series, a pyarrow (chunked) array, or a sequence of the values (bytes, or float
    sequences). Raises ``ValueError`` for another space or a value of the wrong size."""
    if space.get("kind") == "discrete":
        values = column.to_numpy() if hasattr(column, "to_numpy") else list(column)
        return np.asarray(values, dtype=np.int64)
    if space.get("kind") != "box" or "shape" not in space:
        raise ValueError(f"observations() reads box or discrete spaces, not {space}")
    shape = tuple(space["shape"])
    size = int(np.prod(shape, dtype=np.int64))
    dtype = space.get("dtype")
    if dtype in ("bool", "u8"):
        if _is_arrow(column):
            values = column.to_pylist()
        else:
            values = column.to_list() if hasattr(column, "to_list") else list(column)
        raw = b"".join(values)
        if len(raw) != size * len(values):
            raise ValueError(f"observations() of {space}: {len(raw)} bytes in {len(values)} values, "
                             f"expected {size} bytes each")
        out = np.frombuffer(raw, dtype=np.uint8).reshape((-1, *shape))
        return out.astype(np.bool_ if dtype == "bool" else np.uint8)
    if dtype == "f32":
        if _is_arrow(column):
            arr = column.combine_chunks() if hasattr(column, "combine_chunks") else column
            flat = arr.flatten().to_numpy(zero_copy_only=False)  # fixed-size lists: the values, in row order
            rows = len(arr)
        else:
            flat = column.to_numpy() if hasattr(column, "to_numpy") else list(column)
            if isinstance(flat, np.ndarray) and flat.dtype == object:
                flat = list(flat)  # e.g. a polars List column: one array per row
            flat = np.asarray(flat, dtype=np.float32)
            rows = len(flat)
        flat = np.asarray(flat, dtype=np.float32)
        if flat.size != size * rows:
            raise ValueError(f"observations() of {space}: {flat.size} floats in {rows} values, "
                             f"expected {size} each")
        return np.ascontiguousarray(flat.reshape((rows, *shape)))
    raise ValueError(f"observations() reads boxes of bool, u8 or f32, not {space}")


def _is_arrow(column: Any) -> bool:
    return type(column).__module__.startswith("pyarrow")


def fame_binary(path: str | os.PathLike | None = None) -> Path:
    """The ``fame`` binary: ``path``, ``$FAME_BIN``, the one the wheel installed beside this Python
    (``scripts/build-wheel.sh``), ``$CARGO_TARGET_DIR/release/fame``, the workspace's
    ``target/release/fame``, or ``fame`` on ``PATH``. Raises ``FileNotFoundError`` naming where it looked."""
    candidates = []
    if path is not None:
        candidates.append(Path(path))
    if os.environ.get("FAME_BIN"):
        candidates.append(Path(os.environ["FAME_BIN"]))
    candidates.append(Path(sysconfig.get_path("scripts")) / "fame")
    if os.environ.get("CARGO_TARGET_DIR"):
        candidates.append(Path(os.environ["CARGO_TARGET_DIR"]) / "release" / "fame")
    for parent in Path(__file__).resolve().parents:
        if (parent / "Cargo.toml").exists() and (parent / "envs").is_dir():
            candidates.append(parent / "target" / "release" / "fame")
            break
    on_path = shutil.which("fame")
    if on_path:
        candidates.append(Path(on_path))
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    raise FileNotFoundError(
        "cannot find the fame binary (build it with `cargo build --release`); looked at "
        + (", ".join(str(c) for c in candidates) or "nothing")
        + ": set FAME_BIN"
    )


def metrics(runs: Iterable[str | os.PathLike] | str | os.PathLike, *, binary: str | os.PathLike | None = None,
            args: Iterable[str] = ()) -> dict[str, Any]:
    """The continual-RL metrics of ``runs`` from ``fame metrics --format json``: ``{"runs": [...],
    "methods": [...]}``, with ``"frame"``: a polars DataFrame of the per-run scalar fields, and ``"curves"``:
    one of every run's ``performance_curve`` points (its learner's average performance over all tasks and
    over those met so far, at each checkpoint, intermediate ones included), with the run's ``run`` and
    ``method``. ``args`` are passed on (e.g. ``["--reference", "runs/reset", "--curves", "eval"]``). Raises
    ``RuntimeError`` with fame's message on failure."""
    if isinstance(runs, (str, os.PathLike)):
        runs = [runs]
    cmd = [str(fame_binary(binary)), "metrics", *[str(r) for r in runs], "--format", "json", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
    out = json.loads(done.stdout)
    pl = _pl()
    rows = [{k: v for k, v in r.items() if not isinstance(v, (dict, list))} for r in out.get("runs", [])]
    out["frame"] = pl.DataFrame(rows)
    points = [{"run": r["run"], "method": r["method"], **p} for r in out.get("runs", []) for p in r.get("performance_curve", [])]
    out["curves"] = pl.DataFrame(points)
    return out
