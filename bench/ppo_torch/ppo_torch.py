"""PyTorch side of the PPO update-speed comparison (docs/BENCHMARKS.md): CleanRL's ppo_atari update with the
paper's settings (Nature CNN, 8 envs x 128 steps, 4 epochs x 4 minibatches of 256, clip 0.1, clipped value
loss, entropy 0.01, value 0.5, Adam lr 2.5e-4 eps 1e-5, gradient norm 0.5) on random (4, 84, 84) byte frames,
timed the way `cargo run --release -p fame-trainers --example ppo_update_bench` times fame's.

    bench/.venv-torch/bin/python bench/ppo_torch/ppo_torch.py [UPDATES] [--threads T]
    bench/.venv-torch/bin/python bench/ppo_torch/ppo_torch.py --loop STEPS [--game Freeway] [--threads T]

`--loop`: CleanRL's whole training loop instead (8 environments stepped in turn, one forward per step
without gradients, an update every 128 steps; GAE with the episode ends), on the Python ALE pipeline of
`envs/bench/ale_reference.py` (the same preprocessing as fame's `ale/<Game>` ids, the reference fame's
tests compare against frame for frame), timed as `fame train --env ale/<Game>?mode=0 --algo ppo --preset
paper` reports its training loop: environment steps per second, environments made beforehand. Needs
gymnasium and ale-py in the venv (bench/ppo_torch/requirements.txt).
"""
import argparse
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn
from torch.distributions.categorical import Categorical

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from machine import machine_line  # noqa: E402


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, actions):
        super().__init__()
        self.network = nn.Sequential(
            layer_init(nn.Conv2d(4, 32, 8, stride=4)), nn.ReLU(),
            layer_init(nn.Conv2d(32, 64, 4, stride=2)), nn.ReLU(),
            layer_init(nn.Conv2d(64, 64, 3, stride=1)), nn.ReLU(),
            nn.Flatten(), layer_init(nn.Linear(64 * 7 * 7, 512)), nn.ReLU(),
        )
        self.actor = layer_init(nn.Linear(512, actions), std=0.01)
        self.critic = layer_init(nn.Linear(512, 1), std=1)

    def get_action_and_value(self, x, action=None):
        hidden = self.network(x / 255.0)
        probs = Categorical(logits=self.actor(hidden))
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action), probs.entropy(), self.critic(hidden)


def ppo_update(agent, opt, rng, obs, actions, logprobs, values, b_adv, b_ret, epochs=4, minibatch=256):
    """CleanRL's update of one rollout (flattened), with the paper's settings."""
    batch = obs.shape[0]
    inds = np.arange(batch)
    for _ in range(epochs):
        rng.shuffle(inds)
        for start in range(0, batch, minibatch):
            mb = inds[start:start + minibatch]
            _, newlogprob, entropy, newvalue = agent.get_action_and_value(obs[mb], actions[mb])
            ratio = (newlogprob - logprobs[mb]).exp()
            mb_adv = b_adv[mb]
            mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
            pg_loss = torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 0.9, 1.1)).mean()
            newvalue = newvalue.view(-1)
            v_unclipped = (newvalue - b_ret[mb]) ** 2
            v_clipped = values[mb] + torch.clamp(newvalue - values[mb], -0.1, 0.1)
            v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - b_ret[mb]) ** 2).mean()
            loss = pg_loss - 0.01 * entropy.mean() + 0.5 * v_loss
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
            opt.step()


