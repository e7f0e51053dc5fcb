"""SB3's side of the step-for-step SAC harness (master/examples/sb3_step): Stable-Baselines3's own
SAC.train(gradient_steps=1), N times, on minibatches and Gaussian draws written down for our
Sac::update to replay, at HalfCheetah-v5's sizes (obs 17, act 6, networks (256, 256), batch 256).

Usage: sb3_step.py OUT UPDATES RECORD SEED DEVICE
  OUT      directory to write into (made if missing)
  UPDATES  number of updates
  RECORD   comma-separated update counts after which every parameter is written (e.g. 1,10,100)
  SEED     seed of SB3's model (its initial networks) and of the data
  DEVICE   torch device of SB3's model: cpu or cuda

Writes, as uncompressed .npz (names with dots, no slashes):
  OUT/inputs.npz  `init.<name>`: SB3's initial policy state_dict (actor.*, critic.*,
                  critic_target.*), float32; `obs`, `act`, `reward`, `next_obs`, `terminated`: a
                  replay of 10,000 HalfCheetah-v5 transitions under uniform random actions (the
                  task never terminates, so `terminated` is set on a random 5% of rows, to
                  exercise the (1 - d) term); `index` [UPDATES, 256] int64: each update's rows;
                  `eps` and `eps_next` [UPDATES, 256, 6] float32: each update's Gaussian draws
                  for the actor at s and at s'.
  OUT/sb3-float32.npz, OUT/sb3-float64.npz: SB3's run on those inputs in float32 (the real
                  thing) and in float64 (the same arithmetic with 29 more bits: the yardstick of
                  what float32 rounding alone does over N updates). Per update (arrays of
                  UPDATES): `critic_loss`, `actor_loss`, `alpha_loss` (SB3's logged values) and
                  `log_alpha` (log_ent_coef after the update); after each RECORD count k:
                  `u<k>.<name>` for every policy tensor.

The draws are SB3's, not torch's generator: torch.distributions.Normal.rsample is replaced, in
this process, by `loc + eps * scale` (its own formula) with the next written `eps`. SB3's train
samples the actor at s first and at s' second in each update; both are checked to come in that
order. The minibatch comes from a replaced replay_buffer.sample that returns the written rows.
In the float64 run SB3's observation preprocessing is the identity (it casts a Box
observation to float32, which is all it does to one). Nothing else of SB3 is touched: its networks, losses, optimizers, Polyak step and their order are
its own.
"""

import os
import sys

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common import policies as sb3_policies
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples

BATCH = 256
REPLAY = 10_000


def collect(seed):
    """REPLAY transitions of HalfCheetah-v5 under uniform random actions."""
    env = gym.make("HalfCheetah-v5")
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    rows = {k: [] for k in ("obs", "act", "reward", "next_obs")}
    for _ in range(REPLAY):
        act = env.action_space.sample()
        nxt, reward, terminated, truncated, _ = env.step(act)
        for k, v in zip(rows, (obs, act, reward, nxt)):
            rows[k].append(v)
        obs = nxt if not (terminated or truncated) else env.reset()[0]
    out = {k: np.asarray(v, dtype=np.float32) for k, v in rows.items()}
    out["reward"] = out["reward"].reshape(-1, 1)
    rng = np.random.default_rng(seed + 1)
    out["terminated"] = (rng.random((REPLAY, 1)) < 0.05).astype(np.float32)
    return env, out


class Draws:
    """Hands Normal.rsample the written draws, at s then at s', update by update."""

    def __init__(self, eps, eps_next, device, dtype):
        self.queue, self.calls = [], 0
        self.eps = torch.as_tensor(eps, device=device, dtype=dtype)
        self.eps_next = torch.as_tensor(eps_next, device=device, dtype=dtype)

    def load(self, k):
        assert not self.queue, "SB3 drew fewer samples than two per update"
        self.queue = [self.eps[k], self.eps_next[k]]

    def rsample(self, dist, sample_shape=torch.Size()):
        assert self.queue, "SB3 drew more samples than two per update"
        eps = self.queue.pop(0)
        assert tuple(eps.shape) == tuple(dist.loc.shape), (eps.shape, dist.loc.shape)
        return dist.loc + eps * dist.scale


