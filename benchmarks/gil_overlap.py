"""Does the physics run beside other work in a second thread? (what the overlapped loop relies on)

Steps ``mujoco.batch`` (ball2d reaching, 1024 envs) for 60 steps in one thread while the main
thread does one kind of work, and prints the wall clock against each alone: a together-time near
the larger of the two means the two ran at once, near their sum means they took turns.

- pure Python (a loop holding the GIL): tells whether the physics releases the GIL;
- torch (1024 x 64 matmul, tanh, backward, one torch thread): the update's kind of work;
- numpy (1024 x 64 matmul and tanh).

    python benchmarks/gil_overlap.py
"""

from __future__ import annotations

import threading
import time

import mujoco
import numpy as np
import torch

from calnet_core.learn.config import default_base_task
from calnet_core.tasks.compose import compose
from calnet_core.tasks.env import BatchEnv


def main() -> None:
    torch.set_num_threads(1)
    env = BatchEnv(compose(default_base_task()), 1024, seed=0)
    env.reset(seed=0)

    def physics() -> None:
        for _ in range(60):
            env.batch.step(nstep=env.sim.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)

    x, w = torch.randn(1024, 64), torch.randn(64, 64, requires_grad=True)
    a, m = np.random.rand(1024, 64).astype(np.float32), np.random.rand(64, 64).astype(np.float32)

    def with_torch() -> None:
        for _ in range(2000):
            torch.tanh(x @ w).sum().backward()

    def with_python() -> None:
        total = 0
        for i in range(10_000_000):
            total += i

    def with_numpy() -> None:
        for _ in range(3000):
            np.tanh(a @ m)

    for name, other in (("pure Python", with_python), ("torch", with_torch), ("numpy", with_numpy)):
        t = time.perf_counter()
        physics()
        alone_physics = time.perf_counter() - t
        t = time.perf_counter()
        other()
        alone_other = time.perf_counter() - t
        thread = threading.Thread(target=physics)
        t = time.perf_counter()
        thread.start()
        other()
        thread.join()
        together = time.perf_counter() - t
        print(
            f"{name:12} physics {alone_physics:.2f} s, {name} {alone_other:.2f} s, together {together:.2f} s "
            f"(their sum {alone_physics + alone_other:.2f}, the larger {max(alone_physics, alone_other):.2f})",
            flush=True,
        )
    env.close()


if __name__ == "__main__":
    main()
