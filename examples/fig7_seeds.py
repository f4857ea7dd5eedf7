"""Fig. 7 over seeds: summarize runs of examples/fig7.sh (one folder per seed).

For CALNet (the obstacle module on the frozen base), PPO + curriculum and PPO + reverse curriculum:
iterations and environment steps to the terminal random level (median and range over seeds;
CALNet's without the base's own cost, which is printed beside), and the final evaluation at
random level 1 (400 episodes, seed 1000; clean success first). Writes a JSON and a plot of the
random level against steps with every seed.

    python examples/fig7_seeds.py runs/fig7/seed0 runs/fig7/seed1 runs/fig7/seed2 --out docs/results/fig7

``--methods calnet`` summarizes folders that hold a CALNet run only (a variant of its config).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch

from calnet_core.apps.plot import read_metrics
from calnet_core.cascade.chain import load_policy
from calnet_core.cascade.evaluate import evaluate
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.task import TaskSpec

METHODS = {
    "calnet": ("CALNet (obstacle module on the base)", "cascade.safetensors"),
    "ppo_cl": ("PPO + curriculum", "module.safetensors"),
    "ppo_rcl": ("PPO + reverse curriculum", "module.safetensors"),
}
TASK = Path(__file__).parent / "tasks" / "ball2d_obstacle_way.toml"


def to_terminal(rows: list[dict]) -> tuple[int | None, int | None]:
    for r in rows:
        if r["random_level"] >= 1.0 - 1e-9:
            return r["iteration"], r["steps"]
    return None, None


def spread(values: list[int | None]) -> str:
    done = [v for v in values if v is not None]
    if not done:
        return "never"
    text = f"{statistics.median(done):,.0f} ({min(done):,}-{max(done):,})"
    return text + (f", {len(values) - len(done)} of {len(values)} never" if len(done) < len(values) else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="+", type=Path, help="fig7.sh output folders, one per seed")
    parser.add_argument("--out", type=Path, default=Path("docs/results/fig7"))
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS))
    args = parser.parse_args()
    methods = {m: METHODS[m] for m in args.methods}
    torch.set_num_threads(1)
    task = TaskSpec.load(TASK)
    results: dict[str, list[dict]] = {m: [] for m in methods}
    for folder in args.seeds:
        for method, (_, policy_file) in methods.items():
            rows = read_metrics(folder / method)
            iterations, steps = to_terminal(rows)
            policy = load_policy(folder / method / policy_file)
            report = evaluate(policy, task, episodes=args.episodes, seed=1000)
            results[method].append(
                {
                    "seed_folder": str(folder),
                    "iterations_to_terminal": iterations,
                    "steps_to_terminal": steps,
                    "iterations": rows[-1]["iteration"],
                    "clean_success": report.clean_success.rate,
                    "success": report.success.rate,
                    "collisions": report.violations_by_attribute["obstacle"].rate,
                }
            )
    base = PolicyModule.load(Path(__file__).parent / "modules" / "ball2d_base.safetensors").meta
    print(f"{len(args.seeds)} seeds; the base CALNet builds on cost {base.iterations} iterations, {base.steps:,} steps")
    print("| method | iterations to level 1 | steps to level 1 | clean success at level 1 | collisions |")
    print("|---|---|---|---|---|")
    for method, (label, _) in methods.items():
        rs = results[method]
        clean = ", ".join(f"{r['clean_success']:.1%}" for r in rs)
        coll = ", ".join(f"{r['collisions']:.1%}" for r in rs)
        print(
            f"| {label} | {spread([r['iterations_to_terminal'] for r in rs])} | "
            f"{spread([r['steps_to_terminal'] for r in rs])} | {clean} | {coll} |"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fig7_seeds.json").write_text(json.dumps(results, indent=2) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    colors = {"calnet": "tab:blue", "ppo_cl": "tab:orange", "ppo_rcl": "tab:green"}
    for method, (label, _) in methods.items():
        for k, folder in enumerate(args.seeds):
            rows = read_metrics(folder / method)
            ax.plot(
                [r["steps"] for r in rows],
                [r["random_level"] for r in rows],
                color=colors[method],
                alpha=0.8,
                label=label if k == 0 else None,
            )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("random level")
    ax.set_title(f"Fig. 7 over {len(args.seeds)} seeds: ball2d + obstacle (way placement)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "fig7_seeds.png", dpi=120)
    print(f"wrote {args.out / 'fig7_seeds.json'} and {args.out / 'fig7_seeds.png'}")


if __name__ == "__main__":
    main()
