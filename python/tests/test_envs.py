"""fame.envs: the native MinAtar games as gymnasium environments, against the Python minatar package; the
gymnasium bridge's ids from Python, against what the fame binary records of them."""

import subprocess
import sys
import time

import numpy as np
import pytest

# minatar imports matplotlib and seaborn only to display games (as envs/tests/minatar_oracle.py does).
sys.modules.setdefault("matplotlib", None)
sys.modules.setdefault("seaborn", None)

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import fame  # noqa: E402
from fame.envs import FameEnv, make, make_id  # noqa: E402

GAMES = ["breakout", "space_invaders", "freeway", "asterix", "seaquest"]
CHANNELS = {"breakout": 4, "space_invaders": 6, "freeway": 7, "asterix": 4, "seaquest": 10}


@pytest.mark.parametrize("game", GAMES)
def test_check_env(game):
    env = make(f"minatar/{game}")
    assert isinstance(env, gymnasium.Env)
    assert env.observation_space == gymnasium.spaces.Box(0, 1, (10, 10, CHANNELS[game]), bool)
    assert env.action_space == gymnasium.spaces.Discrete(6)
    check_env(env, skip_render_check=True)


def test_options_and_ids():
    env = make("minatar/breakout", sticky=0.0, ramping=False, actions="minimal", max_steps=300)
    assert env.fame_id == make("minatar/breakout?sticky=0&ramping=false&actions=minimal&max_steps=300").fame_id
    assert env.max_episode_steps == 300
    assert env.action_space == gymnasium.spaces.Discrete(3)
    assert make("minatar/freeway", obs="shared7").observation_space.shape == (10, 10, 7)
    assert make_id("minatar/breakout?sticky=0", ramping=True) == "minatar/breakout?sticky=0&ramping=true"
    assert fame.envs.check_id("minatar/breakout") == make("minatar/breakout").fame_id


def test_errors_are_python_exceptions():
    with pytest.raises(ValueError, match="unknown environment id `minatar/pong`"):
        make("minatar/pong")
    with pytest.raises(ValueError, match="sticky"):
        make("minatar/breakout", sticky=2)
    with pytest.raises(ValueError, match="unknown"):
        make("metaworld/no-such-task")
    env = make("minatar/breakout")
    with pytest.raises(ValueError, match="not in the action space"):
        env.step(6)
    with pytest.raises(ValueError):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="unknown task sequence"):
        fame.envs.sequence("no-such-sequence")
    env = make("minatar/freeway", max_steps=3)
    for _ in range(3):
        *_, truncated, _ = env.step(0)
    assert truncated
    with pytest.raises(RuntimeError, match="reset it first"):
        env.step(0)


def test_observations_are_fresh_arrays():
    env = make("minatar/breakout", sticky=0.0)
    first, _ = env.reset(seed=3)
    keep = first.copy()
    second, *_ = env.step(1)
    assert first is not second and second.flags.writeable and second.flags.c_contiguous
    assert np.array_equal(first, keep), "a later step must not change an earlier observation"


def _trajectory(env, seed, steps):
    rng = np.random.default_rng(seed + 1)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        a = int(rng.integers(env.action_space.n))
        obs, r, term, trunc, _ = env.step(a)
        out.append((obs, r, term, trunc))
        if term or trunc:
            out.append(env.reset()[0])
    return out


def _same(a, b):
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    if not isinstance(a, (tuple, list)):
        return a == b
    return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("game", GAMES)
def test_same_seed_same_trajectory(game):
    a = _trajectory(make(f"minatar/{game}"), 7, 500)
    b = _trajectory(make(f"minatar/{game}"), 7, 500)
    c = _trajectory(make(f"minatar/{game}"), 8, 500)
    assert _same(a, b)
    assert not _same(a, c)


@pytest.mark.parametrize("game", GAMES)
@pytest.mark.parametrize(
    "sticky,ramping,actions",
    [(0.1, True, "full"), (0.0, False, "minimal"), (0.5, True, "minimal")],
)
def test_matches_python_minatar(game, sticky, ramping, actions):
    """Step for step against minatar's own gymnasium environment (minatar.gym.BaseEnv), as
    envs/tests/minatar_differential.rs does against minatar.Environment: reset(seed=s) is
    Environment.seed(s); reset(), and the reset after a terminal continues the stream."""
    gym_mod = pytest.importorskip("minatar.gym")
    ref = gym_mod.BaseEnv(game, sticky_action_prob=sticky, difficulty_ramping=ramping,
                          use_minimal_action_set=actions == "minimal")
    env = make(f"minatar/{game}", sticky=sticky, ramping=ramping, actions=actions)
    assert env.action_space == ref.action_space
    assert env.observation_space == ref.observation_space
    for seed in (0, 123_456_789):
        rng = np.random.RandomState((seed + 1_000_003) % 2**32)
        obs, _ = env.reset(seed=seed)
        ref_obs, _ = ref.reset(seed=seed)
        assert np.array_equal(obs, ref_obs)
        episodes = 0
        for t in range(400):
            a = int(rng.randint(env.action_space.n))
            obs, r, term, trunc, _ = env.step(a)
            ref_obs, ref_r, ref_term, ref_trunc, _ = ref.step(a)
            where = f"{game} sticky={sticky} ramping={ramping} actions={actions} seed {seed} step {t}"
            assert (r, term, trunc) == (float(ref_r), bool(ref_term), ref_trunc), where
            assert obs.dtype == ref_obs.dtype and np.array_equal(obs, ref_obs), where
            if term:
                episodes += 1
                obs, _ = env.reset()
                ref_obs, _ = ref.reset()
                assert np.array_equal(obs, ref_obs), where + " (reset)"


