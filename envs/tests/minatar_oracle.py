"""Reference trajectories of the Python MinAtar package, for envs/tests/minatar_differential.rs.

Usage: python minatar_oracle.py JOB_JSON > trace.bin

JOB_JSON names a game, the seeds, the number of steps per seed and the options:
  {"game": "breakout", "seeds": [0, 1], "steps": 5000, "sticky": 0.1, "ramping": true,
   "actions": "full" | "minimal", "policy": "random" | "guided", "after_terminal": 0}

For each seed the trajectory is the reference one: Environment(game, sticky, ramping); seed(seed);
reset(); then act(a) per step, and reset() after a terminal (after `after_terminal` further acts, which
the package answers with reward 0). A seed of 2^32 or more is passed as [seed & 0xFFFFFFFF, seed >> 32],
the array seed that fame's native MinAtar uses for it.

The trace is a sequence of fixed-size records, one per reset and one per act, with no separators:
  u8 kind (0 = reset, 1 = act), u8 action (index into the job's action set), i16 reward (little-endian),
  u8 terminal, then the observation as numpy.packbits of the (10, 10, C) bool array in C order.

Actions come from RandomState((seed + 1_000_003) % 2**32). The guided policy (full action set only) plays
a crude heuristic on the game's internal state, mixed with random actions, to reach the situations that
random play rarely does: cleared walls and waves, crossings, six-diver surfacings, enemy subs
running into bullets.
"""

import json
import sys

import numpy as np

# minatar imports matplotlib and seaborn only to display games; keeping them out saves seconds per run
# (the package then logs that it cannot render).
sys.modules["matplotlib"] = None
sys.modules["seaborn"] = None
from minatar import Environment  # noqa: E402


def guided(game, env, rng):
    """A full-set action (n l u r d f = 0..5) that keeps the episode going and scores."""
    g = env.env
    if game == "breakout":
        # Following the ball without noise (sticky actions add some) clears whole walls.
        return 1 if g.ball_x < g.pos else 3 if g.ball_x > g.pos else 0
    if rng.rand() < 0.2:
        return rng.randint(6)
    if game == "space_invaders":
        return 5 if g.shot_timer == 0 else rng.choice([1, 3])
    if game == "freeway":
        return 2
    if game == "seaquest":
        # Surface when full or short of oxygen, hunt enemy subs in the sub's row, else fetch divers.
        if g.sub_y > 0 and (g.diver_count >= 6 or (g.oxygen < 40 and g.diver_count > 0)):
            return 2
        if g.sub_y == 0:
            return 4
        in_row = [s for s in g.e_subs if s[1] == g.sub_y]
        if in_row:
            target = in_row[0]
            if (target[0] > g.sub_x) == g.sub_or:
                return 5
            return 3 if target[0] > g.sub_x else 1
        if g.e_subs and rng.rand() < 0.5:
            return 2 if g.e_subs[0][1] < g.sub_y else 4
        if g.divers:
            d = min(g.divers, key=lambda d: abs(d[1] - g.sub_y) + abs(d[0] - g.sub_x))
            if d[1] != g.sub_y:
                return 2 if d[1] < g.sub_y else 4
            return 1 if d[0] < g.sub_x else 3
        return rng.choice([1, 3, 5])
    return rng.randint(6)


def main():
    job = json.loads(sys.argv[1])
    game = job["game"]
    out = sys.stdout.buffer
    for seed in job["seeds"]:
        env = Environment(game, sticky_action_prob=job["sticky"], difficulty_ramping=job["ramping"])
        env.seed(seed if seed < 2**32 else [seed & 0xFFFFFFFF, seed >> 32])
        env.reset()
        action_set = env.minimal_action_set() if job["actions"] == "minimal" else list(range(6))
        rng = np.random.RandomState((seed + 1_000_003) % 2**32)
        trace = bytearray()

        def record(kind, action, reward, terminal):
            trace.extend(bytes([kind, action]))
            trace.extend(int(reward).to_bytes(2, "little", signed=True))
            trace.append(int(terminal))
            trace.extend(np.packbits(env.state()).tobytes())

        record(0, 0, 0, False)
        after = 0
        if job["policy"] == "guided":
            actions = (guided(game, env, rng) for _ in range(job["steps"]))
        else:
            actions = rng.randint(len(action_set), size=job["steps"]).tolist()
        for index_in_set in actions:
            reward, terminal = env.act(action_set[index_in_set])
            record(1, index_in_set, reward, terminal)
            if terminal:
                if after == job["after_terminal"]:
                    env.reset()
                    after = 0
                    record(0, 0, 0, False)
                else:
                    after += 1
        out.write(trace)
    out.flush()


if __name__ == "__main__":
    main()
