"""Fixtures shared by the tests that need the fame binary: the binary itself and a tiny two-task FAME run."""

import subprocess
from pathlib import Path

import pytest

from fame.runs import fame_binary

# A two-task FAME run on MinAtar (a few seconds): warm-up, checkpoints, meta buffers, integration, evaluations.
TINY_MINATAR = """
name = "tiny"
seed = 3
sequence = ["minatar/breakout?obs=shared7", "minatar/freeway?obs=shared7"]
steps_per_task = 1200

[learner]
preset = "minatar"
learning_starts = 200
epsilon = 0.1
lr = 0.001

[warmup]
steps = 150
bc_steps = 400

[meta]
last_n = 500
epochs = 3

[eval]
episodes = 3
episode_cap = 60
"""


def find_binary() -> Path:
    """$FAME_BIN, $CARGO_TARGET_DIR/release/fame, target/release/fame, then the shared build cache; skips the
    calling test when there is none."""
    try:
        return fame_binary()
    except FileNotFoundError:
        fallback = Path("/root/.cache/fame-target/release/fame")
        if fallback.is_file():
            return fallback
        pytest.skip("no fame binary: build it (cargo build --release) or set FAME_BIN to run these tests")


def fame_run(binary: Path, config_text: str, root: Path, name: str = "run") -> Path:
    """`fame run` of the config `config_text` into `root/name`; fails the test with fame's stderr."""
    config = root / f"{name}.toml"
    config.write_text(config_text)
    out = root / name
    done = subprocess.run([str(binary), "run", str(config), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="session")
def fame_bin() -> Path:
    """The fame binary (the test skips without one)."""
    return find_binary()


@pytest.fixture(scope="session")
def make_run(fame_bin):
    """``make_run(config_text, root, name="run")``: `fame run` of a config into ``root/name`` (see fame_run)."""
    return lambda config_text, root, name="run": fame_run(fame_bin, config_text, root, name)


@pytest.fixture(scope="session")
def minatar_run(fame_bin, tmp_path_factory) -> Path:
    """The tiny MinAtar FAME run of TINY_MINATAR, made once per session. Tests that write into a run (jobs,
    variants, exports) work on a copy of it."""
    return fame_run(fame_bin, TINY_MINATAR, tmp_path_factory.mktemp("minatar"))
