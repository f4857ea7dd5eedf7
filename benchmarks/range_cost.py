"""What drawing an attribute's parameters per environment and episode costs: the same task stepped
with its parameters at one point and with ``ranges = "declared"``, interleaved in one process.

    python benchmarks/range_cost.py [--envs 64] [--steps 400] [--repeats 6]

Random actions, physics on one thread; each figure is the fastest of the repeats, and the ratio is
drawn over fixed (1.0: no cost).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.task import TaskSpec


def spec(attribute: str, drawn: bool) -> TaskSpec:
    instance = {"name": attribute, **({"ranges": "declared"} if drawn else {})}
    return TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, instance]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=6)
    args = parser.parse_args()
    for attribute in ("obstacle", "door", "speed_limit", "force_disturbance"):
        envs = {drawn: BatchEnv(spec(attribute, drawn), num_envs=args.envs, seed=0, nthread=1) for drawn in (False, True)}
        actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, args.envs, 2))
        seconds: dict[bool, list[float]] = {False: [], True: []}
        for repeat in range(args.repeats):
            for drawn, env in envs.items():
                env.reset(seed=repeat)
                start = time.perf_counter()
                for action in actions:
                    env.step(action)
                seconds[drawn].append(time.perf_counter() - start)
        fixed, drawn = min(seconds[False]), min(seconds[True])
        rate = args.steps * args.envs
        print(f"{attribute}: one point {rate / fixed:,.0f} steps/s, drawn {rate / drawn:,.0f} steps/s, ratio {fixed / drawn:.3f}")


if __name__ == "__main__":
    main()
