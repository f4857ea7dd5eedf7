"""Training speed: calnet's PPO against Stable-Baselines3 PPO, and both against the raw physics.

All runs are interleaved round by round in one process, so that the machine's load (these are
shared, noisy machines) falls on every contender alike; each ratio is printed as its median over
the rounds with the lowest and highest round. Contenders, at identical hyperparameters (envs,
rollout length, minibatch, epochs, 64-64 tanh policy and value networks, one torch thread):

- calnet, synchronous loop (the default), overlapped (``ppo.overlap``), overlapped with the
  physics on two threads (``nthread = 2``: the physics takes the second core whenever the update
  leaves it idle), and two processes (``workers = 2``, calnet_core.learn.group) split by data (each
  its share of every minibatch) and by networks (``worker_split = "networks"``: one updates the
  policy, the other the value network), counted after the first iteration (the workers' start-up
  is printed apart);
- SB3 PPO on calnet's batched env (``calnet_core.adapters.sb3.CalnetVecEnv``): the strongest fair peer,
  with the physics on one thread and on two (the same care as calnet's two-thread contender);
- SB3 PPO on ``CalnetEnv`` copies in a ``DummyVecEnv`` (what a Gymnasium user would do first);
- the raw physics: the same compiled model stepped by ``mujoco.batch`` alone, the ceiling (on one
  thread, and on two: the ceiling of two processes).

Rates count the training loop only (environment construction excluded), like SB3's ``learn()``.

    pip install ".[bench]"; python benchmarks/train_speed.py [--steps 65536] [--rounds 3] [--envs 64 1024]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import torch

from calnet_core import CalnetEnv
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.train import train_base
from calnet_core.tasks.env import BatchEnv

TASK = default_base_task("ball2d")
NET = {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh, "log_std_init": -0.5}


def settings_for(envs: int) -> tuple[int, int, int, int]:
    """(environments, rollout length, minibatch, epochs): 4,096 steps a rollout at 64 envs."""
    rollout = max(8, 4096 // envs)
    return envs, rollout, min(1024, envs * rollout), 10


STARTUP: list[float] = []  # the workers' start-up, seconds (spawning, importing, building the env)


def calnet_rate(
    steps: int, settings: tuple[int, int, int, int], overlap: bool, workers: int = 1, nthread: int = 1, split: str = "data"
) -> float:
    """Steps per second of the training loop after its first iteration (the loop's own clock);
    with workers, the first iteration also waits for the worker processes to start, which is
    recorded in STARTUP instead."""
    envs, rollout, minibatch, epochs = settings
    cfg = TrainConfig.load(
        None,
        [
            f"total_steps={steps}",
            "curriculum.enabled=false",
            "checkpoint_every=0",
            f"ppo.num_envs={envs}",
            f"ppo.rollout_steps={rollout}",
            f"ppo.minibatch_size={minibatch}",
            f"ppo.epochs={epochs}",
            f"ppo.overlap={str(overlap).lower()}",
            f"workers={workers}",
            f"nthread={nthread}",
            f"worker_split='{split}'",
        ],
        defaults_for("base"),
    )
    rows = train_base(cfg.model_copy(update={"task": TASK}), progress=False).metrics
    first, last = rows[0], rows[-1]
    rate = (last["steps"] - first["steps"]) / (last["time"] - first["time"])
    if workers > 1:
        STARTUP.append(first["time"] - first["steps"] / rate)
    return rate


def sb3_rate(steps: int, settings: tuple[int, int, int, int], batched: bool, nthread: int = 1) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from calnet_core.adapters.sb3 import CalnetVecEnv

    envs, rollout, minibatch, epochs = settings
    if batched:
        venv = CalnetVecEnv(TASK, num_envs=envs, seed=0, nthread=nthread)
    else:
        venv = DummyVecEnv([lambda: gym.wrappers.FlattenObservation(CalnetEnv(TASK)) for _ in range(envs)])
    model = PPO(
        "MlpPolicy", venv, n_steps=rollout, batch_size=minibatch, n_epochs=epochs, policy_kwargs=dict(NET), device="cpu", seed=0, verbose=0
    )
    model.set_logger(Logger(None, []))  # else learn() leaves a /tmp/SB3-* folder
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - start)


def raw_rate(steps: int, envs: int, threads: int = 1) -> float:
    """Environment steps per second of the task's compiled model stepped by mujoco.batch alone."""
    env = BatchEnv(TASK, envs, seed=0, nthread=1)
    env.reset(seed=0)
    batch = mujoco.batch.Batch(env.model, envs, nthread=threads, persistent=True)
    calls = max(1, steps // envs)
    start = time.perf_counter()
    for _ in range(calls):
        batch.step(nstep=TASK.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
    return calls * envs / (time.perf_counter() - start)


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):6.2f}x  [{min(values):.2f}, {max(values):.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=65536, help="environment steps per training run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--envs", type=int, nargs="*", default=[64, 1024])
    parser.add_argument(
        "--dummy-max-envs",
        type=int,
        default=256,
        help="SB3 on a DummyVecEnv only up to this many envs (1024 Python envs take minutes to build)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    for envs in args.envs:
        settings = settings_for(envs)
        runs: dict[str, Callable[[], float]] = {
            "calnet": lambda s=settings: calnet_rate(args.steps, s, overlap=False),
            "calnet overlapped": lambda s=settings: calnet_rate(args.steps, s, overlap=True),
            "calnet overlapped, 2 physics threads": lambda s=settings: calnet_rate(args.steps, s, overlap=True, nthread=2),
            "calnet, 2 workers": lambda s=settings: calnet_rate(args.steps, s, overlap=False, workers=2),
            "calnet, 2 workers by networks": lambda s=settings: calnet_rate(args.steps, s, overlap=False, workers=2, split="networks"),
            "SB3 on CalnetVecEnv": lambda s=settings: sb3_rate(args.steps, s, batched=True),
            "SB3 on CalnetVecEnv, 2 threads": lambda s=settings: sb3_rate(args.steps, s, batched=True, nthread=2),
            "raw mujoco.batch": lambda e=envs: raw_rate(args.steps, e),
            "raw, 2 threads": lambda e=envs: raw_rate(args.steps, e, threads=2),
        }
        if envs <= args.dummy_max_envs:
            runs["SB3 on DummyVecEnv"] = lambda s=settings: sb3_rate(args.steps, s, batched=False)
        rates: dict[str, list[float]] = {k: [] for k in runs}
        STARTUP.clear()
        loads = []
        for _ in range(args.rounds):
            for name, run in runs.items():
                rates[name].append(run())
            loads.append(os.getloadavg()[0])
        env_n, rollout, minibatch, epochs = settings
        print(
            f"\n{env_n} envs x {rollout} steps, minibatch {minibatch}, {epochs} epochs, 64-64 tanh, ball2d reaching; "
            f"{args.steps:,} steps a run, {args.rounds} rounds, load average {min(loads):.1f}-{max(loads):.1f} on "
            f"{os.cpu_count()} cores"
        )
        for name, values in rates.items():
            print(f"  {name:36} {statistics.median(values):9,.0f} steps/s  [{min(values):,.0f}, {max(values):,.0f}]")

        def per_round(a: str, b: str, rates: dict[str, list[float]] = rates) -> list[float]:
            return [x / y for x, y in zip(rates[a], rates[b], strict=True)]

        print(f"  calnet / SB3 on CalnetVecEnv      {spread(per_round('calnet', 'SB3 on CalnetVecEnv'))}  (target >= 2x)")
        if "SB3 on DummyVecEnv" in rates:
            print(f"  calnet / SB3 on DummyVecEnv       {spread(per_round('calnet', 'SB3 on DummyVecEnv'))}")
        print(
            f"  calnet, 2 workers / SB3 on CalnetVecEnv, 2 threads  "
            f"{spread(per_round('calnet, 2 workers', 'SB3 on CalnetVecEnv, 2 threads'))}  (target >= 2x: the strongest peer)"
        )
        print(
            f"  calnet, 2 workers / SB3 on CalnetVecEnv  {spread(per_round('calnet, 2 workers', 'SB3 on CalnetVecEnv'))}"
            "  (the peer on one physics thread)"
        )
        print(
            f"  calnet, 2 workers by networks / SB3 on CalnetVecEnv, 2 threads  "
            f"{spread(per_round('calnet, 2 workers by networks', 'SB3 on CalnetVecEnv, 2 threads'))}"
            "  (target >= 2x: the strongest peer)"
        )
        print(f"  calnet, 2 workers by networks / by data  {spread(per_round('calnet, 2 workers by networks', 'calnet, 2 workers'))}")
        print(
            f"  calnet overlapped / SB3 on CalnetVecEnv  {spread(per_round('calnet overlapped', 'SB3 on CalnetVecEnv'))}"
            "  (steps/s only: the one-iteration lag costs samples)"
        )
        print(f"  calnet overlapped / synchronous   {spread(per_round('calnet overlapped', 'calnet'))}")
        print(
            f"  calnet, 2 workers / one process   {spread(per_round('calnet, 2 workers', 'calnet'))}"
            f"  (start-up of the workers, not counted: {statistics.median(STARTUP):.1f} s)"
        )
        print(f"  calnet / raw physics              {spread(per_round('calnet', 'raw mujoco.batch'))}  (target >= 0.8)")
        print(f"  overlapped / raw physics          {spread(per_round('calnet overlapped', 'raw mujoco.batch'))}")
        print(
            f"  overlapped, 2 physics threads / raw physics  "
            f"{spread(per_round('calnet overlapped, 2 physics threads', 'raw mujoco.batch'))}  (target >= 0.8)"
        )
        print(
            f"  overlapped, 2 physics threads / SB3 on CalnetVecEnv, 2 threads  "
            f"{spread(per_round('calnet overlapped, 2 physics threads', 'SB3 on CalnetVecEnv, 2 threads'))}"
        )
        print(
            f"  2 workers / raw physics           {spread(per_round('calnet, 2 workers', 'raw mujoco.batch'))}"
            f"  (and / raw on 2 threads: {spread(per_round('calnet, 2 workers', 'raw, 2 threads')).strip()})"
        )
        print(
            f"  2 workers by networks / raw physics  "
            f"{spread(per_round('calnet, 2 workers by networks', 'raw mujoco.batch'))}  (target >= 0.8)"
        )


if __name__ == "__main__":
    main()