def training_loop(steps, game, threads):
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "envs", "bench"))
    from ale_reference import AlePipeline

    n_envs, n_steps, gamma, lam = 8, 128, 0.99, 0.95
    t0 = time.perf_counter()
    envs = [AlePipeline(game, mode=0, seed=e) for e in range(n_envs)]
    made = time.perf_counter() - t0
    agent = Agent(len(envs[0].actions))
    opt = torch.optim.Adam(agent.parameters(), lr=2.5e-4, eps=1e-5)
    rng = np.random.default_rng(1)
    next_obs = torch.from_numpy(np.stack([e.stack for e in envs]).copy())
    next_done = torch.zeros(n_envs)
    obs = torch.zeros((n_steps, n_envs, 4, 84, 84), dtype=torch.uint8)
    actions, logprobs, rewards, dones, values = (torch.zeros((n_steps, n_envs)) for _ in range(5))
    done_steps, updates = 0, 0
    t = time.perf_counter()
    while done_steps + n_envs * n_steps <= steps:
        # CleanRL anneals the rate by the update's share of the run.
        opt.param_groups[0]["lr"] = 2.5e-4 * (1.0 - updates / max(1, steps // (n_envs * n_steps)))
        for s in range(n_steps):
            obs[s], dones[s] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs.float())
            values[s], actions[s], logprobs[s] = value.flatten(), action, logprob
            frames, done = [], []
            for e, env in enumerate(envs):
                frame, reward, terminated, truncated = env.step(int(action[e]))
                if terminated or truncated:
                    frame = env.reset()
                rewards[s, e] = reward
                frames.append(frame.copy())
                done.append(float(terminated or truncated))
            next_obs, next_done = torch.from_numpy(np.stack(frames)), torch.tensor(done)
        with torch.no_grad():
            next_value = agent.get_action_and_value(next_obs.float())[3].flatten()
            adv = torch.zeros_like(rewards)
            last = 0
            for s in reversed(range(n_steps)):
                nonterminal = 1.0 - (next_done if s == n_steps - 1 else dones[s + 1])
                nv = next_value if s == n_steps - 1 else values[s + 1]
                delta = rewards[s] + gamma * nv * nonterminal - values[s]
                last = delta + gamma * lam * nonterminal * last
                adv[s] = last
            ret = adv + values
        ppo_update(agent, opt, rng, obs.reshape(-1, 4, 84, 84).float(), actions.reshape(-1).long(), logprobs.reshape(-1),
                   values.reshape(-1), adv.reshape(-1), ret.reshape(-1))
        done_steps += n_envs * n_steps
        updates += 1
    secs = time.perf_counter() - t
    print(f"torch PPO training loop ({game} mode 0, 8 envs x 128 steps, {threads} thread(s)): {done_steps} steps, "
          f"{updates} updates in {secs:.1f} s, {done_steps / secs:.0f} env steps/s (environments made in {made:.1f} s)")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("updates", type=int, nargs="?", default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--loop", type=int, metavar="STEPS", help="time the whole training loop of STEPS env steps")
    p.add_argument("--game", default="Freeway")
    a = p.parse_args()
    print(machine_line())
    torch.set_num_threads(a.threads)
    if a.loop is not None:
        torch.manual_seed(0)
        return training_loop(a.loop, a.game, a.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    n_envs, n_steps, epochs, minibatch = 8, 128, 4, 256
    batch = n_envs * n_steps
    agent = Agent(3)
    opt = torch.optim.Adam(agent.parameters(), lr=2.5e-4, eps=1e-5)
    total = 0.0
    for u in range(a.updates + 1):
        obs = torch.from_numpy(rng.integers(0, 256, (batch, 4, 84, 84), dtype=np.uint8)).float()
        with torch.no_grad():
            actions, logprobs, _, values = agent.get_action_and_value(obs)
        values = values.flatten()
        rewards = torch.from_numpy((rng.random(batch) < 0.05).astype(np.float32))
        t = time.perf_counter()
        # GAE over (n_steps, n_envs), no episode ends, bootstrap 0 (as cheap as CleanRL's loop)
        r, v = rewards.view(n_steps, n_envs), values.view(n_steps, n_envs)
        adv = torch.zeros_like(r)
        last = torch.zeros(n_envs)
        for s in reversed(range(n_steps)):
            nv = v[s + 1] if s + 1 < n_steps else torch.zeros(n_envs)
            delta = r[s] + 0.99 * nv - v[s]
            last = delta + 0.99 * 0.95 * last
            adv[s] = last
        b_adv, b_ret = adv.flatten(), (adv + v).flatten()
        ppo_update(agent, opt, rng, obs, actions, logprobs, values, b_adv, b_ret, epochs, minibatch)
        s = time.perf_counter() - t
        if u > 0:
            total += s
    per = total / a.updates
    gflop = 2 * 9.34e6 * 3 * 4 * 1024 / 1e9
    print(f"torch PPO update (Nature CNN, 8x128 steps, 4 epochs x 4 minibatches, {a.threads} thread(s)): {per:.2f} s per update, {gflop / per:.1f} GFLOP/s")


if __name__ == "__main__":
    main()
