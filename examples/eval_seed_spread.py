"""How much one 400-episode evaluation moves with its seed: the tasks that miss issue 7's target,
and each module alone (the bars are built on those), on the shipped ball2d modules (`--order
auto`), each over several evaluation seeds of 400 episodes, and pooled.

    python examples/eval_seed_spread.py [--seeds 8] [--first 1000] [--pattern 'DIR/{attr}.safetensors']
        [--task speed_limit,obstacle ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.evaluate import evaluate

PATTERN = str(Path(__file__).parent / "modules" / "ball2d_{attr}.safetensors")
TASKS = [("obstacle",), ("door",), ("speed_limit",), ("obstacle", "door"), ("door", "obstacle"), ("door", "speed_limit"), ("obstacle",) * 3]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--first", type=int, default=1000, help="the first evaluation seed (the matrix uses 1000)")
    parser.add_argument("--pattern", default=PATTERN, help="the module set, {attr} for each file (default: the shipped)")
    parser.add_argument(
        "--task",
        action="append",
        metavar="A,B,...",
        help="a task's attributes after reaching, in task order (repeat; default: the tasks above)",
    )
    args = parser.parse_args()
    tasks = [tuple(t.split(",")) for t in args.task] if args.task else TASKS
    torch.set_num_threads(1)
    modules = ModuleSet.from_pattern("set", args.pattern, ("obstacle", "door", "speed_limit", "force_disturbance"))
    seeds = range(args.first, args.first + args.seeds)
    print(
        f"| task | clean success, seed {args.first} | clean, mean [min, max] over {args.seeds} seeds | "
        "violations by attribute, mean [min, max] |\n|---|---|---|---|"
    )
    for names in tasks:
        cascade = modules.cascade(names, modules.task(names), order="auto")
        reports = [evaluate(cascade, episodes=400, seed=s) for s in seeds]
        clean = np.array([r.clean_success.rate for r in reports])
        parts = []
        for attribute in reports[0].violations_by_attribute:
            v = np.array([r.violations_by_attribute[attribute].rate for r in reports])
            parts.append(f"{attribute} {v.mean():.1%} [{v.min():.1%}, {v.max():.1%}]")
        print(
            f"| {' > '.join(names)} | {clean[0]:.1%} | {clean.mean():.1%} [{clean.min():.1%}, {clean.max():.1%}] | {'; '.join(parts)} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
