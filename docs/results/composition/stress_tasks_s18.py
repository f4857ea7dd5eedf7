"""Exploratory (2026-12-20): does a single-obstacle stress task, the module alone with no composed
task, track a module's three-obstacle cell? Each obstacle module beside the shipped base: clean
success and success on each stress task (500 episodes, seed 2000, not the matrix's), then each
task's correlation, over the modules given, with the three-obstacle clean success in the module's
matrix JSON (400 episodes, seed 1000).

    python docs/results/composition/stress_tasks_s18.py MODULE=MATRIX_JSON ... [--only default "radius 0.2"]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from calnet_core.apps.composition import ATTRIBUTES, ModuleSet
from calnet_core.cascade.evaluate import evaluate
from calnet_core.policy.module import PolicyModule

MODULES = Path(__file__).parents[3] / "examples" / "modules"
STRESS = {
    "default": {},
    "wide 0.15-0.9": {"between_range": [0.15, 0.9]},
    "radius 0.2": {"radius": 0.2},
    "near target 0.7-0.85": {"between_range": [0.7, 0.85]},
    "near start 0.2-0.35": {"between_range": [0.2, 0.35]},
}


def three_obstacles(matrix_json: str) -> float:
    cells = json.loads(Path(matrix_json).read_text())["cells"]
    return next(c["cascade"]["clean_success"]["rate"] for c in cells if c["names"] == ["obstacle"] * 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pairs", nargs="+", metavar="MODULE=MATRIX_JSON")
    parser.add_argument("--only", nargs="+", choices=list(STRESS), default=list(STRESS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    shipped = ModuleSet.from_pattern("shipped", str(MODULES / "ball2d_{attr}.safetensors"), ATTRIBUTES)
    x3, results = [], []
    for pair in args.pairs:
        path, _, matrix = pair.partition("=")
        module = PolicyModule.load(path)
        out = []
        for name in args.only:
            modules = ModuleSet(path, shipped.base, {**shipped.modules, "obstacle": module}, {"obstacle": STRESS[name]})
            r = evaluate(modules.cascade(("obstacle",), modules.task(("obstacle",))), episodes=500, seed=2000)
            out.append((r.clean_success.rate, r.success.rate))
        x3.append(three_obstacles(matrix))
        results.append(out)
        print(path, f"x3 {x3[-1]:.1%}", " ".join(f"{n}: {c:.1%}/{s:.1%}" for n, (c, s) in zip(args.only, out, strict=True)), flush=True)
    if len(x3) > 2:
        print(f"\ncorrelation with three obstacles' clean success, over {len(x3)} modules")
        for k, name in enumerate(args.only):
            clean = [r[k][0] for r in results]
            success = [r[k][1] for r in results]
            print(f"  {name:22} clean r = {np.corrcoef(clean, x3)[0, 1]:+.2f}   success r = {np.corrcoef(success, x3)[0, 1]:+.2f}")


if __name__ == "__main__":
    main()
