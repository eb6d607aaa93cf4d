"""The Python side of envs/examples/bridge_bench.rs: the same environments, with the same wrappers, stepped
from Python directly.

Usage: python bridge_bench.py ENV SECONDS, ENV one of cartpole, metaworld-reach, ale-freeway.

Actions are uniformly random and drawn in advance; an episode that ends is reset (Meta-World after 200
steps, as `metaworld/reach` truncates). Prints {"steps": ..., "seconds": ...} (and, for ALE, the same for
the bare emulator calls under "emulator").
"""

import json
import os
import sys
import time

import numpy as np

CHUNK = 500


def run(step, reset, actions, seconds):
    reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            if step(a):
                reset()
        steps += len(actions)
    return {"steps": steps, "seconds": time.perf_counter() - start}


def cartpole(seconds):
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    actions = [int(a) for a in np.random.default_rng(0).integers(0, 2, CHUNK)]

    def step(a):
        _, _, terminated, truncated, _ = env.step(a)
        return terminated or truncated

    return run(step, env.reset, actions, seconds)


def metaworld_reach(seconds):
    import metaworld

    env = metaworld.ALL_V3_ENVIRONMENTS_GOAL_HIDDEN["reach-v3-goal-hidden"](seed=0)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, 4).astype(np.float32) for _ in range(CHUNK)]
    t = [0]

    def step(a):
        _, _, _, _, info = env.step(a)
        info["success"]
        t[0] += 1
        return t[0] == 200

    def reset():
        t[0] = 0
        env.reset()

    return run(step, reset, actions, seconds)


def ale_freeway(seconds):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from ale_reference import AlePipeline

    env = AlePipeline("Freeway")
    actions = [int(a) for a in np.random.default_rng(0).integers(0, 3, CHUNK)]

    def step(a):
        _, _, terminated, truncated = env.step(a)
        return terminated or truncated

    result = run(step, env.reset, actions, seconds)
    # The floor: the emulator calls alone (4 frames with game-over checks, two screen grabs, lives).
    ale, screen = env.ale, env.screens[0]
    acts = [env.actions[a] for a in actions]

    def bare(a):
        for _ in range(4):
            ale.act(a)
            ale.game_over()
        ale.getScreenGrayscale(screen)
        ale.getScreenGrayscale(screen)
        ale.lives()
        return ale.game_over()

    result["emulator"] = run(bare, ale.reset_game, acts, seconds)
    return result


if __name__ == "__main__":
    name, seconds = sys.argv[1], float(sys.argv[2])
    bench = {"cartpole": cartpole, "metaworld-reach": metaworld_reach, "ale-freeway": ale_freeway}[name]
    print(json.dumps(bench(seconds)))
