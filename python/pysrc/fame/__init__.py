"""fame: continual reinforcement learning, from Python.

- ``fame.envs.make(id, **options)``: fame's native environments (MinAtar) as ``gymnasium.Env`` objects,
  stepped in Rust (the same environments the trainers step and the pipeline records).
- ``fame.open_run(path)``: a run directory (see storage/README.md) as polars LazyFrames and plain records.
- ``fame.open_sweep(path)``: a sweep directory (``fame sweep``): its cells as one polars frame with the grid
  values as columns, each cell's ``Run``, and any table of every cell as one LazyFrame.
- ``fame.curate``, ``fame.integrate``, ``fame.export``, ``fame.evaluate``: the batch jobs over a run directory
  (``fame curate``/``integrate``/``export``/``eval``), run by the ``fame`` binary as a subprocess (the GIL is
  released while one runs); each returns a ``fame.JobResult`` with the ``Run`` written and the text summary.
- ``fame.export_dataset(run, out, format="hf" | "minari")``: the run as a Hugging Face or Minari dataset.

The native part is ``fame._native`` (python/src/lib.rs).
"""

from . import envs, jobs
from .envs import make
from .jobs import (
    JobDataError,
    JobError,
    JobNotFoundError,
    JobRefusedError,
    JobResult,
    JobRuntimeError,
    JobValueError,
    curate,
    evaluate,
    export,
    export_dataset,
    integrate,
)
from .runs import Run, metrics, observations, open_run
from .sweeps import Sweep, open_sweep

__all__ = [
    "envs",
    "jobs",
    "make",
    "open_run",
    "Run",
    "open_sweep",
    "Sweep",
    "metrics",
    "observations",
    "curate",
    "integrate",
    "export",
    "evaluate",
    "export_dataset",
    "JobResult",
    "JobError",
    "JobValueError",
    "JobNotFoundError",
    "JobRuntimeError",
    "JobRefusedError",
    "JobDataError",
]
__version__ = "0.1.0"
