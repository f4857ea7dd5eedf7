"""PPO check against Stable-Baselines3 on InvertedPendulum-v5: the steps SB3 PPO on its defaults
needs until the mean return of its last 20 training episodes reaches 950; then calnet's PPO gets
that budget and is evaluated on 20 deterministic episodes.

    pip install ".[bench]"; python benchmarks/pendulum.py [--cap 300000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from calnet_core.cascade.evaluate import evaluate_gym
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_gym


def pendulum(cap: int) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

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
    model.set_logger(Logger(None, []))  # else learn() leaves a /tmp/SB3-* folder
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
    print(
        f"\n3. {env_id}: SB3 PPO defaults reached a mean return of 950 over its last 20 training episodes "
        f"after {budget:,} steps ({'solved' if callback.solved_at else 'NOT solved within the cap'}, {sb3_seconds:.0f} s)"
    )
    print(
        f"   calnet PPO ({cfg.ppo.num_envs} envs x {cfg.ppo.rollout_steps}, minibatch {cfg.ppo.minibatch_size}) with the same "
        f"{result.module.meta.steps:,} steps, {ours_seconds:.0f} s: deterministic return over 20 episodes "
        f"{ours.mean:.1f} [{ours.low:.1f}, {ours.high:.1f}]; last training iterations {np.mean(last) if last else float('nan'):.1f}"
    )
    print(f"   target >= 950: {'met' if ours.mean >= 950 else 'missed'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cap", type=int, default=300_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    pendulum(args.cap)


if __name__ == "__main__":
    main()
