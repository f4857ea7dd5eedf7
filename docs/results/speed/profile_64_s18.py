"""The base's training loop on train_speed.py's settings, for a profiler (2026-12-20): 327,680 steps
of ball2d reaching, ENVS envs x 4096 / ENVS steps, minibatch 1024, 10 epochs, no curriculum.

    python docs/results/speed/profile_64_s18.py true|false [ENVS]     # overlapped or synchronous
    py-spy record -r 250 --format raw -o sync64.txt --nonblocking -- python docs/results/speed/profile_64_s18.py false 64
"""

import sys
import time

import torch

from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.train import train_base

torch.set_num_threads(1)
overlap = sys.argv[1]
envs = int(sys.argv[2]) if len(sys.argv) > 2 else 64
rollout = max(8, 4096 // envs)
cfg = TrainConfig.load(
    None,
    [
        "total_steps=327680",
        "curriculum.enabled=false",
        "checkpoint_every=0",
        f"ppo.num_envs={envs}",
        f"ppo.rollout_steps={rollout}",
        "ppo.minibatch_size=1024",
        "ppo.epochs=10",
        f"ppo.overlap={overlap}",
    ],
    defaults_for("base"),
)
start = time.perf_counter()
train_base(cfg.model_copy(update={"task": default_base_task("ball2d")}), progress=False)
print("wall", time.perf_counter() - start)
