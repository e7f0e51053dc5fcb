"""Peer of the learning benchmark: Stable-Baselines3 SAC (defaults, networks (256, 256)) for
STEPS environment steps, then the mean deterministic return over 10 episodes.

Usage: sb3_learning.py [--out DIR] [--ours BIN] TASK STEPS SEED THREADS [ORDER]  -> prints "RETURN SECONDS".

ORDER is when SB3 updates: `step` (its default: one update after every environment step) or
`episode` (after each episode, as many updates as the episode had steps: the order of AERL's
`sac` preset, whose workers run whole episodes), to tell what the order alone changes.
RETURN is the mean over the 10 episodes (reset seeds 1,000,000 to 1,000,009, on an env of their
own); SECONDS is the wall time from before the model is built to after those episodes.

With AERL_SB3_CURVE=FILE it also writes the learning curve there, one JSON line per 1000
environment steps from the 10,000th (the last of the 10,000 random ones) on, each line written
and flushed when it is made, so a killed run leaves the curve so far. The evaluation episodes
are outside the step budget; their time is inside. A line's fields:
  env_steps     SB3's num_timesteps: environment steps taken so far (training steps only).
  wall_time_s   wall seconds from before the model was built to the end of this line's episode.
  return        the return of one deterministic episode of the current actor (reset seeds
                2,000,000 and up, one per line, on an env of its own), as the `sac` preset
                evaluates its actor once a generation.
  sac_updates   SB3's model._n_updates: gradient steps made so far (the line at 10,000 env
                steps has 0; at env step n > 10,000 in order `step` it is n - 10,001, as the
                update for step n comes after the callback for it).
  alpha         the entropy coefficient now: exp(model.log_ent_coef), after the last update.
  critic_loss   SB3's train/critic_loss: 0.5 * the sum over its two Q networks of the mean
                squared error to the soft target, on the minibatch of its last update.
  actor_loss    SB3's train/actor_loss: mean(alpha * log_pi - min(Q1, Q2)) on that minibatch,
                alpha before that update's alpha step, Q after its critic step.
  alpha_loss    SB3's train/ent_coef_loss: -mean(log_alpha * (log_pi + target_entropy)), with
                log_alpha before that update's alpha step and target_entropy = -action dims.
  mean_log_pi   the mean log-probability (tanh-corrected, summed over action dims) of the
                actions SB3's actor sampled for the minibatch observations in that update;
                -mean_log_pi is the entropy estimate the alpha step drives to target_entropy.
The four signals are taken from SB3's last call of SAC.train before the line (one update in
order `step`; in order `episode` the means over that call's updates, as SB3 logs them); they
are null on the line at 10,000 env steps, before any update. The losses are copied from what
SB3 records into model.logger as train() returns (before any dump clears it); mean_log_pi is
read, detached, from the log_prob its actor returns with gradients on (the target's call for
the next observations runs under no_grad and is skipped). Neither changes what SB3 computes or
draws: with the curve on, the final return is the same as with it off.

With --ours BIN SB3's train() is replaced by our learner: BIN is the sb3_step example's binary,
run as `BIN --serve` (master/examples/sb3_step/serve.rs), which holds our SAC (our initial
networks, our Gaussian draws, our update) and is sent each of SB3's minibatches; after each call
its actor is copied into SB3's, which collects as before. Everything else is SB3's: the env, the
sampled actions, the replay and its minibatches, the order. The curve's losses and alpha are
then ours (means over the call, as SB3 logs them), and mean_log_pi is null.
With --out DIR it writes DIR/curve.jsonl (unless AERL_SB3_CURVE names another file) and, at the
end, DIR/result.json: task, steps, seed, threads, order, the sb3, torch, gymnasium and mujoco
versions, cpu_model (from /proc/cpuinfo), returns (the 10 evaluation returns), return (their
mean), sd (their sample standard deviation), sac_updates (the total) and wall_time_s (SECONDS).
"""

import json
import math
import os
import platform
import subprocess
import sys
import time

import gymnasium as gym
import mujoco
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

SIGNALS = {"critic_loss": "train/critic_loss", "actor_loss": "train/actor_loss", "alpha_loss": "train/ent_coef_loss"}


