"""Does the overlapped loop (ppo.overlap) cost sample efficiency? Synchronous against overlapped,
several seeds each, interleaved in one process; the ball2d base under the curriculum
(examples/configs/base.toml) and an obstacle module on the shipped base. With ``--compare
workers``: one process against two data-parallel workers (``workers = 2``) instead.

Prints, per mode, the steps to the terminal random level and the wall clock of each run, and the
median ratio of the wall clocks; plots every seed's curves against environment steps.

    python benchmarks/overlap.py [--seeds 3] [--out runs/overlap] [--compare overlap|workers]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from calnet_core.apps.plot import plot_runs
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.loop import seed_everything
from calnet_core.learn.train import train_attribute, train_base

HERE = Path(__file__).parent.parent
COMPARISONS = {
    "overlap": {"synchronous": "ppo.overlap=false", "overlapped": "ppo.overlap=true"},
    "workers": {"one process": "workers=1", "2 workers": "workers=2"},
}
MODES = COMPARISONS["overlap"]


def first_terminal(rows: list[dict]) -> int | None:
    """Environment steps when the random level first reached 1 (None: never)."""
    return next((r["steps"] for r in rows if r["random_level"] >= 1.0 - 1e-9), None)


def run(kind: str, mode: str, seed: int, out: Path) -> tuple[int | None, float, Path]:
    run_dir = out / f"{kind}_{mode.replace(' ', '_')}_seed{seed}"
    overrides = [MODES[mode], f"seed={seed}", "checkpoint_every=0"]
    start = time.perf_counter()
    if kind == "base":
        result = train_base(
            TrainConfig.load(HERE / "examples" / "configs" / "base.toml", overrides, defaults_for("base")), run_dir, progress=False
        )
    else:
        cfg = TrainConfig.load(
            HERE / "examples" / "configs" / "obstacle.toml", [*overrides, "total_steps=1000000", "min_steps=0"], defaults_for("attribute")
        )
        result = train_attribute(cfg, HERE / "examples" / "modules" / "ball2d_base.safetensors", run_dir, progress=False)
    return first_terminal(result.metrics), time.perf_counter() - start, run_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--kinds", nargs="*", default=["base", "obstacle"])
    parser.add_argument("--out", type=Path, default=Path("runs/overlap"))
    parser.add_argument("--compare", choices=list(COMPARISONS), default="overlap")
    args = parser.parse_args()
    global MODES
    MODES = COMPARISONS[args.compare]
    first, second = MODES
    seed_everything(0, 1)
    torch.set_num_threads(1)
    for kind in args.kinds:
        results: dict[str, list[tuple[int | None, float, Path]]] = {m: [] for m in MODES}
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        for seed in seeds:
            for mode in MODES:  # interleaved: the machine's load falls on both alike
                results[mode].append(run(kind, mode, seed, args.out))
                steps, seconds, _ = results[mode][-1]
                print(f"{kind:8} {mode:12} seed {seed}: terminal level at {steps or 'never':>9} steps, {seconds:6.1f} s", flush=True)
        for mode, rs in results.items():
            reached = [s for s, _, _ in rs if s is not None]
            print(
                f"{kind:8} {mode:12} median steps to the terminal level "
                f"{statistics.median(reached) if reached else 'never'} ({len(reached)}/{len(rs)} seeds), "
                f"median wall clock {statistics.median(t for _, t, _ in rs):.1f} s"
            )
        ratios = [s[1] / o[1] for s, o in zip(results[first], results[second], strict=True)]
        print(
            f"{kind:8} wall clock {first} / {second}: median {statistics.median(ratios):.2f}x "
            f"(per seed {', '.join(f'{r:.2f}' for r in ratios)})"
        )
        dirs = [d for m in MODES for _, _, d in results[m]]
        labels = [f"{m}, seed {k}" for m in MODES for k in seeds]
        plot_runs(dirs, args.out / f"{kind}_{args.compare}.png", labels=labels, x_axis="steps")
        print(f"curves: {args.out / f'{kind}_{args.compare}.png'}")


if __name__ == "__main__":
    main()
