"""The ALE pipeline of fame-envs' `ale/<Game>` ids, in Python: the reference the Rust side is checked
against (envs/tests/gym_bridge.rs) and timed beside (envs/examples/bridge_bench.rs).

Same calls to the same `ALEInterface` in the same order as envs/src/gym/ale.rs: noop reset, frame skip
with max-pooling of the last two grey screens, episodic life and fire reset as stable-baselines3's
wrappers do them, reward clipping, 84x84 area resize (exact integer weights, rounded half up), a stack of
4 frames. numpy only: OpenCV, which gymnasium's AtariPreprocessing needs, is not in the environment.

    python ale_reference.py trace '{"game": "Freeway", "mode": 0, "steps": 300, "seed": 0}'
        writes, for the reset and every step, a record: u8 kind (0 reset, 1 step), f64 reward,
        u8 terminated, u8 truncated, i16 lives, u8 soft (the reset continued the game), then the newest
        84x84 frame; and the whole first stack after the initial reset.
    python ale_reference.py bench '{"game": "Freeway"}' SECONDS
        prints {"steps": n, "seconds": s} for the pipeline and for the bare emulator calls.
"""

import json
import struct
import sys
import time

import ale_py
import gymnasium as gym
import numpy as np

SCREEN = 84
STACK = 4


