"""The conventions every consumer of a task's environments shares: one flat observation of
several instances' states, and actions in [-1, 1] mapped onto a Box's bounds."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def flat_obs(obs: Mapping[str, np.ndarray], ids: Sequence[str]) -> np.ndarray:
    """The instances' states side by side, in the order of ``ids``: (N, sum of their sizes)."""
    return np.concatenate([obs[i] for i in ids], axis=1)


def from_unit(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """An action in [-1, 1] as the point of the box [low, high] at the same fraction."""
    return low + (action + 1.0) * 0.5 * (high - low)
