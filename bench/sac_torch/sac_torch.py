"""PyTorch SAC with the FAME paper's Meta-World settings, for a side-by-side speed comparison with fame's SAC.

The same networks and update as trainers/src/sac.rs (CleanRL's sac_continuous_action.py order): actor
obs(39) -> 256 -> 256 -> (mean, log-std) x 4 with ReLU, log-std squashed into [-5, 2]; twin critics
concat(obs, action) -> 256 -> 256 -> 1; orthogonal weights, zero biases; Adam lr 1e-4 for actor, critics
and log-alpha; gamma 0.99, tau 0.005 (Polyak after every update), batch 256, learned temperature with target
entropy -|A|. One update = critic step, actor step, temperature step, target update.

Modes:
  update N   fills a replay of 10,000 random transitions and times N updates after 20 warm-up updates;
             prints ms per update.
  env STEPS  steps Meta-World reach-v3 (goal hidden) with one update per step after 1,000 random steps;
             prints env steps/s incl. updates of the updating phase (steps after the first 1,000; needs
             metaworld in this venv: pip install metaworld==3.1.1 "gymnasium[mujoco]==1.4.0" mujoco==3.3.0).

  python sac_torch.py MODE COUNT [--threads T] [--hidden H] [--batch B]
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

OBS, ACT = 39, 4
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def mlp(inp, hidden, out):
    layers = [nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out)]
    for m in layers:
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight, 1.0)
            nn.init.zeros_(m.bias)
    return nn.Sequential(*layers)


class Actor(nn.Module):
    def __init__(self, hidden):
        super().__init__()
        self.trunk = mlp(OBS, hidden, 2 * ACT)

    def forward(self, obs):
        out = self.trunk(obs)
        mean, raw = out[:, :ACT], out[:, ACT:]
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1)
        return mean, log_std

    def sample(self, obs):
        mean, log_std = self(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        a = torch.tanh(u)
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(1)
        log_prob -= (2 * (np.log(2) - u - F.softplus(-2 * u))).sum(1)
        return a, log_prob


class Sac:
    def __init__(self, hidden, batch):
        self.batch = batch
        self.actor = Actor(hidden)
        self.q1, self.q2 = mlp(OBS + ACT, hidden, 1), mlp(OBS + ACT, hidden, 1)
        self.q1_t, self.q2_t = mlp(OBS + ACT, hidden, 1), mlp(OBS + ACT, hidden, 1)
        self.q1_t.load_state_dict(self.q1.state_dict())
        self.q2_t.load_state_dict(self.q2.state_dict())
        self.log_alpha = torch.tensor([np.log(0.1)], requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-4)
        self.critic_opt = torch.optim.Adam(list(self.q1.parameters()) + list(self.q2.parameters()), lr=1e-4)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=1e-4)

    def update(self, obs, act, rew, nxt, term):
        alpha = self.log_alpha.exp().item()
        with torch.no_grad():
            a2, lp2 = self.actor.sample(nxt)
            x2 = torch.cat([nxt, a2], 1)
            q_t = torch.min(self.q1_t(x2), self.q2_t(x2)).squeeze(1) - alpha * lp2
            y = rew + 0.99 * (1 - term) * q_t
        x = torch.cat([obs, act], 1)
        critic = F.mse_loss(self.q1(x).squeeze(1), y) + F.mse_loss(self.q2(x).squeeze(1), y)
        self.critic_opt.zero_grad()
        critic.backward()
        self.critic_opt.step()
        a, lp = self.actor.sample(obs)
        xa = torch.cat([obs, a], 1)
        q = torch.min(self.q1(xa), self.q2(xa)).squeeze(1)
        actor = (alpha * lp - q).mean()
        self.actor_opt.zero_grad()
        actor.backward()
        self.actor_opt.step()
        alpha_loss = -(self.log_alpha * (lp.detach() + -ACT)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        with torch.no_grad():
            for net, tgt in ((self.q1, self.q1_t), (self.q2, self.q2_t)):
                for p, pt in zip(net.parameters(), tgt.parameters()):
                    pt.mul_(0.995).add_(p, alpha=0.005)


class Replay:
    def __init__(self, capacity):
        self.obs = np.zeros((capacity, OBS), np.float32)
        self.act = np.zeros((capacity, ACT), np.float32)
        self.rew = np.zeros(capacity, np.float32)
        self.nxt = np.zeros((capacity, OBS), np.float32)
        self.term = np.zeros(capacity, np.float32)
        self.n, self.i, self.cap = 0, 0, capacity

    def push(self, o, a, r, n, t):
        self.obs[self.i], self.act[self.i], self.rew[self.i], self.nxt[self.i], self.term[self.i] = o, a, r, n, t
        self.i = (self.i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, rng, b):
        idx = rng.integers(0, self.n, b)
        return tuple(torch.from_numpy(x[idx]) for x in (self.obs, self.act, self.rew, self.nxt, self.term))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["update", "env"])
    p.add_argument("count", type=int)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--batch", type=int, default=256)
    args = p.parse_args()
    print(machine_line())
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    sac = Sac(args.hidden, args.batch)
    if args.mode == "update":
        rb = Replay(10_000)
        for _ in range(10_000):
            rb.push(rng.normal(size=OBS), rng.uniform(-1, 1, ACT), rng.normal(), rng.normal(size=OBS), 0.0)
        for _ in range(20):
            sac.update(*rb.sample(rng, args.batch))
        t = time.perf_counter()
        for _ in range(args.count):
            sac.update(*rb.sample(rng, args.batch))
        ms = (time.perf_counter() - t) * 1e3 / args.count
        print(f"torch SAC update (hidden {args.hidden}, batch {args.batch}, {args.threads} thread(s)): {ms:.2f} ms per update")
    else:
        import metaworld

        env = metaworld.ALL_V3_ENVIRONMENTS_GOAL_HIDDEN["reach-v3-goal-hidden"](seed=0)
        rb = Replay(max(args.count, 1000))
        obs, _ = env.reset()
        steps_in_ep = 0
        t = time.perf_counter()
        for step in range(args.count):
            if step < 1000:
                a = rng.uniform(-1, 1, ACT).astype(np.float32)
            else:
                with torch.no_grad():
                    a = sac.actor.sample(torch.from_numpy(obs.astype(np.float32))[None])[0][0].numpy()
            nxt, r, term, trunc, _ = env.step(a)
            steps_in_ep += 1
            rb.push(obs, a, r / 500.0, nxt, float(term))
            obs = nxt
            if term or trunc or steps_in_ep >= 200:
                obs, _ = env.reset()
                steps_in_ep = 0
            if step == 999:
                t = time.perf_counter()
            if step >= 1000:
                sac.update(*rb.sample(rng, args.batch))
        rate = (args.count - 1000) / (time.perf_counter() - t)
        print(f"torch SAC on reach-v3 ({args.threads} thread(s)): {rate:.1f} env steps/s incl. updates (after 1,000 random steps)")


if __name__ == "__main__":
    main()
