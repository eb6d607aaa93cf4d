"""A sweep directory (``fame sweep``) from Python: ``fame.open_sweep(path)``.

A sweep directory holds ``sweep.json`` (the grid, and every cell's values, config hash, status, node, seconds,
error and versions), ``configs/<cell>.toml`` and one run directory per cell, ``<cell>/``. :class:`Sweep` gives
the cells as one polars frame with the grid values as columns, each cell's :class:`fame.Run`, and any table of
every complete cell as one LazyFrame, the cell's grid values added as columns (``grid.<key>``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .runs import Run, _pl

__all__ = ["Sweep", "open_sweep"]


def _column_value(value: Any) -> Any:
    """A grid value as a frame column takes it: scalars as they are, lists and tables as their JSON text."""
    return value if isinstance(value, (str, int, float, bool)) else json.dumps(value)


class Sweep:
    """A sweep directory: its manifest, its cells and their runs."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        manifest = self.path / "sweep.json"
        if not manifest.is_file():
            raise FileNotFoundError(f"{self.path} is not a sweep directory: it has no sweep.json")
        self.manifest: dict[str, Any] = json.loads(manifest.read_text())

    def __repr__(self) -> str:
        return f"Sweep({str(self.path)!r})"

    @property
    def grid(self) -> dict[str, list[Any]]:
        """The grid: each key (a dotted config field) and its values."""
        return self.manifest["grid"]

    def cells(self):
        """One row per cell: ``cell`` (its name, the run directory's), the grid values as columns, ``status``,
        ``node``, ``seconds`` and ``error``."""
        pl = _pl()
        rows = [
            {"cell": c["name"], **{k: _column_value(v) for k, v in c["values"].items()},
             "status": c["status"], "node": c.get("node"), "seconds": c.get("seconds"), "error": c.get("error")}
            for c in self.manifest["cells"]
        ]
        return pl.DataFrame(rows)

    def runs(self, *, complete: bool = True) -> dict[str, Run]:
        """Each cell's run, by cell name (only the complete cells unless ``complete=False``; a cell that has
        not started has no run)."""
        return {
            c["name"]: Run(self.path / c["name"])
            for c in self.manifest["cells"]
            if (c["status"] == "complete" or not complete) and (self.path / c["name"] / "manifest.json").exists()
        }

    def table(self, name: str):
        """The table ``name`` (steps, episodes, evals, meta_buffer) of every complete cell as one polars
        LazyFrame, with the columns ``cell`` and ``grid.<key>`` for each grid key first (prefixed: a table
        has columns of its own such as ``seed``)."""
        pl = _pl()
        frames = []
        for c in self.manifest["cells"]:
            if c["status"] != "complete":
                continue
            values = [pl.lit(c["name"]).alias("cell")] + [pl.lit(_column_value(v)).alias(f"grid.{k}") for k, v in c["values"].items()]
            frames.append(Run(self.path / c["name"]).table(name).select(values + [pl.all()]))
        if not frames:
            raise FileNotFoundError(f"{self.path}: no cell of the sweep is complete")
        return pl.concat(frames, how="vertical_relaxed")


def open_sweep(path: str | os.PathLike) -> Sweep:
    """Opens the sweep directory at ``path`` (see :class:`Sweep`)."""
    return Sweep(path)
