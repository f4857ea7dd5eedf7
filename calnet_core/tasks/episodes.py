"""Episode bookkeeping over N environments: running sums, and the records of finished episodes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episodes:
    """Per-environment running sums, and the episodes that finished this iteration."""

    num_envs: int
    returns: np.ndarray = field(init=False)
    lengths: np.ndarray = field(init=False)
    success: np.ndarray = field(init=False)
    diverged: np.ndarray = field(init=False)
    violated: dict[str, np.ndarray] = field(init=False)
    done: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.returns = np.zeros(self.num_envs)
        self.lengths = np.zeros(self.num_envs, dtype=np.int64)
        self.success = np.zeros(self.num_envs, dtype=bool)
        self.diverged = np.zeros(self.num_envs, dtype=bool)
        self.violated = {}

    def add(self, reward: np.ndarray, ended: np.ndarray, info: dict[str, Any]) -> None:
        self.returns += reward
        self.lengths += 1
        if "success" in info:
            self.success |= info["success"]
        if "diverged" in info:
            self.diverged |= info["diverged"]
        for inst, flag in info.get("violation", {}).items():
            self.violated.setdefault(inst, np.zeros(self.num_envs, dtype=bool))
            self.violated[inst] |= flag
        for i in np.flatnonzero(ended):
            success = bool(self.success[i] and not self.diverged[i])
            violation = {k: bool(v[i]) for k, v in self.violated.items()}
            self.done.append(
                {
                    "return": float(self.returns[i]),
                    "length": int(self.lengths[i]),
                    "success": success,
                    "clean": success and not any(violation.values()),
                    "diverged": bool(self.diverged[i]),
                    "violation": violation,
                }
            )
        self.returns[ended] = 0.0
        self.lengths[ended] = 0
        self.success[ended] = False
        self.diverged[ended] = False
        for v in self.violated.values():
            v[ended] = False

    def take(self) -> list[dict[str, Any]]:
        out, self.done = self.done, []
        return out


def summarize(episodes: list[dict[str, Any]]) -> dict[str, float]:
    if not episodes:
        return {"episodes": 0}
    out: dict[str, float] = {
        "episodes": len(episodes),
        "episode_return": float(np.mean([e["return"] for e in episodes])),
        "episode_length": float(np.mean([e["length"] for e in episodes])),
        "success_rate": float(np.mean([e["success"] for e in episodes])),
    }
    if any(e.get("diverged") for e in episodes):
        out["diverged_rate"] = float(np.mean([e.get("diverged", False) for e in episodes]))
    for inst in episodes[0]["violation"]:
        out[f"violation_rate/{inst}"] = float(np.mean([e["violation"].get(inst, False) for e in episodes]))
    return out
