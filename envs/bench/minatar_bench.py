"""Steps per second of the Python MinAtar package, for envs/examples/minatar_bench.rs.

Usage: python minatar_bench.py SECONDS_PER_GAME

Plays each game with uniformly random actions (drawn in advance, so that drawing them is not timed) and
the package's defaults (sticky actions 0.1, ramping on); one step is `act(a)` plus `state()`, the
observation a learner needs, and an episode that ends is reset. Prints one JSON object per game:
{"game": ..., "steps": ..., "seconds": ...}.
"""

import json
import sys
import time

import numpy as np

# minatar imports matplotlib and seaborn only to display games; keeping them out saves start-up time.
sys.modules["matplotlib"] = None
sys.modules["seaborn"] = None
from minatar import Environment  # noqa: E402

GAMES = ["breakout", "space_invaders", "freeway", "asterix", "seaquest"]
CHUNK = 10_000


def main():
    budget = float(sys.argv[1])
    for game in GAMES:
        env = Environment(game)
        env.seed(0)
        env.reset()
        actions = np.random.RandomState(1).randint(6, size=CHUNK).tolist()
        steps = 0
        start = time.perf_counter()
        while time.perf_counter() - start < budget:
            for a in actions:
                _, terminal = env.act(a)
                env.state()
                if terminal:
                    env.reset()
            steps += CHUNK
        seconds = time.perf_counter() - start
        print(json.dumps({"game": game, "steps": steps, "seconds": seconds}), flush=True)


if __name__ == "__main__":
    main()
