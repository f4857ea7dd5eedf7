"""Three obstacles trained directly: the reference for the zero-shot cascade. Plain PPO, one
network on the robot's and all three obstacles' states, trained on three obstacles
(`examples/tasks/ball2d_three_obstacles_shaped.toml`: the obstacle module's training reward before
its collision penalty of 10, a collision ending the episode, the matrix's three stretches of the way), with the curriculum (CL)
and with the reverse curriculum (RCL), and judged on the matrix's three-obstacle evaluation (400
episodes, seed 1000) beside the shipped zero-shot cascade (the obstacle module bound three times,
`--order auto`), on the same episodes.

    python examples/three_obstacles_reference.py OUT_DIR [--seeds 2] [--steps 6000000] [--methods cl rcl] [--task TOML]
        [--set KEY=VALUE ...]

`--task examples/tasks/ball2d_three_obstacles_penalty30.toml` trains on the shipped module's own
reward (a collision costing 30, as examples/configs/obstacle.toml has it). `--set` passes overrides
to every training, e.g. `--set curriculum.metric=success --set curriculum.threshold=0.5`: the
curriculum's default rule (an average return above 8) is a return scale, which a collision cost of
30 moves.

Each policy is trained by `calnet train ppo --task TASK [--reverse] --steps STEPS --set
min_steps=STEPS [--set KEY=VALUE ...] --seed S --out OUT_DIR/METHOD_seed_S` (a policy already there is judged again, not
retrained); the table goes to the screen and OUT_DIR/reference.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import torch

from calnet_core.apps.composition import ATTRIBUTES, ModuleSet, composition_task
from calnet_core.cascade.chain import FlatPolicy
from calnet_core.cascade.evaluate import EvalReport, evaluate
from calnet_core.policy.module import PolicyModule

HERE = Path(__file__).parent
TASK = HERE / "tasks" / "ball2d_three_obstacles_shaped.toml"
THREE = ("obstacle",) * 3


def trained(out: Path, method: str, seed: int, steps: int, task: Path = TASK, overrides: tuple[str, ...] = ()) -> Path:
    run = out / f"{method}_seed_{seed}"
    if not (run / "module.safetensors").is_file():
        cmd = [
            sys.executable,
            "-m",
            "calnet_cli.main",
            "train",
            "ppo",
            "--task",
            str(task),
            "--steps",
            str(steps),
            "--set",
            f"min_steps={steps}",
            "--seed",
            str(seed),
            "--out",
            str(run),
            "--force",
            "--quiet",
        ]
        cmd += [arg for kv in overrides for arg in ("--set", kv)]
        subprocess.run(cmd + (["--reverse"] if method == "rcl" else []), check=True)
    return run / "module.safetensors"


def row(label: str, r: EvalReport) -> str:
    c = r.clean_success
    by = ", ".join(f"{k} {x.rate:.1%}" for k, x in r.violations.items())
    return (
        f"| {label} | {c.rate:.1%} [{c.low:.1%}, {c.high:.1%}] | {r.success.rate:.1%} | "
        f"{r.violations_by_attribute['obstacle'].rate:.1%} ({by}) |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--first", type=int, default=0, help="the first training seed")
    parser.add_argument("--steps", type=int, default=6_000_000)
    parser.add_argument("--methods", nargs="+", choices=["cl", "rcl"], default=["cl", "rcl"])
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--seed", type=int, default=1000, help="the evaluation seed")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every training (repeatable)",
    )
    parser.add_argument("--task", type=Path, default=TASK, help="the training task (default: %(default)s)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = composition_task(THREE)
    shipped = ModuleSet.from_pattern("shipped", str(HERE / "modules" / "ball2d_{attr}.safetensors"), ATTRIBUTES)
    matrix = " (the matrix's evaluation)" if (args.episodes, args.seed) == (400, 1000) else ""
    lines = [
        f"Three obstacles, {args.episodes} episodes, seed {args.seed}{matrix}; trained on {args.task.name}",
        "",
        "| policy | clean success [95% CI] | success | collisions, any (by obstacle) |",
        "|---|---|---|---|",
    ]
    zero_shot = evaluate(shipped.cascade(THREE, task, order="auto"), episodes=args.episodes, seed=args.seed)
    lines.append(row("zero-shot: the shipped obstacle module bound three times", zero_shot))
    print(lines[-1], flush=True)
    names = {"cl": "PPO + curriculum", "rcl": "PPO + reverse curriculum"}
    for method in args.methods:
        for seed in range(args.first, args.first + args.seeds):
            path = trained(args.out, method, seed, args.steps, args.task, tuple(args.overrides))
            r = evaluate(FlatPolicy(PolicyModule.load(path)), task, episodes=args.episodes, seed=args.seed)
            lines.append(row(f"{names[method]} on three obstacles, {args.steps:,} steps, seed {seed}", r))
            print(lines[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "reference.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
