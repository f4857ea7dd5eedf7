"""One-off (session 26), a what-if: a ball2d reaching rollout step written by hand, with none of the
environment's generality (no plugin hooks, no info dicts, no checks, no episode records), on the
same compiled model, with the shipped base's policy and the normalizer's arithmetic (moments,
merge, normalize). Its Python per step (the step less its physics) is a floor for what a leaner
core could reach while still calling numpy and torch from Python. Each round times it and then
the collector's step on the same model (python_per_call_s26.py), in this process.

    python docs/results/speed/rollout_floor_s26.py [--envs 32] [--rounds 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

from calnet_core.learn.config import default_base_task
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.env import BatchEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))
import python_per_call_s26 as per_call  # the one-off beside this one

BASE = Path(__file__).resolve().parents[3] / "examples" / "modules" / "ball2d_base.safetensors"
T = 64


class HandRollout:
    def __init__(self, n: int):
        task = default_base_task("ball2d")
        self.env = BatchEnv(task, n, seed=0, nthread=1)
        self.env.reset(seed=0)
        self.n, self.substeps = n, task.substeps
        robot, reach = self.env.robot, self.env.attributes[0]
        module = PolicyModule.load(BASE)
        self.mean_fn = module.policy.frozen_mean()
        self.mean64, self.var64, self.count = (t.numpy() for t in (module.obs_norm.mean, module.obs_norm.var, module.obs_norm.count))
        self.robot, self.target = robot, reach.target_pos
        self.lo, self.hi = robot.jnt_range[:, 0].copy(), robot.jnt_range[:, 1].copy()
        self.touch = reach.touch_distance
        self.steps, self.last = np.zeros(n, dtype=np.int64), np.full(n, np.inf)
        self.rng = np.random.default_rng(0)
        k = self.env.observation_spaces["reaching"].shape[0]
        self.obs = np.empty((n, k), np.float32)
        self.buffers = (np.empty((T, n, k), np.float32), np.empty((T, n, 2), np.float32), np.empty((T, n), np.float32))
        self.noise = torch.randn(T, n, 2) * 0.3
        self.physics = 0.0

    def observe(self) -> None:
        r, obs = self.robot, self.obs
        ee = r.ee_pos[:, :2]
        obs[:, 0:2], obs[:, 2:4], obs[:, 4:6], obs[:, 6:8] = r.qpos, r.qvel, ee, r.ee_vel[:, :2]
        obs[:, 8:10], obs[:, 10:12] = self.target[:, :2], self.target[:, :2] - ee

    def rollout(self) -> None:
        r, b, n, mean64, var64, count = self.robot, self.env.batch, self.n, self.mean64, self.var64, self.count
        seen, acts, rewards = self.buffers
        for t in range(T):
            self.observe()
            x = self.obs.astype(np.float64)
            m, v = x.mean(0), x.var(0)
            c = float(count)
            total, d = c + n, m - mean64
            var64[:] = (var64 * c + v * n + d * d * c * n / total) / total
            mean64 += d * n / total
            count[...] = total
            z = np.clip((self.obs - mean64.astype(np.float32)) / np.sqrt(var64.astype(np.float32) + np.float32(1e-8)), -10, 10)
            out = self.mean_fn(torch.from_numpy(z)) + self.noise[t]
            action = out.clamp(-1.0, 1.0).numpy().astype(np.float64)
            r.ctrl[:] = np.clip(r.qpos + r.params.position_step * action, self.lo, self.hi)
            start = time.perf_counter()
            b.step(nstep=self.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
            self.physics += time.perf_counter() - start
            self.steps += 1
            dist = np.sqrt(np.add.reduce((r.ee_pos - self.target) ** 2, axis=1))
            reached = dist <= self.touch
            reward = 10.0 * reached + 2.0 * (np.where(np.isinf(self.last), dist, self.last) - dist)
            self.last[:] = dist
            done = reached | (self.steps >= 200)
            seen[t], acts[t], rewards[t] = z, out.numpy(), reward
            if done.any():
                ids = np.flatnonzero(done)
                b.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
                self.steps[ids] = 0
                keys = self.rng.random((len(ids), len(r._configs)))
                r.qpos[ids] = r._configs[keys.argmax(axis=1)]
                r.qvel[ids] = 0.0
                b.forward(ids)
                self.last[ids] = np.inf


def per_step(n: int, calls: int = 8) -> tuple[float, float]:
    """Microseconds of a hand-written step and of its physics, the best of five runs of ``calls`` rollouts."""
    hand = HandRollout(n)
    hand.rollout()
    best = (float("inf"), 0.0)
    for _ in range(5):
        hand.physics = 0.0
        start = time.perf_counter()
        for _ in range(calls):
            hand.rollout()
        best = min(best, ((time.perf_counter() - start) / (calls * T) * 1e6, hand.physics / (calls * T) * 1e6))
    return best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    hand, collector = [], []
    for _ in range(args.rounds):
        hand.append(per_step(args.envs))
        mujoco.batch.Batch.step = per_call.timed_step  # the collector's physics, timed by a wrapper
        collector.append(per_call.per_step(args.envs))
        mujoco.batch.Batch.step = per_call._step
    print(per_call.summary(f"{args.envs} envs, hand-written step:", hand))
    print(per_call.summary(f"{args.envs} envs, the collector's step:", collector))


if __name__ == "__main__":
    main()
