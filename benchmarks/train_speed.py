"""Training speed against Stable-Baselines3 PPO, and a PPO check on InvertedPendulum-v5.

All in one process, so that the ratios are what to read on a shared, noisy machine:

1. identical settings (two of them): calnet's trainer and SB3 PPO on the same calnet task (ball2d reaching),
   SB3 through the Gymnasium adapter (``CalnetEnv`` in a ``DummyVecEnv``), with the same number
   of environments, rollout length, epochs, minibatch size and network (64-64 tanh, separate
   policy and value MLPs). Environment steps per second, updates included.
2. defaults: calnet's default batched configuration against SB3's defaults, same task.
3. InvertedPendulum-v5: the steps SB3 PPO on its defaults needs until the mean return of its last
   20 training episodes reaches 950; then calnet's PPO gets that budget and is evaluated on 20
   deterministic episodes.

    pip install ".[bench]"; python benchmarks/train_speed.py [--steps 32768] [--skip-pendulum]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from calnet_core import CalnetEnv
from calnet_core.config import TrainConfig, default_base_task, defaults_for
from calnet_core.evaluate import evaluate_gym
from calnet_core.train import train_base, train_gym

TASK = default_base_task("ball2d")


REPEATS = 2


def best_of(run) -> float:
    """The fastest of a few runs: on a shared machine, the one least disturbed by others."""
    return max(run() for _ in range(REPEATS))


def calnet_rate(steps: int, overrides: list[str]) -> float:
    cfg = TrainConfig.load(None, [f"total_steps={steps}", "curriculum.enabled=false", "checkpoint_every=0",
                                  *overrides], defaults_for("base"))
    cfg = cfg.model_copy(update={"task": TASK})
    result = train_base(cfg, progress=False)
    # the training loop's own clock, like SB3's learn(): building the environments is not counted
    return result.module.meta.steps / result.metrics[-1]["time"]


def sb3_env(num_envs: int):
    from stable_baselines3.common.vec_env import DummyVecEnv
    return DummyVecEnv([lambda: gym.wrappers.FlattenObservation(CalnetEnv(TASK)) for _ in range(num_envs)])


def sb3_rate(steps: int, **ppo_kwargs) -> float:
    """Steps per second of SB3's learn(); the model and its environments are built beforehand."""
    from stable_baselines3 import PPO
    num_envs = ppo_kwargs.pop("num_envs", 1)
    model = PPO("MlpPolicy", sb3_env(num_envs), device="cpu", seed=0, verbose=0, **ppo_kwargs)
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - start)


SETTINGS = [  # (environments, rollout length, minibatch size, epochs)
    (64, 64, 1024, 10),   # calnet's default batch
    (16, 128, 256, 10),   # a small batch, many small updates
]


def same_settings(steps: int, settings: tuple[int, int, int, int]) -> None:
    envs, rollout, minibatch, epochs = settings
    net = {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh, "log_std_init": -0.5}
    ours = best_of(lambda: calnet_rate(steps, [f"ppo.num_envs={envs}", f"ppo.rollout_steps={rollout}",
                                               f"ppo.minibatch_size={minibatch}", f"ppo.epochs={epochs}"]))
    theirs = best_of(lambda: sb3_rate(steps, num_envs=envs, n_steps=rollout, batch_size=minibatch, n_epochs=epochs,
                                      policy_kwargs=dict(net)))
    print(f"\n1. identical settings: {envs} envs x {rollout} steps, minibatch {minibatch}, {epochs} epochs, 64-64 tanh; "
          f"{steps} steps of ball2d reaching")
    print(f"   calnet train        {ours:9,.0f} steps/s")
    print(f"   SB3 PPO             {theirs:9,.0f} steps/s")
    print(f"   ratio calnet / SB3  {ours / theirs:9.1f}x   (target >= 5x)")


def defaults(steps: int) -> None:
    ours = best_of(lambda: calnet_rate(steps, []))
    theirs = best_of(lambda: sb3_rate(steps // 2))
    cfg = TrainConfig()
    print(f"\n2. defaults: calnet ({cfg.ppo.num_envs} envs x {cfg.ppo.rollout_steps}, minibatch {cfg.ppo.minibatch_size}) "
          "against SB3 (1 env x 2048, minibatch 64)")
    print(f"   calnet train        {ours:9,.0f} steps/s")
    print(f"   SB3 PPO             {theirs:9,.0f} steps/s")
    print(f"   ratio calnet / SB3  {ours / theirs:9.1f}x")


def pendulum(cap: int) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class UntilSolved(BaseCallback):
        def __init__(self):
            super().__init__()
            self.solved_at: int | None = None

        def _on_rollout_end(self) -> None:
            buf = [e["r"] for e in self.model.ep_info_buffer]
            if self.solved_at is None and len(buf) >= 20 and np.mean(buf[-20:]) >= 950:
                self.solved_at = self.num_timesteps

        def _on_step(self) -> bool:
            return self.solved_at is None

    env_id = "InvertedPendulum-v5"
    model = PPO("MlpPolicy", env_id, device="cpu", seed=0, verbose=0)
    callback = UntilSolved()
    start = time.perf_counter()
    model.learn(total_timesteps=cap, callback=callback)
    sb3_seconds = time.perf_counter() - start
    budget = callback.solved_at or cap
    cfg = TrainConfig.load(None, [f"total_steps={budget}", f'env_id="{env_id}"', "checkpoint_every=0"], defaults_for("ppo"))
    start = time.perf_counter()
    result = train_gym(cfg, progress=False)
    ours_seconds = time.perf_counter() - start
    ours = evaluate_gym(result.module, episodes=20, seed=100)
    last = [r["episode_return"] for r in result.metrics[-3:] if "episode_return" in r]
    print(f"\n3. {env_id}: SB3 PPO defaults reached a mean return of 950 over its last 20 training episodes "
          f"after {budget:,} steps ({'solved' if callback.solved_at else 'NOT solved within the cap'}, {sb3_seconds:.0f} s)")
    print(f"   calnet PPO ({cfg.ppo.num_envs} envs x {cfg.ppo.rollout_steps}, minibatch {cfg.ppo.minibatch_size}) with the same "
          f"{result.module.meta.steps:,} steps, {ours_seconds:.0f} s: deterministic return over 20 episodes "
          f"{ours.mean:.1f} [{ours.low:.1f}, {ours.high:.1f}]; last training iterations {np.mean(last) if last else float('nan'):.1f}")
    print(f"   target >= 950: {'met' if ours.mean >= 950 else 'missed'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=65536, help="environment steps per speed run")
    parser.add_argument("--pendulum-cap", type=int, default=300_000)
    parser.add_argument("--skip-pendulum", action="store_true")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each speed measurement; the fastest counts")
    args = parser.parse_args()
    global REPEATS
    REPEATS = args.repeats
    torch.set_num_threads(1)
    for settings in SETTINGS:
        same_settings(args.steps, settings)
    defaults(args.steps)
    if not args.skip_pendulum:
        pendulum(args.pendulum_cap)


if __name__ == "__main__":
    main()
