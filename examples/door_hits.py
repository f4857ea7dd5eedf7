"""Where a cascade hits the door: for the first hit of each episode (one episode in each of 400
environments, seed 1000), whether the end effector was inside the door's box (else a link
touched it) and whether the door had been open the step before (it closed onto the robot).

    python examples/door_hits.py CASCADE.safetensors [more cascades ...]

The cascade's own task is used, with the door at its plugin defaults but for `sees_nearest`
(training aids such as the hit penalty and the margin do not change what counts as a hit).
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from calnet_core import BatchEnv
from calnet_core.cascade.chain import load_cascade
from calnet_core.tasks.task import TaskSpec


def door_hits(path: str, n: int = 400, seed: int = 1000) -> str:
    cascade = load_cascade(path)
    data = cascade.task.to_dict()
    for a in data["attributes"]:
        if a["name"] == "door":
            a["params"] = {k: v for k, v in a.get("params", {}).items() if k == "sees_nearest"}
    task = TaskSpec.from_dict(data, where=path)
    env = BatchEnv(task, n, seed=seed)
    obs, _ = env.reset(seed=seed)
    door = next(a for a in env.attributes if a.name == "door")
    done, hit_before = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    counts = {"end effector in the box": 0, "a link (end effector outside)": 0, "closed onto the robot": 0}
    open_before = np.ones(n, dtype=bool)
    for _ in range(task.max_episode_steps):
        open_now = door.is_open(env.sim).copy()  # the door during this step
        obs, _, terminated, truncated, info = env.step(cascade(obs, present=env.presence()).astype(np.float64))
        first = info["violation"][door.instance] & ~done & ~hit_before
        inside = np.abs(env.robot.ee_in_plane - door.home[:, : env.robot.dim]).max(axis=1) < door.params.half_size + env.robot.ee_radius
        counts["end effector in the box"] += int((first & inside).sum())
        counts["a link (end effector outside)"] += int((first & ~inside).sum())
        counts["closed onto the robot"] += int((first & open_before).sum())
        hit_before |= first
        open_before = open_now
        done |= terminated | truncated
    return f"{path}: {hit_before.sum()} of {n} episodes hit the door; first hits: {counts}"


if __name__ == "__main__":
    torch.set_num_threads(1)
    for p in sys.argv[1:]:
        print(door_hits(p), flush=True)