def area_taps(n_in, n_out):
    """Integer overlap weights as taps (index and weight arrays of shape (K, n_out)): output i covers
    [i*n_in, (i+1)*n_in), input j covers [j*n_out, (j+1)*n_out); each output's weights sum to n_in.
    Unused taps have weight 0."""
    rows = []
    for i in range(n_out):
        lo, hi = i * n_in, (i + 1) * n_in
        js = range(lo // n_out, (hi - 1) // n_out + 1)
        rows.append([(j, min(hi, (j + 1) * n_out) - max(lo, j * n_out)) for j in js])
    k = max(len(r) for r in rows)
    index, weight = np.zeros((k, n_out), np.intp), np.zeros((k, n_out), np.int32)
    for i, row in enumerate(rows):
        for t, (j, w) in enumerate(row):
            index[t, i], weight[t, i] = j, w
    return index, weight


class AlePipeline:
    def __init__(self, game, mode=None, difficulty=None, sticky=0.25, clip_rewards=True,
                 episodic_life=True, fire_reset=True, noop_max=30, skip=4, frameskip=1,
                 full_action_space=False, seed=0):
        gym.register_envs(ale_py)
        kwargs = dict(frameskip=1, repeat_action_probability=sticky,
                      full_action_space=full_action_space)
        if mode is not None:
            kwargs["mode"] = mode
        if difficulty is not None:
            kwargs["difficulty"] = difficulty
        self.env = gym.make(f"ALE/{game}-v5", **kwargs).unwrapped
        self.ale = self.env.ale
        self.actions = list(self.env._action_set)
        meanings = self.env.get_action_meanings()
        self.fire = fire_reset and len(meanings) >= 3 and meanings[1] == "FIRE"
        self.clip_rewards, self.episodic_life = clip_rewards, episodic_life
        self.noop_max, self.skip, self.frameskip = noop_max, skip, frameskip
        h, w = self.ale.getScreenDims()
        self.screens = [np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8)]
        self.xi, self.xw = area_taps(w, SCREEN)
        self.yi, self.yw = area_taps(h, SCREEN)
        self.yw = self.yw[:, :, None]
        self.denominator = h * w
        self.frame = np.zeros((SCREEN, SCREEN), np.uint8)
        self.stack = np.zeros((STACK, SCREEN, SCREEN), np.uint8)
        self.lives, self.real_done, self.soft = 0, True, False
        self.noop = ale_py.Action.NOOP
        self.reset(seed=seed)

    def _pool(self, grabbed):
        screen = np.maximum(self.screens[0], self.screens[1]) if grabbed >= 2 else self.screens[0]
        screen = screen.astype(np.int32)
        rows = screen[:, self.xi[0]] * self.xw[0]
        for k in range(1, len(self.xi)):
            rows += screen[:, self.xi[k]] * self.xw[k]
        out = rows[self.yi[0]] * self.yw[0]
        for k in range(1, len(self.yi)):
            out += rows[self.yi[k]] * self.yw[k]
        self.frame[:] = (out + self.denominator // 2) // self.denominator

    def _skip_step(self, action):
        ale, reward, game_over, truncated, grabbed = self.ale, 0, False, False, 0
        for t in range(self.skip):
            for _ in range(self.frameskip):
                reward += ale.act(action)
            ended = ale.game_over()
            if ended:
                truncated = ale.game_truncated()
                game_over = ale.game_over(with_truncation=False)
            if t + 2 >= self.skip or ended:
                ale.getScreenGrayscale(self.screens[grabbed % 2])
                grabbed += 1
            if ended:
                break
        self._pool(grabbed)
        return reward, game_over, truncated

    def _hard_reset(self, seed):
        if seed is not None:
            self.env.reset(seed=seed)
        else:
            self.env.reset()
        if self.noop_max > 0:
            for _ in range(int(self.env.np_random.integers(1, self.noop_max + 1))):
                for _ in range(self.frameskip):
                    self.ale.act(self.noop)
                if self.ale.game_over():
                    self.env.reset()
        self.ale.getScreenGrayscale(self.screens[0])
        self._pool(1)

    def _life_reset(self, seed):
        if seed is not None or self.real_done or not self.episodic_life:
            self._hard_reset(seed)
        else:
            self.soft = True
            _, game_over, truncated = self._skip_step(self.noop)
            if game_over or truncated:
                self._hard_reset(None)
        self.lives = self.ale.lives()
        self.real_done = False

    def _life_step(self, action):
        reward, game_over, truncated = self._skip_step(action)
        self.real_done = game_over or truncated
        lives = self.ale.lives()
        life_lost = self.episodic_life and 0 < lives < self.lives
        self.lives = lives
        return reward, game_over or life_lost, truncated

    def reset(self, seed=None):
        self.soft = False
        self._life_reset(seed)
        if self.fire:
            for index in (1, 2):
                _, terminated, truncated = self._life_step(self.actions[index])
                if terminated or truncated:
                    self._life_reset(None)
        self.stack[:] = self.frame
        return self.stack

    def step(self, a):
        raw, terminated, truncated = self._life_step(self.actions[a])
        self.stack[:-1] = self.stack[1:]
        self.stack[-1] = self.frame
        reward = float(np.sign(raw)) if self.clip_rewards else float(raw)
        return self.stack, reward, terminated, truncated


def action_at(t, n):
    """The test's action sequence (the Rust side computes the same)."""
    return (t * 7 + t // 3) % n


def options(config):
    keys = ("mode", "difficulty", "sticky", "clip_rewards", "episodic_life", "fire_reset", "noop_max",
            "skip", "frameskip", "full_action_space")
    return {k: config[k] for k in keys if k in config}


def trace(config):
    env = AlePipeline(config["game"], seed=config.get("seed", 0), **options(config))
    out = sys.stdout.buffer
    n = len(env.actions)
    out.write(env.stack.tobytes())

    def record(kind, reward, terminated, truncated):
        out.write(struct.pack("<BdBBhB", kind, reward, terminated, truncated, env.ale.lives(), env.soft))
        out.write(env.frame.tobytes())

    record(0, 0.0, False, False)
    for t in range(config["steps"]):
        _, reward, terminated, truncated = env.step(action_at(t, n))
        record(1, reward, terminated, truncated)
        if terminated or truncated:
            env.reset()
            record(0, 0.0, False, False)


def bench(config, seconds):
    env = AlePipeline(config["game"], **options(config))
    n = len(env.actions)
    rng = np.random.default_rng(0)
    actions = [int(a) for a in rng.integers(0, n, 10_000)]
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions[:500]:
            _, _, terminated, truncated = env.step(a)
            if terminated or truncated:
                env.reset()
        steps += 500
    pipeline = {"steps": steps, "seconds": time.perf_counter() - start}
    # The floor: the emulator calls alone (4 frames, game-over checks, two screen grabs).
    ale, screen, acts = env.ale, env.screens[0], [env.actions[a] for a in actions[:500]]
    env.reset(seed=1)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in acts:
            for _ in range(4):
                ale.act(a)
                ale.game_over()
            ale.getScreenGrayscale(screen)
            ale.getScreenGrayscale(screen)
            if ale.game_over():
                ale.reset_game()
        steps += 500
    emulator = {"steps": steps, "seconds": time.perf_counter() - start}
    print(json.dumps({"pipeline": pipeline, "emulator": emulator}))


if __name__ == "__main__":
    command, config = sys.argv[1], json.loads(sys.argv[2])
    if command == "trace":
        trace(config)
    elif command == "bench":
        bench(config, float(sys.argv[3]))
    else:
        sys.exit(f"unknown command {command}")
