"""Where one training step goes, per environment step, in one process: a whole rollout step
(``Collector.collect``), the environment's step alone (the same number of environments, random
actions), the physics alone (``mujoco.batch`` stepping the same model), and the lean update's
share. The rollout's own cost (policy, normalizers, bookkeeping) is the rollout minus the env.

    python benchmarks/step_costs.py [--envs 32 64] [--repeats 5]

A worker of ``workers = 2`` at 64 envs steps 32. The physics runs on one thread, as in a training
(``nthread = 1``). Each figure is the fastest of the repeats.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
import torch

from calnet_core.learn.collector import Collector
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.train import new_module
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.registry import load_registry


def fastest(run, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best


def costs(envs: int, repeats: int) -> dict[str, float]:
    steps = 4096 // 64  # the rollout length of 64 envs x 64 steps
    minibatch = min(1024, envs * steps // 4)
    cfg = TrainConfig.load(
        None,
        ["curriculum.enabled=false", f"ppo.num_envs={envs}", f"ppo.rollout_steps={steps}", f"ppo.minibatch_size={minibatch}"],
        defaults_for("base"),
    )
    env = BatchEnv(default_base_task("ball2d"), num_envs=envs, seed=0, nthread=cfg.nthread)
    module = new_module(env, "reaching", "base", cfg, load_registry())
    generator = torch.Generator().manual_seed(0)
    collector = Collector(env, module, cfg.ppo, cfg.compensate, cfg.seed, None, generator)
    updater = LeanUpdater(module.policy, module.value, cfg.ppo.learning_rate)
    rollout = collector.collect(1.0, 0.0)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps, envs, 2))

    def env_alone() -> None:
        for t in range(steps):
            env.step(actions[t])

    def physics_alone() -> None:
        for _ in range(steps):
            env.batch.step(nstep=env.sim.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)

    per_step = 1e6 / steps
    return {
        "rollout": fastest(lambda: collector.collect(1.0, 0.0), repeats) * per_step,
        "env": fastest(env_alone, repeats) * per_step,
        "physics": fastest(physics_alone, repeats) * per_step,
        "update": fastest(lambda: updater.update(*rollout, cfg.ppo, generator), repeats) * per_step,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="*", default=[32, 64])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for envs in args.envs:
        c = costs(envs, args.repeats)
        print(
            f"{envs:5d} envs, us per rollout step: rollout {c['rollout']:.0f} (env {c['env']:.0f}, of it physics "
            f"{c['physics']:.0f}; policy, normalizers and bookkeeping {c['rollout'] - c['env']:.0f}), "
            f"update {c['update']:.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