def _fame_rate(env, actions):
    step, reset = env.step, env.reset
    reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = step(a)
        if terminated or truncated:
            reset()
    return len(actions) / (time.perf_counter() - start)


def _native_rate(native, actions):
    step, reset = native.step, native.reset
    reset(0)
    start = time.perf_counter()
    for a in actions:
        _, terminated, truncated, _ = step(a)
        if terminated or truncated:
            reset()
    return len(actions) / (time.perf_counter() - start)


def _minatar_rate(ref, actions):
    """minatar.Environment with what a gymnasium step returns: act, then state()."""
    act, state, reset = ref.act, ref.state, ref.reset
    ref.seed(0)
    reset()
    start = time.perf_counter()
    for a in actions:
        _, terminal = act(a)
        state()
        if terminal:
            reset()
    return len(actions) / (time.perf_counter() - start)


@pytest.mark.parametrize("game", GAMES)
def test_speed_against_python_minatar(game, capsys):
    """20,000 uniformly random steps (default options), resetting after terminals: printed, and fame must
    be faster."""
    minatar = pytest.importorskip("minatar")
    actions = np.random.default_rng(0).integers(6, size=20_000).tolist()
    fame_rate = _fame_rate(make(f"minatar/{game}"), actions)
    native_rate = _native_rate(fame.envs.NativeEnv(f"minatar/{game}"), actions)
    ref_rate = _minatar_rate(minatar.Environment(game), actions)
    with capsys.disabled():  # shown without -s
        print(f"\n{game}: fame.envs {fame_rate:,.0f} steps/s (NativeEnv without observations "
              f"{native_rate:,.0f}), minatar.Environment act+state {ref_rate:,.0f} steps/s: "
              f"fame.envs {fame_rate / ref_rate:.1f}x")
    assert fame_rate > ref_rate


def test_native_module():
    names = fame.envs.sequence_names()
    assert names and all(fame.envs.sequence(n) for n in names)
    assert fame.envs.MINATAR_IDS == [f"minatar/{g}" for g in GAMES]
    native = fame.envs.NativeEnv("minatar/breakout?sticky=0")
    assert native.obs_len == 400 and native.max_episode_steps is None
    buf = np.zeros((10, 10, 4), np.uint8)
    native.observation_into(buf)
    assert buf.tobytes() == native.observation()
    with pytest.raises(ValueError, match="400 one-byte items"):
        native.attach(np.zeros(399, np.bool_))
    with pytest.raises(ValueError, match="one-byte items"):
        native.attach(np.zeros(100, np.float32))
    ro = np.zeros(400, np.bool_)
    ro.flags.writeable = False
    with pytest.raises((ValueError, BufferError)):
        native.attach(ro)
    with pytest.raises(ValueError, match="C-contiguous"):
        native.observation_into(np.zeros((10, 10, 8), np.bool_)[:, :, ::2])


@pytest.mark.parametrize("id,steps", [("metaworld/reach", 600), ("ale/Breakout?mode=4", 400), ("gym/CartPole-v1", 300)])
def test_bridged_ids_play_as_the_fame_binary_records(fame_bin, tmp_path, id, steps):
    """The gymnasium bridge's ids from Python are the environments fame trains on: the same seed and actions
    give, step for step, the observations, rewards and flags that `fame rollout` (the bridge embedded in the
    binary) stores, across episode resets; Meta-World's info carries its success."""
    pq = pytest.importorskip("pyarrow.parquet")
    env = make(id)
    rng = np.random.default_rng(7)
    actions = [env.action_space.sample() if isinstance(env.action_space, gymnasium.spaces.Discrete) else
               rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(steps)]
    listed = tmp_path / "actions.txt"
    listed.write_text("".join((",".join(f"{v!r}" for v in a.tolist()) if isinstance(a, np.ndarray) else str(int(a))) + "\n"
                              for a in actions))
    out = tmp_path / "rollout.parquet"
    done = subprocess.run([str(fame_bin), "rollout", "--env", id, "--seed", "11", "--steps", str(steps),
                           "--actions", str(listed), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    stored = pq.read_table(out).to_pylist()
    assert len(stored) == steps
    obs, _ = env.reset(seed=11)
    dtype = env.observation_space.dtype
    resets = 0
    for k, (row, action) in enumerate(zip(stored, actions)):
        want = row["observation"]
        want = np.frombuffer(want, dtype=np.uint8) if isinstance(want, bytes) else np.asarray(want, dtype=np.float32)
        assert np.array_equal(obs.reshape(-1).astype(want.dtype), want), (id, k)
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.float32(reward) == np.float32(row["reward"]) and terminated == row["terminated"], (id, k)
        assert truncated == row["truncated"] or k == steps - 1, (id, k)
        assert ("success" in info) == id.startswith("metaworld/"), info
        if terminated or truncated:
            obs, _ = env.reset()
            resets += 1
    assert resets > 0 and obs.dtype == dtype, (id, resets)
