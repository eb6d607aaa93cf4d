"""PyTorch DQN with the FAME paper's settings, for a side-by-side speed comparison with fame's Rust DQN.

Network: Conv2d(7 -> 32, 3x3, stride 1) + ReLU, flatten (32 * 8 * 8 = 2048), Linear(2048 -> 256) + ReLU,
Linear(256 -> 6). Batch 64, replay 100,000 (uint8 arrays, sampled uniformly with replacement), one update per
environment step from 64 transitions on, target copy every 1,000 steps, gamma 0.99, epsilon 0.1, MSE loss,
Adam lr 1e-5 (betas 0.9/0.999, eps 1e-8). Observations: MinAtar breakout's 4 channels padded with zeros to 7
(fame's `minatar/breakout?obs=shared7`: own channels first, the rest zero), 6 actions.

Modes:
  env STEPS      steps the Python `minatar` breakout with the full DQN loop; prints env steps/s incl. updates.
  update N       fills the replay with 10,000 random 0/1 observations (density 0.1) and times N updates on it
                 (after 20 warm-up updates); prints ms per update, and the split forward+loss / backward / Adam.

  python dqn_torch.py MODE COUNT [--threads T] [--seed S]
"""

import argparse
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from machine import machine_line  # noqa: E402

H, W, C, A = 10, 10, 7, 6
BATCH, CAPACITY, TARGET_EVERY, GAMMA, EPS, LR = 64, 100_000, 1_000, 0.99, 0.1, 1e-5


class QNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(C, 32, 3, 1)
        self.fc = nn.Linear(32 * (H - 2) * (W - 2), 256)
        self.head = nn.Linear(256, A)

    def forward(self, x):
        x = F.relu(self.conv(x))
        x = F.relu(self.fc(x.flatten(1)))
        return self.head(x)


class Replay:
    def __init__(self, capacity, rng):
        self.obs = np.zeros((capacity, C, H, W), np.uint8)
        self.next = np.zeros((capacity, C, H, W), np.uint8)
        self.act = np.zeros(capacity, np.int64)
        self.rew = np.zeros(capacity, np.float32)
        self.term = np.zeros(capacity, np.float32)
        self.n, self.i, self.cap, self.rng = 0, 0, capacity, rng

    def push(self, o, a, r, o2, t):
        i = self.i
        self.obs[i], self.next[i], self.act[i], self.rew[i], self.term[i] = o, o2, a, r, t
        self.i = (i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, b):
        idx = self.rng.integers(0, self.n, b)
        return (
            torch.from_numpy(self.obs[idx]).float(),
            torch.from_numpy(self.act[idx]),
            torch.from_numpy(self.rew[idx]),
            torch.from_numpy(self.next[idx]).float(),
            torch.from_numpy(self.term[idx]),
        )


class Learner:
    def __init__(self, seed):
        torch.manual_seed(seed)
        self.online, self.target = QNet(), QNet()
        self.target.load_state_dict(self.online.state_dict())
        self.opt = torch.optim.Adam(self.online.parameters(), lr=LR, betas=(0.9, 0.999), eps=1e-8)
        self.times = np.zeros(3)

    def update(self, batch, split=False):
        s, a, r, s2, t = batch
        t0 = time.perf_counter()
        with torch.no_grad():
            y = r + (1.0 - t) * GAMMA * self.target(s2).max(1).values
        q = self.online(s).gather(1, a.unsqueeze(1)).squeeze(1)
        loss = F.mse_loss(q, y)
        t1 = time.perf_counter()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        t2 = time.perf_counter()
        self.opt.step()
        t3 = time.perf_counter()
        if split:
            self.times += (t1 - t0, t2 - t1, t3 - t2)
        return loss.item()

    def sync(self):
        self.target.load_state_dict(self.online.state_dict())


def shared7(state):
    """MinAtar (10, 10, 4) bool state -> (7, 10, 10) uint8, own channels first."""
    out = np.zeros((C, H, W), np.uint8)
    out[: state.shape[2]] = np.transpose(state, (2, 0, 1))
    return out


def run_env(steps, seed):
    from minatar import Environment

    rng = np.random.default_rng(seed)
    env = Environment("breakout")
    env.seed(seed)
    env.reset()
    learner, replay = Learner(seed), Replay(CAPACITY, rng)
    o = shared7(env.state())
    ret, episodes, updates = 0.0, 0, 0
    start = time.perf_counter()
    for step in range(1, steps + 1):
        if rng.random() < EPS:
            a = int(rng.integers(A))
        else:
            with torch.no_grad():
                a = int(learner.online(torch.from_numpy(o).float().unsqueeze(0)).argmax(1))
        r, done = env.act(a)
        o2 = shared7(env.state())
        replay.push(o, a, r, o2, float(done))
        ret += r
        if replay.n >= BATCH:
            learner.update(replay.sample(BATCH))
            updates += 1
        if step % TARGET_EVERY == 0:
            learner.sync()
        if done:
            env.reset()
            o2 = shared7(env.state())
            episodes += 1
        o = o2
    secs = time.perf_counter() - start
    print(f"torch env: {steps} steps in {secs:.2f} s: {steps / secs:.1f} env steps/s incl. {updates} updates; "
          f"{episodes} episodes, threads {torch.get_num_threads()}")


def run_update(n, seed):
    rng = np.random.default_rng(seed)
    learner, replay = Learner(seed), Replay(10_000, rng)
    for _ in range(10_000):
        o = (rng.random((C, H, W)) < 0.1).astype(np.uint8)
        o2 = (rng.random((C, H, W)) < 0.1).astype(np.uint8)
        replay.push(o, int(rng.integers(A)), float(rng.random() < 0.05), o2, float(rng.random() < 0.01))
    for _ in range(20):
        learner.update(replay.sample(BATCH))
    learner.times[:] = 0
    start = time.perf_counter()
    for i in range(n):
        learner.update(replay.sample(BATCH), split=True)
        if (i + 1) % TARGET_EVERY == 0:
            learner.sync()
    secs = time.perf_counter() - start
    f, b, o = learner.times * 1e3 / n
    print(f"torch update: {n} updates in {secs:.2f} s: {secs * 1e3 / n:.3f} ms/update "
          f"(forward+loss {f:.3f}, backward {b:.3f}, adam {o:.3f}; rest is sampling), threads {torch.get_num_threads()}")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["env", "update"])
    p.add_argument("count", type=int)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    print(machine_line())
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    (run_env if args.mode == "env" else run_update)(args.count, args.seed)


if __name__ == "__main__":
    main()
