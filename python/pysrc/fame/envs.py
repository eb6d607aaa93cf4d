"""fame's environments as gymnasium environments.

``make("minatar/breakout", sticky=0.0)`` builds the native MinAtar game of the fame id
``minatar/breakout?sticky=0.0`` (ids and options: envs/README.md) and wraps it in :class:`FameEnv`, a
``gymnasium.Env``:

- ``observation_space``: ``Box(0, 1, (10, 10, C), bool)``, as the Python ``minatar`` package's gymnasium
  environments (``MinAtar/Breakout-v0``, ...) declare it; observations are fresh ``numpy`` bool arrays of that
  shape (C order), the same values as ``minatar.Environment.state()``.
- ``action_space``: ``Discrete(6)`` (``actions=full``, default) or the game's minimal set
  (``actions=minimal``), indices mapped to the full set as ``MinAtar/<Game>-v1`` does.
- ``reset(seed=s)`` is ``Environment.seed(s); Environment.reset()``; ``reset()`` continues the random stream.
  A made environment is already reset as by ``reset(seed=0)``.
- ``step(a)`` returns ``(obs, reward, terminated, truncated, info)``; ``truncated`` comes from the id's
  ``max_steps=N`` (stepping again without a reset raises ``RuntimeError``); ``info`` is ``{}``, or
  ``{"success": bool}`` for tasks that define success (Meta-World).

The gymnasium bridge's ids work too, exactly as fame trains on them: ``make("metaworld/reach")`` (Meta-World
with fame's seeding, episode length and success), ``make("ale/Freeway?mode=1")`` (ALE with fame's frame
processing: 4 stacked 84x84 grey frames, uint8), ``make("gym/CartPole-v1")``. They run in this interpreter
with its packages (``metaworld``, ``ale-py``, ``gymnasium``); a missing one raises ``ImportError`` naming it.
So a policy exported by ``fame export`` (ONNX) sees in Python the observations it was trained on.

Bad ids, options and actions raise ``ValueError`` with fame's message.
"""

from __future__ import annotations

import json
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _native
from ._native import MINATAR_IDS, NativeEnv, check_id, sequence, sequence_names

__all__ = ["FameEnv", "make", "make_id", "MINATAR_IDS", "check_id", "sequence", "sequence_names", "NativeEnv"]


def _option_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def make_id(id: str, **options: Any) -> str:
    """The fame id of ``id`` with ``options`` appended as ``key=value`` (booleans as ``true``/``false``)."""
    if not options:
        return id
    query = "&".join(f"{key}={_option_value(value)}" for key, value in options.items())
    return f"{id}&{query}" if "?" in id else f"{id}?{query}"


def _space(text: str) -> spaces.Space:
    space = json.loads(text)
    if space["kind"] == "discrete":
        return spaces.Discrete(int(space["n"]))
    if space["kind"] == "box":
        dtype = {"bool": np.bool_, "u8": np.uint8, "f32": np.float32}[space["dtype"]]

        def bound(b: Any) -> Any:
            if isinstance(b, list):
                return np.array([float(v) for v in b], dtype=np.float64).reshape(space["shape"]).astype(dtype)
            return dtype(float(b)) if dtype is not np.bool_ else float(b)

        return spaces.Box(bound(space["low"]), bound(space["high"]), shape=tuple(space["shape"]), dtype=dtype)
    raise ValueError(f"unknown space kind in {text}")


class FameEnv(gymnasium.Env):
    """A fame environment (``fame._native.NativeEnv``) as a ``gymnasium.Env``; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, id: str, **options: Any) -> None:
        self._native = NativeEnv(make_id(id, **options))
        self.fame_id: str = self._native.id
        self.observation_space = _space(self._native.observation_space)
        self.action_space = _space(self._native.action_space)
        self.max_episode_steps: int | None = self._native.max_episode_steps
        self.render_mode = None
        # The native side writes every observation into this array; reset and step return copies of it.
        self._obs = np.zeros(self.observation_space.shape, dtype=self.observation_space.dtype)
        self._native.attach(self._obs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Starts an episode: ``seed`` restarts the environment's random stream, None continues it."""
        if seed is not None and not 0 <= seed < 2**64:
            raise ValueError(f"seed must be an integer in [0, 2**64), got {seed}")
        super().reset(seed=seed)
        self._native.reset(seed)
        return self._obs.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict]:
        if isinstance(self.action_space, spaces.Box):
            action = np.asarray(action, dtype=np.float32).reshape(-1).tolist()
        elif isinstance(action, np.ndarray):
            action = int(action)
        reward, terminated, truncated, success = self._native.step(action)
        return self._obs.copy(), reward, terminated, truncated, {} if success is None else {"success": success}

    def __repr__(self) -> str:
        return f"FameEnv({self.fame_id!r})"

    __str__ = __repr__


def make(id: str, **options: Any) -> FameEnv:
    """A fame environment as a ``gymnasium.Env``: ``make("minatar/breakout", sticky=0.0, max_steps=300)``.

    ``id`` is a fame id (``minatar/<game>``, ``metaworld/<task>``, ``ale/<Game>``, ``gym/<id>``, options
    after ``?``); keyword options are appended to it. Raises ``ValueError`` for an unknown id or a bad
    option, ``ImportError`` when a bridged id's Python package is missing.
    """
    return FameEnv(id, **options)
