"""Why two workers are not twice one process: waiting at the exchanges, or two processes sharing the machine?

A worker of a ``workers = 2`` run at 64 envs steps 32 envs and updates on half of each minibatch.
This times, per iteration (medians, the first two iterations left out; ball2d reaching, 64 steps
a rollout, 10 epochs), in the same process, round by round:

- *alone*: one process training the worker's share (32 envs, minibatch 512), the other core idle;
- *side by side*: two such processes at once, independent (no exchange);
- *2 workers*: the data-parallel run (64 envs, minibatch 1024), with rank 0's time spent waiting
  for the other process at the exchanges (the normalizers' pipeline, the gradients, the episodes);
- *one process, 64 envs*: what the two workers replace (64 envs, minibatch 1024).

If the workers' iteration is the side-by-side one and rank 0 hardly waits, the cost is the
machine's (two busy cores are each slower than one), not the exchanges'.

    python benchmarks/worker_contention.py [--rounds 2] [--steps 131072]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time

import torch

from calnet_core.learn import group as parallel
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.runlog import RunLog
from calnet_core.learn.train import train_base


def config(envs: int, minibatch: int, workers: int, steps: int) -> TrainConfig:
    cfg = TrainConfig.load(
        None,
        [
            "curriculum.enabled=false",
            "checkpoint_every=0",
            f"ppo.num_envs={envs}",
            "ppo.rollout_steps=64",
            f"ppo.minibatch_size={minibatch}",
            f"workers={workers}",
            f"total_steps={steps}",
        ],
        defaults_for("base"),
    )
    return cfg.model_copy(update={"task": default_base_task()})


def medians(rows: list[dict], waits: list[float] | None = None) -> tuple[float, float, float]:
    rows = rows[2:]
    rollout = statistics.median(r["rollout_seconds"] for r in rows)
    update = statistics.median(r["update_seconds"] for r in rows)
    waited = statistics.median(waits[2:]) if waits else 0.0
    return rollout * 1e3, update * 1e3, waited * 1e3


def alone(steps: int, out: mp.Queue | None = None, envs: int = 32) -> tuple[float, float, float]:
    torch.set_num_threads(1)
    result = medians(train_base(config(envs, 16 * envs, 1, steps), progress=False).metrics)
    if out is not None:
        out.put(result)
    return result


def side_by_side(steps: int) -> list[tuple[float, float, float]]:
    ctx = mp.get_context("spawn")
    out: mp.Queue = ctx.Queue()
    procs = [ctx.Process(target=alone, args=(steps, out)) for _ in range(2)]
    for p in procs:
        p.start()
    results = [out.get() for _ in procs]
    for p in procs:
        p.join()
    return results


def two_workers(steps: int) -> tuple[float, float, float]:
    """The data-parallel run; rank 0's waits at the exchanges, per iteration."""
    total = [0.0]
    take = parallel.Group._take

    def timed(self, semaphore):  # type: ignore[no-untyped-def]
        start = time.perf_counter()
        try:
            take(self, semaphore)
        finally:
            total[0] += time.perf_counter() - start

    per_iteration: list[float] = []
    write = RunLog.write

    def log(self, row):  # type: ignore[no-untyped-def]
        per_iteration.append(total[0] - sum(per_iteration))
        write(self, row)

    parallel.Group._take, RunLog.write = timed, log  # type: ignore[method-assign]
    try:
        rows = train_base(config(64, 1024, 2, steps), progress=False).metrics
    finally:
        parallel.Group._take, RunLog.write = take, write  # type: ignore[method-assign]
    return medians(rows, per_iteration)


def show(name: str, r: tuple[float, float, float]) -> None:
    rollout, update, waited = r
    extra = f", of it waiting {waited:.1f} ms" if waited else ""
    print(f"  {name:38} iteration {rollout + update:6.1f} ms: rollout {rollout:5.1f}, update {update:5.1f}{extra}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=131072)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("ball2d reaching, one worker's share: 32 envs x 64 steps, minibatch 512 (per process), 10 epochs")
    for k in range(args.rounds):
        print(f"round {k + 1}")
        show("alone (one process, other core idle)", alone(args.steps))
        for i, r in enumerate(side_by_side(args.steps)):
            show(f"side by side, process {i}", r)
        show("2 workers, rank 0 (64 envs, mb 1024)", two_workers(args.steps))
        show("one process, 64 envs, mb 1024", alone(args.steps, envs=64))


if __name__ == "__main__":
    main()