def run(env, init, data, index, eps, eps_next, record, seed, device, dtype):
    """SB3's SAC from `init`, UPDATES calls of train(gradient_steps=1) on the written rows."""
    original, preprocess = torch.distributions.Normal.rsample, sb3_policies.preprocess_obs
    model = SAC("MlpPolicy", env, batch_size=BATCH, learning_starts=0, seed=seed, device=device)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.policy.load_state_dict(init)
    if dtype == torch.float64:
        # .double() keeps each Parameter object (its .data is replaced), so the optimizers built
        # over them still step them; the temperature and its Adam are made again in float64, and
        # SB3's preprocessing, which casts a Box observation with .float(), keeps float64.
        model.policy.double()
        sb3_policies.preprocess_obs = lambda obs, space, normalize_images=True: obs
        model.log_ent_coef = torch.zeros(1, device=model.device, dtype=dtype).requires_grad_(True)
        model.ent_coef_optimizer = torch.optim.Adam([model.log_ent_coef], lr=model.lr_schedule(1))
    tensors = {k: torch.as_tensor(v, device=model.device, dtype=dtype) for k, v in data.items()}
    step = [0]

    def sample(batch_size, env=None):
        rows = torch.as_tensor(index[step[0]], device=model.device)
        return ReplayBufferSamples(
            observations=tensors["obs"][rows], actions=tensors["act"][rows],
            next_observations=tensors["next_obs"][rows], dones=tensors["terminated"][rows],
            rewards=tensors["reward"][rows])

    model.replay_buffer.sample = sample
    draws = Draws(eps, eps_next, model.device, dtype)
    torch.distributions.Normal.rsample = lambda dist, sample_shape=torch.Size(): draws.rsample(dist, sample_shape)
    out = {k: np.zeros(len(index)) for k in ("critic_loss", "actor_loss", "alpha_loss", "log_alpha")}
    try:
        for k in range(len(index)):
            step[0] = k
            draws.load(k)
            model.train(gradient_steps=1, batch_size=BATCH)
            assert not draws.queue, "SB3 drew fewer samples than two per update"
            logged = model.logger.name_to_value
            out["critic_loss"][k] = logged["train/critic_loss"]
            out["actor_loss"][k] = logged["train/actor_loss"]
            out["alpha_loss"][k] = logged["train/ent_coef_loss"]
            out["log_alpha"][k] = model.log_ent_coef.item()
            if k + 1 in record:
                for name, t in model.policy.state_dict().items():
                    out[f"u{k + 1}.{name}"] = t.detach().cpu().numpy().copy()  # not a view of the live tensor
    finally:
        torch.distributions.Normal.rsample, sb3_policies.preprocess_obs = original, preprocess
    return out


def main():
    out_dir, updates, seed, device = sys.argv[1], int(sys.argv[2]), int(sys.argv[4]), sys.argv[5]
    record = {int(k) for k in sys.argv[3].split(",") if k}
    torch.set_num_threads(1)
    os.makedirs(out_dir, exist_ok=True)
    env, data = collect(seed)
    model = SAC("MlpPolicy", env, batch_size=BATCH, seed=seed, device="cpu")
    init = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    act_dim = env.action_space.shape[0]
    rng = np.random.default_rng(seed + 2)
    index = rng.integers(0, REPLAY, size=(updates, BATCH), dtype=np.int64)
    eps = rng.standard_normal((updates, BATCH, act_dim), dtype=np.float32)
    eps_next = rng.standard_normal((updates, BATCH, act_dim), dtype=np.float32)
    inputs = {f"init.{k}": v.numpy() for k, v in init.items()}
    inputs.update(data, index=index, eps=eps, eps_next=eps_next)
    np.savez(os.path.join(out_dir, "inputs.npz"), **inputs)
    for dtype, name in ((torch.float32, "float32"), (torch.float64, "float64")):
        result = run(env, init, data, index, eps, eps_next, record, seed, device, dtype)
        np.savez(os.path.join(out_dir, f"sb3-{name}.npz"), **result)


if __name__ == "__main__":
    main()
