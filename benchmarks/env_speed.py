"""Environment steps per second, as ratios against baselines run in the same process.

For each task: calnet's BatchEnv (64 environments, random actions) against
- the raw limit: the same compiled model stepped by mujoco.batch.Batch, same number of
  environments, threads and substeps, from the same initial state and replaying the controls
  calnet wrote, with no attribute, observation or reset work;
- Gymnasium's SyncVectorEnv over 64 single calnet environments.
Machines here are shared and noisy, so the ratios are what to read; each timing is the best of
several repeats.

    python benchmarks/env_speed.py [--envs 64] [--steps 300] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np
from mujoco import batch as mjbatch

from calnet_core import BatchEnv, CalnetEnv, simple_task

TASKS = {
    "ball2d + reaching + 2 obstacles": ("ball2d", ("reaching", "obstacle", "obstacle")),
    "arm3d + reaching + door": ("arm3d", ("reaching", "door")),
}


def best_of(repeats: int, fn) -> float:
    return min(fn() for _ in range(repeats))


def record_controls(env: BatchEnv, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The initial state and the controls calnet writes, so the raw run does the same physics."""
    env.reset(seed=0)
    initial = env.batch.state.copy()
    controls = np.empty((len(actions), env.num_envs, env.model.nu))
    for i, a in enumerate(actions):
        env.step(a)
        controls[i] = env.batch.bind("ctrl")
    return initial, controls


def time_calnet(env: BatchEnv, actions: np.ndarray) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - start


def time_raw(env: BatchEnv, initial: np.ndarray, controls: np.ndarray) -> float:
    raw = mjbatch.Batch(env.model, env.num_envs, nthread=env.batch.nthread, persistent=True)
    raw.state[:] = initial
    raw.forward()
    ctrl = raw.bind("ctrl")
    substeps = env.sim.substeps
    start = time.perf_counter()
    for u in controls:
        ctrl[:] = u
        raw.step(nstep=substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
    return time.perf_counter() - start


def time_sync_vector(robot: str, attributes, n: int, actions: np.ndarray) -> float:
    venv = gym.vector.SyncVectorEnv([lambda: CalnetEnv(robot=robot, attributes=attributes) for _ in range(n)])
    venv.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        venv.step(a.astype(np.float32))
    elapsed = time.perf_counter() - start
    venv.close()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"{args.envs} environments, {args.steps} steps, best of {args.repeats}; mujoco {mujoco.__version__}")
    for label, (robot, attributes) in TASKS.items():
        env = BatchEnv(simple_task(robot, *attributes), num_envs=args.envs, seed=0)
        actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, args.envs, env.robot.nu))
        t_calnet = best_of(args.repeats, lambda env=env, actions=actions: time_calnet(env, actions))
        initial, controls = record_controls(env, actions)
        t_raw = best_of(args.repeats, lambda env=env, i=initial, u=controls: time_raw(env, i, u))
        # SyncVectorEnv is slow: time a fifth of the steps and scale
        short = actions[: max(args.steps // 5, 10)]
        t_sync = best_of(max(1, args.repeats // 2), lambda r=robot, a=attributes, s=short: time_sync_vector(r, a, args.envs, s))
        t_sync *= len(actions) / len(short)
        sps = lambda t: args.envs * args.steps / t  # noqa: E731
        print(f"\n{label} ({env.sim.substeps} substeps a step, {env.batch.nthread} threads)")
        print(f"  calnet BatchEnv      {sps(t_calnet):>10,.0f} steps/s")
        print(f"  raw mujoco.batch     {sps(t_raw):>10,.0f} steps/s")
        print(f"  gym SyncVectorEnv    {sps(t_sync):>10,.0f} steps/s")
        print(f"  ratio calnet / raw limit       {t_raw / t_calnet:6.3f}   (target >= 0.8)")
        print(f"  ratio calnet / SyncVectorEnv   {t_sync / t_calnet:6.2f}x")


if __name__ == "__main__":
    main()
