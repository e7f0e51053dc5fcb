"""Peer of the SAC update benchmark: Stable-Baselines3 SAC's gradient steps on a replay of
random transitions, same shapes, networks (256, 256), batch 256 and threads.

Usage: sb3_sac.py TASK UPDATES THREADS DEVICE [BLOCKS [HIDDEN]]  -> prints the updates/s of
each of BLOCKS timed blocks of UPDATES / BLOCKS gradient steps (default one block), networks
(HIDDEN, HIDDEN) (default 256).
"""

import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC


def main():
    task, updates, threads, device = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    blocks = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    block = max(updates // blocks, 1)
    hidden = int(sys.argv[6]) if len(sys.argv) > 6 else 256
    torch.set_num_threads(threads)
    env = gym.make(task)
    model = SAC("MlpPolicy", env, batch_size=256, buffer_size=100_000, device=device,
                policy_kwargs=dict(net_arch=[hidden, hidden]), seed=0, verbose=0)
    rng = np.random.default_rng(1)
    o, a, n = env.observation_space.shape[0], env.action_space.shape[0], 10_000
    for i in range(n):
        model.replay_buffer.add(rng.standard_normal((1, o)), rng.standard_normal((1, o)),
                                np.tanh(rng.standard_normal((1, a))), rng.standard_normal(1),
                                np.array([i % 100 == 99]), [{}])
    model._setup_learn(total_timesteps=1)
    model.train(gradient_steps=20, batch_size=256)
    rates = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        model.train(gradient_steps=block, batch_size=256)
        rates.append(block / (time.perf_counter() - t0))
    print(" ".join(f"{r:.3f}" for r in rates))


if __name__ == "__main__":
    main()
