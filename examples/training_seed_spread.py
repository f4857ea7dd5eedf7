"""How much one training run moves a composed task: an attribute's module trained on the shipped
ball2d base with several training seeds (its config of examples/configs/, plus any overrides),
each evaluated alone and in the given composition tasks beside the shipped modules of the other
attributes, on the matrix's evaluation (400 episodes, seed 1000, `--order auto`). A variant of a
module's training is judged by its spread over training seeds, not by one run: the evaluation
seed moves a cell by a few points (examples/eval_seed_spread.py), the training seed by far more.

    python examples/training_seed_spread.py OUT_DIR [--attribute obstacle] [--seeds 3] [--first 0]
        [--set KEY=VALUE ...] [--task obstacle,obstacle ...] [--task-param obstacle.sees_target=true]
        [--pick K]

Each module is kept as OUT_DIR/seed_S/module.safetensors (a seed already trained there is
evaluated again, not retrained); the table goes to the screen and OUT_DIR/spread.md.

`--pick K` also judges each module alone on other episodes than the matrix's (`--pick-episodes`,
1000, seed 2000) and, of each K consecutive training seeds, keeps the best there: the choice a
user can make from the module's own task, before any composed task. The picks' cells follow the
table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from calnet_core.apps.composition import ATTRIBUTES, ModuleSet, parse_task_params
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_attribute
from calnet_core.policy.module import PolicyModule
from calnet_core.util.errors import ConfigError

HERE = Path(__file__).parent
PICK_SEED = 2000  # the picking episodes: not the matrix's (seed 1000)


def shipped() -> ModuleSet:
    return ModuleSet.from_pattern("shipped", str(HERE / "modules" / "ball2d_{attr}.safetensors"), ATTRIBUTES)


def trained(out: Path, attribute: str, seed: int, overrides: list[str]) -> PolicyModule:
    """The module of one training seed: trained now, or the one a previous run left in ``out``."""
    path = out / f"seed_{seed}" / "module.safetensors"
    if not path.is_file():
        config = TrainConfig.load(HERE / "configs" / f"{attribute}.toml", [f"seed={seed}", *overrides], defaults_for("attribute"))
        train_attribute(config, HERE / "modules" / "ball2d_base.safetensors", path.parent, progress=True)
    return PolicyModule.load(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--attribute", default="obstacle", choices=ATTRIBUTES)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first", type=int, default=0, help="the first training seed")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a training config override")
    parser.add_argument(
        "--task",
        action="append",
        metavar="A,B,...",
        help="a task's attributes after reaching (repeat; default: the attribute alone, twice "
        "and three times for the obstacle, else alone)",
    )
    parser.add_argument(
        "--task-param",
        action="append",
        default=[],
        metavar="ATTRIBUTE.KEY=VALUE",
        help="a parameter set on every instance of ATTRIBUTE in every task, for modules trained on it",
    )
    parser.add_argument(
        "--pick",
        type=int,
        default=0,
        metavar="K",
        help="of each K consecutive seeds, keep the best alone on other episodes (0: no picking)",
    )
    parser.add_argument("--pick-episodes", type=int, default=1000)
    args = parser.parse_args()
    a = args.attribute
    tasks = [tuple(t.split(",")) for t in args.task] if args.task else [(a,), (a, a), (a, a, a)] if a == "obstacle" else [(a,)]
    try:
        params = parse_task_params(args.task_param)
    except ConfigError as exc:
        raise SystemExit(f"--task-param: {exc}") from None
    torch.set_num_threads(1)
    others = shipped()
    rows: dict[tuple[str, ...], list[tuple[float, dict[str, float]]]] = {t: [] for t in tasks}
    seeds = list(range(args.first, args.first + args.seeds))
    own: list[float] = []  # each module alone on the picking episodes
    for seed in seeds:
        module = trained(args.out, a, seed, args.set)
        modules = ModuleSet("training seed", others.base, {**others.modules, a: module}, params)
        if args.pick:
            report = evaluate(modules.cascade((a,), modules.task((a,))), episodes=args.pick_episodes, seed=PICK_SEED)
            own.append(report.clean_success.rate)
            print(
                f"seed {seed}, {a} alone on the picking episodes ({args.pick_episodes}, seed {PICK_SEED}): clean "
                f"{report.clean_success.rate:.1%}",
                flush=True,
            )
        for names in tasks:
            report = evaluate(modules.cascade(names, modules.task(names), order="auto"), episodes=400, seed=1000)
            violations = {k: v.rate for k, v in report.violations_by_attribute.items()}
            rows[names].append((report.clean_success.rate, violations))
            print(
                f"seed {seed}, {' > '.join(names)}: clean {report.clean_success.rate:.1%} "
                f"[{report.clean_success.low:.1%}, {report.clean_success.high:.1%}], "
                + ", ".join(f"{k} {v:.1%}" for k, v in violations.items()),
                flush=True,
            )
    lines = [
        f"{a} module, training seeds {seeds[0]}-{seeds[-1]}, overrides: {' '.join(args.set) or 'none'}",
        "",
        "| task | clean success by training seed | mean [min, max] | violations, mean [min, max] |",
        "|---|---|---|---|",
    ]
    for names, results in rows.items():
        clean = np.array([c for c, _ in results])
        parts = []
        for attribute in results[0][1]:
            v = np.array([r[attribute] for _, r in results])
            parts.append(f"{attribute} {v.mean():.1%} [{v.min():.1%}, {v.max():.1%}]")
        lines.append(
            f"| {' > '.join(names)} | {' / '.join(f'{c:.1%}' for c in clean)} | {clean.mean():.1%} "
            f"[{clean.min():.1%}, {clean.max():.1%}] | {'; '.join(parts)} |"
        )
    if args.pick:
        lines += [
            "",
            f"Picked by the module alone on other episodes ({args.pick_episodes}, seed {PICK_SEED}), the best "
            f"of each {args.pick} consecutive training seeds:",
            "",
            "| seeds | alone on the picking episodes | pick | " + " | ".join(" > ".join(n) for n in tasks) + " |",
            "|---|---|---|" + "---|" * len(tasks),
        ]
        for start in range(0, len(seeds) - args.pick + 1, args.pick):
            group = range(start, start + args.pick)
            best = max(group, key=lambda k: own[k])  # the first of equals
            cells = [f"{rows[n][best][0]:.1%} ({', '.join(f'{v:.1%}' for v in rows[n][best][1].values())})" for n in tasks]
            lines.append(
                f"| {seeds[start]}-{seeds[start + args.pick - 1]} | "
                f"{' / '.join(f'{own[k]:.1%}' for k in group)} | {seeds[best]} | {' | '.join(cells)} |"
            )
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "spread.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
