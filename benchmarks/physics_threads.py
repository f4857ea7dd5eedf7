"""mujoco.batch on 1 or 2 physics threads (``nthread``): the same training, interleaved round by round
in one process. Results are bit-identical whatever the thread count; only the wall clock differs.

    python benchmarks/physics_threads.py [--rounds 3] [--steps 204800]
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

import torch

from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_attribute

HERE = Path(__file__).parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=204_800)
    args = parser.parse_args()
    torch.set_num_threads(1)
    loop: dict[int, list[float]] = {1: [], 2: []}
    for k in range(args.rounds):
        for threads in (1, 2):
            cfg = TrainConfig.load(
                HERE / "examples" / "configs" / "obstacle.toml",
                [f"nthread={threads}", f"total_steps={args.steps}", f"min_steps={args.steps}", "checkpoint_every=0"],
                defaults_for("attribute"),
            )
            rows = train_attribute(cfg, HERE / "examples" / "modules" / "ball2d_base.safetensors", progress=False).metrics
            loop[threads].append(rows[-1]["time"])
            print(
                f"round {k}: nthread={threads} {rows[-1]['time']:.2f} s (rollout "
                f"{sum(r['rollout_seconds'] for r in rows):.2f} s, update {sum(r['update_seconds'] for r in rows):.2f} s), "
                f"load {os.getloadavg()[0]:.2f}",
                flush=True,
            )
    one, two = statistics.median(loop[1]), statistics.median(loop[2])
    print(
        f"median: nthread=1 {one:.2f} s, nthread=2 {two:.2f} s; 1 thread / 2 threads = {one / two:.2f}x "
        f"(range {min(a / b for a, b in zip(loop[1], loop[2], strict=True)):.2f}-"
        f"{max(a / b for a, b in zip(loop[1], loop[2], strict=True)):.2f})"
    )


if __name__ == "__main__":
    main()