class Signals:
    """What SB3's last SAC.train call logged and the mean log pi its actor sampled there.

    Wraps model.train (to copy the logger's train/* values as it returns) and the actor's
    action_log_prob (to read the log_prob it returns); both hand SB3 exactly what it had."""

    def __init__(self, model):
        self.model, self.last, self.log_pis = model, {}, []
        train, action_log_prob = model.train, model.actor.action_log_prob

        def traced_train(*args, **kwargs):
            self.log_pis = []
            out = train(*args, **kwargs)
            logged = model.logger.name_to_value
            self.last = {k: float(logged[key]) if key in logged else None for k, key in SIGNALS.items()}
            self.last["mean_log_pi"] = float(np.mean(self.log_pis)) if self.log_pis else None
            return out

        def traced_action_log_prob(*args, **kwargs):
            actions, log_prob = action_log_prob(*args, **kwargs)
            if torch.is_grad_enabled():  # the policy's minibatch; the target's call is no_grad
                self.log_pis.append(log_prob.detach().mean().item())
            return actions, log_prob

        model.train, model.actor.action_log_prob = traced_train, traced_action_log_prob

    def row(self):
        model = self.model
        alpha = math.exp(model.log_ent_coef.item()) if getattr(model, "log_ent_coef", None) is not None else None
        row = {"sac_updates": model._n_updates, "alpha": alpha}
        row.update({k: self.last.get(k) for k in (*SIGNALS, "mean_log_pi")})
        return row


class OurLearner:
    """Our SAC learner (`BIN --serve`, over a pipe) in place of SB3's SAC.train: each call sends
    SB3's minibatches, our update runs on them, and our actor is copied into SB3's."""

    def __init__(self, model, binary, seed):
        self.model = model
        obs_dim, act_dim = model.observation_space.shape[0], model.action_space.shape[0]
        command = [binary, "--serve", "--obs", str(obs_dim), "--act", str(act_dim),
                   "--batch", str(model.batch_size), "--seed", str(seed)]
        self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        header = json.loads(self.proc.stdout.readline() or "null")
        if not header:
            sys.exit(f"sb3_learning.py: {binary} --serve wrote no header (exit {self.proc.wait()})")
        self.places = header["actor"]
        self.size = max(offset + math.prod(shape) for _, offset, shape in self.places)
        params = dict(model.actor.named_parameters())
        missing = {name for name, _, _ in self.places} ^ set(params)
        if missing:
            sys.exit(f"sb3_learning.py: our actor and SB3's differ in tensors {sorted(missing)}")
        self.load_actor()

    def read(self, count, dtype):
        data = self.proc.stdout.read(count * np.dtype(dtype).itemsize)
        if len(data) < count * np.dtype(dtype).itemsize:
            sys.exit(f"sb3_learning.py: our learner ended mid-reply (exit {self.proc.wait()})")
        return np.frombuffer(data, dtype=dtype)

    def load_actor(self):
        """Copies our actor blob into SB3's actor, tensor by tensor."""
        blob = self.read(self.size, "<f4")
        params = dict(self.model.actor.named_parameters())
        with torch.no_grad():
            for name, offset, shape in self.places:
                chunk = blob[offset : offset + math.prod(shape)].reshape(shape)
                params[name].copy_(torch.from_numpy(chunk.copy()))

    def train(self, gradient_steps, batch_size=256):
        """SAC.train's replacement: `gradient_steps` of our updates on SB3's minibatches."""
        model = self.model
        out = self.proc.stdin
        out.write(np.uint32(gradient_steps).astype("<u4").tobytes())
        for _ in range(gradient_steps):
            data = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
            parts = (data.observations, data.actions, data.rewards, data.next_observations, data.dones)
            out.write(b"".join(p.detach().cpu().numpy().astype("<f4").tobytes() for p in parts))
        out.flush()
        critic_loss, actor_loss, alpha_loss, alpha_mean, alpha_after = self.read(5, "<f8")
        self.load_actor()
        model._n_updates += gradient_steps
        model.log_ent_coef.data.fill_(math.log(alpha_after))
        model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
        model.logger.record("train/ent_coef", float(alpha_mean))
        model.logger.record("train/actor_loss", float(actor_loss))
        model.logger.record("train/critic_loss", float(critic_loss))
        model.logger.record("train/ent_coef_loss", float(alpha_loss))

    def close(self):
        self.proc.stdin.write(np.uint32(0).astype("<u4").tobytes())
        self.proc.stdin.close()
        if self.proc.wait() != 0:
            sys.exit(f"sb3_learning.py: our learner exited {self.proc.returncode}")


