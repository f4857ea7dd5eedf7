"""One-off (session 25): where an iteration's wall clock goes at train_speed.py's settings (the base
on ball2d reaching, 64 envs x 64 steps, minibatch 1024, 10 epochs, no curriculum, one torch
thread), from the metrics rows every training writes: the median rollout and update seconds of an
iteration (rank 0's, with workers) and the median time between two rows, after the first.

    python docs/results/speed/phases_s25.py                                  # one process
    python docs/results/speed/phases_s25.py workers=2 worker_split=networks  # any overrides
"""

import itertools
import statistics
import sys

import torch

from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.train import train_base


def main() -> None:
    torch.set_num_threads(1)
    cfg = TrainConfig.load(
        None,
        [
            "total_steps=262144",
            "curriculum.enabled=false",
            "checkpoint_every=0",
            "ppo.num_envs=64",
            "ppo.rollout_steps=64",
            "ppo.minibatch_size=1024",
            "ppo.epochs=10",
            *sys.argv[1:],
        ],
        defaults_for("base"),
    )
    rows = train_base(cfg.model_copy(update={"task": default_base_task("ball2d")}), progress=False).metrics[1:]
    rollout = statistics.median(r["rollout_seconds"] for r in rows) * 1e3
    update = statistics.median(r["update_seconds"] for r in rows) * 1e3
    iteration = statistics.median(b["time"] - a["time"] for a, b in itertools.pairwise(rows)) * 1e3
    print(
        f"{' '.join(sys.argv[1:]) or 'one process'}: rollout {rollout:.1f} ms, update {update:.1f} ms, "
        f"iteration {iteration:.1f} ms ({4096 / iteration * 1e3:,.0f} steps/s)"
    )


if __name__ == "__main__":
    main()
