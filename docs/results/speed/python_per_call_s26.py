"""One-off (session 26): a rollout step's Python is paid per call, not per environment. Collects
with the shipped ball2d base (one process, one torch thread, episodes ending as in training) at 32
and at 64 envs, alternating, and prints the collector's step call, the physics call within it
(``mujoco.batch.Batch.step``, timed by a wrapper) and the rest, its Python.

    python docs/results/speed/python_per_call_s26.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import mujoco
import torch

from calnet_core.learn.collector import Collector
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.env import BatchEnv

BASE = Path(__file__).resolve().parents[3] / "examples" / "modules" / "ball2d_base.safetensors"
physics = [0.0]
_step = mujoco.batch.Batch.step


def timed_step(self: mujoco.batch.Batch, *args: object, **kwargs: object) -> None:
    start = time.perf_counter()
    _step(self, *args, **kwargs)
    physics[0] += time.perf_counter() - start


def per_step(envs: int, calls: int = 8) -> tuple[float, float]:
    """Microseconds of a collector step call and of its physics, the best of five runs of ``calls``
    rollouts of 64 steps."""
    module = PolicyModule.load(BASE)
    cfg = TrainConfig.load(None, ["curriculum.enabled=false", f"ppo.num_envs={envs}", "ppo.rollout_steps=64"], defaults_for("base"))
    env = BatchEnv(default_base_task("ball2d"), envs, seed=0, nthread=1)
    collector = Collector(env, module, cfg.ppo, cfg.compensate, cfg.seed, None, torch.Generator().manual_seed(0))
    collector.collect(1.0, 0.0)
    best = (float("inf"), 0.0)
    for _ in range(5):
        physics[0] = 0.0
        start = time.perf_counter()
        for _ in range(calls):
            collector.collect(1.0, 0.0)
        total = (time.perf_counter() - start) / (calls * 64) * 1e6
        best = min(best, (total, physics[0] / (calls * 64) * 1e6))
    return best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    mujoco.batch.Batch.step = timed_step
    rows: dict[int, list[tuple[float, float]]] = {32: [], 64: []}
    for _ in range(args.rounds):
        for envs in rows:
            rows[envs].append(per_step(envs))
    for envs, runs in rows.items():
        print(summary(f"{envs} envs: step call", runs))


def summary(label: str, runs: list[tuple[float, float]]) -> str:
    """``label``'s median step and physics over the rounds, and its Python (their difference), each round's too."""
    python = [t - p for t, p in runs]
    return (
        f"{label} {statistics.median(t for t, _ in runs):,.0f} us, physics "
        f"{statistics.median(p for _, p in runs):,.0f} us, Python {statistics.median(python):,.0f} us "
        f"(rounds: {', '.join(f'{x:.0f}' for x in python)})"
    )


if __name__ == "__main__":
    main()