class Curve(BaseCallback):
    """One deterministic evaluation episode every `every` environment steps once learning starts."""

    def __init__(self, task, path, t0, every=1000, start=10_000):
        super().__init__()
        self.env, self.t0, self.every, self.start = gym.make(task), t0, every, start
        self.file, self.rows, self.signals = open(path, "w"), 0, None

    def _on_training_start(self):
        self.signals = Signals(self.model)

    def _on_step(self):
        n = self.num_timesteps
        if n >= self.start and n % self.every == 0:
            obs, _ = self.env.reset(seed=2_000_000 + self.rows)
            done, total = False, 0.0
            while not done:
                action, _ = self.model.predict(obs, deterministic=True)
                obs, r, term, trunc, _ = self.env.step(action)
                total += r
                done = term or trunc
            row = {"env_steps": n, "wall_time_s": time.time() - self.t0, "return": float(total)}
            row.update(self.signals.row())
            self.file.write(json.dumps(row) + "\n")
            self.file.flush()
            self.rows += 1
        return True

    def _on_training_end(self):
        self.file.close()


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def take_option(args, name, what):
    """Removes `name VALUE` from args and returns VALUE, or None when name is absent."""
    if name not in args:
        return None
    i = args.index(name)
    if i + 1 >= len(args):
        sys.exit(f"sb3_learning.py: {name} needs {what}")
    value = args[i + 1]
    del args[i : i + 2]
    return value


def main():
    args = sys.argv[1:]
    out = take_option(args, "--out", "a directory")
    ours = take_option(args, "--ours", "the sb3_step binary")
    if len(args) not in (4, 5):
        sys.exit("usage: sb3_learning.py [--out DIR] [--ours BIN] TASK STEPS SEED THREADS [ORDER]")
    task, steps, seed, threads = args[0], int(args[1]), int(args[2]), int(args[3])
    order = args[4] if len(args) > 4 else "step"
    if order not in ("step", "episode"):
        sys.exit(f"sb3_learning.py: ORDER must be step or episode, got {order!r}")
    curve = os.environ.get("AERL_SB3_CURVE")
    if out is not None:
        os.makedirs(out, exist_ok=True)
        curve = curve or os.path.join(out, "curve.jsonl")
    # SB3's default, or whole episodes then one update per step they took (gradient_steps=-1).
    schedule = dict(train_freq=1, gradient_steps=1) if order == "step" else dict(train_freq=(1, "episode"), gradient_steps=-1)
    torch.set_num_threads(threads)
    t0 = time.time()
    model = SAC("MlpPolicy", gym.make(task), learning_starts=10_000, policy_kwargs=dict(net_arch=[256, 256]),
                seed=seed, verbose=0, device="cpu", **schedule)
    learner = OurLearner(model, ours, seed) if ours else None
    if learner:
        model.train = learner.train
    model.learn(steps, callback=Curve(task, curve, t0) if curve else None)
    if learner:
        learner.close()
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
        returns.append(float(total))
    mean, seconds = float(np.mean(returns)), time.time() - t0
    if out is not None:
        result = {"task": task, "steps": steps, "seed": seed, "threads": threads, "order": order,
                  "learner": "ours" if ours else "sb3",
                  "sb3_version": stable_baselines3.__version__, "torch_version": torch.__version__,
                  "gymnasium_version": gym.__version__, "mujoco_version": mujoco.__version__,
                  "cpu_model": cpu_model(), "returns": returns, "return": mean,
                  "sd": float(np.std(returns, ddof=1)), "sac_updates": model._n_updates, "wall_time_s": seconds}
        with open(os.path.join(out, "result.json"), "w") as f:
            f.write(json.dumps(result, indent=2) + "\n")
    print(mean, seconds)


if __name__ == "__main__":
    main()
