"""Two flaws of the composition matrix's evaluation before this release, and what their fixes change
(one episode in each of 400 environments, seed 1000, the shipped modules or MODULE_PATTERN):

1. the door closed on a ball that starts in its doorway: a hit at the first step that no policy
   avoids (now the door's ``clear_start``: such an episode starts with the door just opened);
2. an obstacle that finds no place in the episode is put aside, 10 m above its target, but a module
   of a planar robot sees only the plane: it saw an obstacle on the target (now a cascade skips the
   module of an instance that is not in the episode, ``Attribute.present``).

    python examples/evaluation_flaws.py [MODULE_PATTERN]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from calnet_core import BatchEnv
from calnet_core.apps.composition import ModuleSet
from calnet_core.tasks.task import TaskSpec

PATTERN = str(Path(__file__).parent / "modules" / "ball2d_{attr}.safetensors")
N, SEED = 400, 1000


def run(modules: ModuleSet, names: tuple[str, ...], clear_start: bool, skip: bool) -> dict[str, np.ndarray]:
    """One episode per environment; per episode: clean, each violation, a hit at the first step,
    whether the ball started in the doorway and whether an obstacle was put aside."""
    data = modules.task(names).to_dict()
    for a in data["attributes"]:
        if a["name"] == "door":
            a["params"] = {**a.get("params", {}), "clear_start": clear_start}
    task = TaskSpec.from_dict(data, where="task")
    cascade = modules.cascade(names, task, order="auto")
    env = BatchEnv(task, N, seed=SEED)
    obs, _ = env.reset(seed=SEED)
    door = next((a for a in env.attributes if a.name == "door"), None)
    out = {
        "doorway": door.in_doorway(np.arange(N)) if door else np.zeros(N, bool),
        "aside": ~np.stack(list(env.presence().values()) or [np.ones(N, bool)]).all(0),
    }
    done, success, bad, first = (np.zeros(N, bool) for _ in range(4))
    hits: dict[str, np.ndarray] = {}
    step = 0
    while not done.all():
        action = cascade(obs, present=env.presence() if skip else None)  # frozen modules: no autograd
        obs, _, terminated, truncated, info = env.step(action)
        live, step = ~done, step + 1
        for name, v in info["violation"].items():
            hits[name] = hits.get(name, np.zeros(N, bool)) | (live & v)
            bad |= live & v
            if step == 1:
                first |= v
        success |= live & info["success"]
        done |= terminated | truncated
    return {**out, "clean": success & ~bad, "first": first, **hits}


def rates(r: dict[str, np.ndarray], rows: np.ndarray) -> str:
    parts = [f"{k} {r[k][rows].mean():.1%}" for k in r if k not in ("doorway", "aside", "clean", "first")]
    return f"clean {r['clean'][rows].mean():.1%} ({', '.join(parts)})"


def main() -> None:
    torch.set_num_threads(1)
    modules = ModuleSet.from_pattern(
        "set", sys.argv[1] if len(sys.argv) > 1 else PATTERN, ("obstacle", "door", "speed_limit", "force_disturbance")
    )
    print("1. the door closed on a ball starting in its doorway")
    for clear in (False, True):
        r = run(modules, ("door",), clear, skip=True)
        print(
            f"   door alone, clear_start = {clear}: {rates(r, np.ones(N, bool))}; {r['doorway'].mean():.1%} of "
            f"the episodes start in the doorway, {r['first'].mean():.1%} hit the door at the first step"
        )
    print("2. an obstacle put aside, seen on the target")
    for names in [("obstacle",), ("obstacle", "door"), ("door", "obstacle"), ("obstacle",) * 3]:
        for skip in (False, True):
            r = run(modules, names, clear_start=True, skip=skip)
            a = r["aside"]
            print(
                f"   {' > '.join(names)}, {'skipped' if skip else 'acting'} where aside: {rates(r, np.ones(N, bool))}; "
                f"{a.mean():.1%} with an obstacle aside: {rates(r, a)}; the others: {rates(r, ~a)}",
                flush=True,
            )


if __name__ == "__main__":
    main()
