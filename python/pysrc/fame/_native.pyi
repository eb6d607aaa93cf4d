"""Type stubs of ``fame._native`` (python/src/lib.rs): fame's native environments, stepped from Python."""

from collections.abc import Sequence
from typing import Final

from typing_extensions import Buffer

MINATAR_IDS: Final[list[str]]
"""The ids of the native MinAtar games: minatar/breakout, minatar/space_invaders, ..."""

class NativeEnv:
    """A fame environment built from an id, e.g. ``minatar/breakout?sticky=0.1&max_steps=300``, or one of
    the gymnasium bridge (``metaworld/reach``, ``ale/Freeway?mode=1``, ``gym/CartPole-v1``), which runs in
    this interpreter with its packages.

    Already reset, as by ``reset(0)``. Observations are the values of the observation space in C order: one
    byte each (MinAtar's 0/1 planes, ALE's frames) or one float32 each. Raises ``ValueError`` (with fame's
    message) for an unknown id or a bad option, ``ImportError`` for a bridged id whose package is missing.
    """

    def __init__(self, id: str) -> None: ...
    @property
    def id(self) -> str:
        """The canonical id: ``NativeEnv(env.id)`` builds the same environment."""
    @property
    def observation_space(self) -> str:
        """The observation space as JSON: ``{"kind":"box","shape":[10,10,4],"dtype":"bool","low":0,"high":1}``."""
    @property
    def action_space(self) -> str:
        """The action space as JSON: ``{"kind":"discrete","n":6}``."""
    @property
    def max_episode_steps(self) -> int | None:
        """The time limit the environment applies itself (``max_steps=N``), or None."""
    @property
    def obs_len(self) -> int:
        """The number of values of an observation."""
    def attach(self, buffer: Buffer | None) -> None:
        """Attaches a writable C-contiguous buffer of ``obs_len`` values of the observation's dtype (a bool or
        uint8 NumPy array, or float32) that every ``reset`` and ``step`` fills with the observation (written at once); None detaches.
        Raises ``ValueError`` for a read-only buffer or one of the wrong size or layout."""
    def reset(self, seed: int | None = None) -> None:
        """Starts an episode: a seed (0 to 2**64 - 1) restarts the random stream, None continues it."""
    def step(self, action: int | Sequence[float]) -> tuple[float, bool, bool, bool | None]:
        """One step with an integer (discrete space) or a sequence of floats (box): ``(reward, terminated,
        truncated, success)``, ``success`` None where the task defines none; the observation goes to the
        attached buffer.
        Raises ``ValueError`` for an action outside the space, ``RuntimeError`` when stepping an episode
        that ``max_steps`` truncated without a reset."""
    def observation(self) -> bytes:
        """The current observation's values as new bytes (float32 in the machine's byte order)."""
    def observation_into(self, buffer: Buffer) -> None:
        """Copies the current observation into a writable buffer that ``attach`` would accept."""

def check_id(id: str) -> str:
    """The canonical form of an id, checked without building the environment (``ValueError`` if bad)."""

def sequence(name: str) -> list[str]:
    """The environment ids of a named task sequence of the paper (``ValueError`` for an unknown name)."""

def sequence_names() -> list[str]:
    """The names of the paper's task sequences."""
