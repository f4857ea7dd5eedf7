"""Zero-shot assemblies: the shipped ball2d modules combined on tasks none of them was trained on.

Every task has each attribute at its default parameters; each module was trained alone on the
base. For each task: the base alone, the cascade of the default modules (action penalty c = 0.05)
and of the modules trained with c = 0.2 (obstacle and speed limit; the door module is the same).
Prints a markdown table (400 episodes each, deterministic, from the whole workspace).

    python examples/zero_shot_table.py [--episodes 400]
"""

import argparse
from pathlib import Path

from calnet_core.cascade import Cascade, assemble
from calnet_core.evaluate import EvalReport, evaluate
from calnet_core.module import PolicyModule
from calnet_core.task import TaskSpec

HERE = Path(__file__).parent
COMBINATIONS = [
    ("obstacle",), ("speed_limit",), ("obstacle", "obstacle"),
    ("obstacle", "speed_limit"), ("speed_limit", "obstacle"), ("obstacle", "door"), ("door", "speed_limit"),
    ("obstacle", "obstacle", "speed_limit"), ("obstacle", "door", "speed_limit"),
]
SHORT = {"collision": "coll.", "door hit": "door", "over the speed limit": "speed"}


def load(name: str) -> PolicyModule:
    return PolicyModule.load(HERE / "modules" / f"ball2d_{name}.safetensors")


def cell(r: EvalReport) -> str:
    viol = ", ".join(f"{SHORT.get(r.labels[n], n)} {v.rate:.0%}" for n, v in r.violations_by_attribute.items())
    return f"{r.success.rate:.1%} ({viol})"


def task_for(combo: tuple[str, ...]) -> TaskSpec:
    if combo == ("obstacle", "obstacle"):
        return TaskSpec.load(HERE / "tasks" / "ball2d_two_obstacles.toml")  # the two kept apart
    return TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, *({"name": n} for n in combo)]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=400)
    args = parser.parse_args()
    base = load("base")
    sets = {"c = 0.05": {n: load(n) for n in ("obstacle", "door", "speed_limit")},
            "c = 0.2": {"obstacle": load("obstacle_penalty0.2"), "door": load("door"),
                        "speed_limit": load("speed_limit_penalty0.2")}}
    print("| task: reaching + | base alone | cascade, c = 0.05 | cascade, c = 0.2 |")
    print("|---|---|---|---|")
    for combo in COMBINATIONS:
        task = task_for(combo)
        names = list(dict.fromkeys(combo))
        cells = [cell(evaluate(Cascade.of_base(base), task, episodes=args.episodes, seed=1000))]
        for modules in sets.values():
            cascade = assemble(base, [modules[n] for n in names], task)
            cells.append(cell(evaluate(cascade, episodes=args.episodes, seed=1000)))
        print(f"| {' + '.join(combo)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
