"""fame: continual reinforcement learning, from Python.

- ``fame.envs.make(id, **options)``: fame's native environments (MinAtar) as ``gymnasium.Env`` objects,
  stepped in Rust (the same environments the trainers step and the pipeline records).
- ``fame.open_run(path)``: a run directory (see storage/README.md) as polars LazyFrames and plain records.

The native part is ``fame._native`` (python/src/lib.rs).
"""

from . import envs
from .envs import make
from .runs import Run, metrics, observations, open_run

__all__ = ["envs", "make", "open_run", "Run", "metrics", "observations"]
__version__ = "0.1.0"
