"""The composition matrix: separately trained modules assembled zero-shot on tasks none of them saw.

For each module set (a base and one module per attribute, each trained alone on the base) and each
task (every attribute alone, every ordered pair of different attributes, three obstacles), the
cascade and the base alone are evaluated on the same 400 episodes from the whole workspace.
Prints a markdown table (clean success first), writes one JSON file per set and a heatmap (into
./composition_matrix unless --json-dir and --heatmap say otherwise: a run never overwrites the docs').

    python examples/composition_matrix.py                                  # the shipped modules
    python examples/composition_matrix.py --set v1='runs/v1/{attr}/module.safetensors' --set ...
    python examples/composition_matrix.py --from-json docs/results/composition/*.json  # redraw only
    python examples/composition_matrix.py --from-json S1000/*.json S1001/*.json  # one set's seeds, pooled
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from calnet_core.apps.composition import (
    ATTRIBUTES,
    Cell,
    ModuleSet,
    alone_rates,
    composition_tasks,
    evaluate_set,
    finetune_cell,
    meets_targets,
    parse_task_params,
    pooled_cells,
)
from calnet_core.util.errors import CalnetError

HERE = Path(__file__).parent
SHIPPED = str(HERE / "modules" / "ball2d_{attr}.safetensors")
SHORT = {"obstacle": "coll.", "door": "door", "speed_limit": "speed", "force_disturbance": "force"}


def rate(r) -> str:
    return f"{r.rate:.1%} [{r.low:.1%}, {r.high:.1%}]"


def violations(report) -> str:
    return ", ".join(f"{SHORT.get(n, n)} {v.rate:.1%}" for n, v in report.violations_by_attribute.items()) or "-"


def table(results: dict[str, list[Cell]]) -> list[str]:
    """One row per (set, task): clean success, then success and each violation, and the base alone."""
    lines = [
        "| set | task: reaching + | cascade order | clean success [95% CI] | success | violations "
        "| base alone: clean, violations | meets target |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, cells in results.items():
        alone = alone_rates(cells)
        for c in cells:
            ok = "" if len(c.names) == 1 else ("yes" if meets_targets(c, alone) else "no")
            lines.append(
                f"| {name} | {c.label} | {' > '.join(c.stages)} | {rate(c.cascade.clean_success)} "
                f"| {c.cascade.success.rate:.1%} | "
                f"{violations(c.cascade)} | {c.base_alone.clean_success.rate:.1%}, {violations(c.base_alone)} | {ok} |"
            )
    return lines


def wide(results: dict[str, list[Cell]]) -> list[str]:
    """Variant x task: one row per task, one column per set; each cell is clean success, then each
    violation rate (a * marks a composed task that meets the target)."""
    names = list(results)
    tasks = list(dict.fromkeys(c.names for cells in results.values() for c in cells))
    lines = ["| task: reaching + | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for task in tasks:
        row = []
        for name in names:
            alone = alone_rates(results[name])
            cell = next((c for c in results[name] if c.names == task), None)
            if cell is None:
                row.append("")
                continue
            mark = "*" if len(task) > 1 and meets_targets(cell, alone) else ""
            row.append(f"{cell.cascade.clean_success.rate:.1%}{mark} ({violations(cell.cascade)})")
        lines.append(f"| {' > '.join(task)} | " + " | ".join(row) + " |")
    return lines


def summary(results: dict[str, list[Cell]]) -> list[str]:
    """Per set: mean and worst clean success over the composed tasks, and how many meet the target."""
    lines = ["| set | mean clean success | worst clean success | composed tasks meeting the target |", "|---|---|---|---|"]
    for name, cells in results.items():
        alone = alone_rates(cells)
        composed = [c for c in cells if len(c.names) > 1]
        if not composed:
            continue
        worst = min(composed, key=lambda c: c.cascade.clean_success.rate)
        mean = sum(c.cascade.clean_success.rate for c in composed) / len(composed)
        met = sum(meets_targets(c, alone) for c in composed)
        lines.append(f"| {name} | {mean:.1%} | {worst.cascade.clean_success.rate:.1%} ({worst.label}) | {met} / {len(composed)} |")
    return lines


def heatmap(results: dict[str, list[Cell]], path: Path) -> None:
    """One panel per set: clean success of first > second (the diagonal: the module alone)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    sets = list(results)
    fig, axes = plt.subplots(1, len(sets), figsize=(max(6.0, 4.2 * len(sets)), 4.8), squeeze=False)
    for ax, name in zip(axes[0], sets, strict=True):
        cells = {c.names: c for c in results[name]}
        attrs = [a for a in ATTRIBUTES if (a,) in cells]
        grid = np.full((len(attrs), len(attrs)), np.nan)
        for i, first in enumerate(attrs):
            for j, second in enumerate(attrs):
                cell = cells.get((first,) if i == j else (first, second))
                if cell is not None:
                    grid[i, j] = cell.cascade.clean_success.rate
        ax.imshow(grid, vmin=0.5, vmax=1.0, cmap="RdYlGn")
        for (i, j), v in np.ndenumerate(grid):
            if not np.isnan(v):
                ax.text(j, i, f"{v:.0%}", ha="center", va="center", fontsize=10)
        short = [a.replace("_", "\n") for a in attrs]
        ax.set_xticks(range(len(attrs)), short, fontsize=8)
        ax.set_yticks(range(len(attrs)), short, fontsize=8)
        ax.set_xlabel("second attribute of the task")
        ax.set_ylabel("first attribute of the task")
        three = cells.get(("obstacle", "obstacle", "obstacle"))
        extra = f"\nobstacle x3: {three.cascade.clean_success.rate:.1%}" if three else ""
        ax.set_title(f"{name}{extra}", fontsize=10)
    fig.suptitle(
        "clean success (reached, no violation) of zero-shot cascades, 400 episodes each\n"
        "row: the task's first attribute, column: its second; diagonal: the module alone",
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def slug(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name).strip("_").replace("__", "_")


def save(path: Path, name: str, cells: list[Cell], **info: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"name": name, **info, "cells": [c.model_dump(mode="json") for c in cells]}, indent=1) + "\n")


