"""Peer of the learning benchmark: Stable-Baselines3 SAC (defaults, networks (256, 256)) for
STEPS environment steps, then the mean deterministic return over 10 episodes.

Usage: sb3_learning.py TASK STEPS SEED THREADS [ORDER]  -> prints "RETURN SECONDS".

ORDER is when SB3 updates: `step` (its default: one update after every environment step) or
`episode` (after each episode, as many updates as the episode had steps: the order of AERL's
`sac` preset, whose workers run whole episodes), to tell what the order alone changes.

With AERL_SB3_CURVE=FILE it also writes the learning curve there, one JSON line per 1000
environment steps after the 10,000 random ones: the steps, the wall time so far and the return
of one deterministic episode (reset seeds 2,000,000 and up), as the `sac` preset evaluates its
actor once a generation. Those episodes are outside the step budget; their time is inside.
"""

import json
import os

import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback


class Curve(BaseCallback):
    """One deterministic evaluation episode every `every` environment steps once learning starts."""

    def __init__(self, task, path, t0, every=1000, start=10_000):
        super().__init__()
        self.env, self.path, self.t0, self.every, self.start = gym.make(task), path, t0, every, start
        self.rows = []

    def _on_step(self):
        n = self.num_timesteps
        if n >= self.start and n % self.every == 0:
            obs, _ = self.env.reset(seed=2_000_000 + len(self.rows))
            done, total = False, 0.0
            while not done:
                action, _ = self.model.predict(obs, deterministic=True)
                obs, r, term, trunc, _ = self.env.step(action)
                total += r
                done = term or trunc
            self.rows.append({"env_steps": n, "wall_time_s": time.time() - self.t0, "return": total})
        return True

    def _on_training_end(self):
        with open(self.path, "w") as f:
            for row in self.rows:
                f.write(json.dumps(row) + "\n")


def main():
    task, steps, seed, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    order = sys.argv[5] if len(sys.argv) > 5 else "step"
    if order not in ("step", "episode"):
        sys.exit(f"sb3_learning.py: ORDER must be step or episode, got {order!r}")
    # SB3's default, or whole episodes then one update per step they took (gradient_steps=-1).
    schedule = dict(train_freq=1, gradient_steps=1) if order == "step" else dict(train_freq=(1, "episode"), gradient_steps=-1)
    torch.set_num_threads(threads)
    t0 = time.time()
    model = SAC("MlpPolicy", gym.make(task), learning_starts=10_000, policy_kwargs=dict(net_arch=[256, 256]),
                seed=seed, verbose=0, device="cpu", **schedule)
    curve = os.environ.get("AERL_SB3_CURVE")
    model.learn(steps, callback=Curve(task, curve, t0) if curve else None)
    env = gym.make(task)
    returns = []
    for k in range(10):
        obs, _ = env.reset(seed=1_000_000 + k)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            total += r
            done = term or trunc
        returns.append(total)
    print(np.mean(returns), time.time() - t0)


if __name__ == "__main__":
    main()