def printed(c: Cell, prefix: str = "") -> None:
    print(f"  {prefix}{c.label} ({' > '.join(c.stages)}): clean {c.cascade.clean_success.rate:.1%}, {violations(c.cascade)}", flush=True)


def finetuned(modules: ModuleSet, cells: list[Cell], steps: int, order: str, episodes: int, seed: int) -> list[Cell]:
    """The composed cells that miss the target, with their last module fine-tuned on the task."""
    alone = alone_rates(cells)
    out = [c for c in cells if len(c.names) == 1]
    for c in cells:
        if len(c.names) == 1 or meets_targets(c, alone) or len(set(c.names)) < len(c.names):
            continue  # a module bound to several instances is not fine-tuned alone
        cell, spent = finetune_cell(modules, c.names, steps, order=order, episodes=episodes, eval_seed=seed)
        printed(cell, f"fine-tuned {spent:,} steps: ")
        out.append(cell)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=PATTERN",
        help="a module set: PATTERN names its files with {attr} (base, obstacle, ...); patterns joined by | are tried in turn",
    )
    parser.add_argument(
        "--order", action="append", choices=["given", "auto", "search"], help="the assembler's order (repeat to compare; default: given)"
    )
    parser.add_argument(
        "--finetune",
        type=int,
        default=0,
        metavar="STEPS",
        help="also fine-tune the last module of each composed cascade that misses the target, "
        "for STEPS environment steps on its task (the paper's fallback)",
    )
    parser.add_argument(
        "--task-param",
        action="append",
        default=[],
        metavar="ATTRIBUTE.KEY=VALUE",
        help="set a parameter on every instance of ATTRIBUTE in every task (a TOML value), e.g. "
        "obstacle.sees_target=true for modules trained with it",
    )
    parser.add_argument(
        "--instances",
        choices=["shared", "series"],
        default="shared",
        help="how a cascade feeds the instances of one module (three obstacles): 'shared', the "
        "default since it existed, or 'series', as every matrix before it",
    )
    parser.add_argument(
        "--ranges",
        action="store_true",
        help="every attribute instance draws its declared parameter ranges at every episode (ranges = 'declared')",
    )
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--seed", type=int, default=1000, help="evaluation seed (training used 0 and 1)")
    parser.add_argument(
        "--json-dir",
        type=Path,
        default=Path("composition_matrix"),
        help="where each set's JSON goes (default: ./composition_matrix; the docs' are in docs/results/composition)",
    )
    parser.add_argument(
        "--heatmap", type=Path, help="the heatmap image (default: JSON_DIR/composition.png; the docs' is docs/images/composition.png)"
    )
    parser.add_argument("--from-json", type=Path, nargs="*", help="redraw from saved sets, no evaluation")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)  # small MLPs: one thread is fastest, and leaves the other core to a training
    results: dict[str, list[Cell]] = {}
    runs: dict[str, list[list[Cell]]] = {}
    for path in args.from_json or []:  # one set's files of several evaluation seeds are pooled
        data = json.loads(path.read_text())
        runs.setdefault(data["name"], []).append([Cell.model_validate(c) for c in data["cells"]])
    for name, cells in runs.items():
        results[name if len(cells) == 1 else f"{name}, {len(cells)} seeds pooled"] = cells[0] if len(cells) == 1 else pooled_cells(cells)
    try:
        params = parse_task_params(args.task_param)
    except CalnetError as exc:
        raise SystemExit(f"--task-param: {exc}") from None
    for item in [] if args.from_json else args.set or [f"shipped={SHIPPED}"]:
        set_name, _, pattern = item.partition("=")
        try:
            modules = ModuleSet.from_pattern(set_name, pattern)
        except CalnetError as exc:
            raise SystemExit(f"module set {set_name!r}: {exc}") from None
        modules.task_params, modules.instances, modules.ranges = params, args.instances, args.ranges
        for order in args.order or ["given"]:
            name = set_name if order == "given" else f"{set_name}, order {order}"
            name += ", instances in series" if args.instances == "series" else ""
            name += ", parameters drawn from their ranges" if args.ranges else ""
            info = {"pattern": pattern, "order": order, "instances": args.instances, "episodes": args.episodes, "seed": args.seed}
            info["ranges"] = args.ranges
            results[name] = evaluate_set(modules, composition_tasks(), episodes=args.episodes, seed=args.seed, order=order, on_cell=printed)
            save(args.json_dir / f"{slug(name)}.json", name, results[name], **info)
            if args.finetune:
                tuned = f"{name}, fine-tuned {args.finetune:,} steps"
                results[tuned] = finetuned(modules, results[name], args.finetune, order, args.episodes, args.seed)
                save(args.json_dir / f"{slug(tuned)}.json", tuned, results[tuned], finetune_steps=args.finetune, **info)
    print("\n".join(summary(results)))
    print()
    print("\n".join(wide(results)))
    print()
    print("\n".join(table(results)))
    image = args.heatmap or args.json_dir / "composition.png"
    image.parent.mkdir(parents=True, exist_ok=True)
    heatmap(results, image)
    print(f"\nheatmap written to {image}")


if __name__ == "__main__":
    main()
