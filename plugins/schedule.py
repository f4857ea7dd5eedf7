"""Time schedules shared by the time-variant attributes (door, speed limit, force disturbance)."""

from __future__ import annotations

import numpy as np


def random_phase(rng: np.random.Generator, n: int, randomize: bool, shape: tuple[int, ...] = ()) -> np.ndarray:
    """Phases in [0, 1) of a period, one per environment (zeros unless ``randomize``)."""
    size = (n, *shape)
    return rng.uniform(0.0, 1.0, size=size) if randomize else np.zeros(size)


def cycle_position(time: np.ndarray, period: float, phase: np.ndarray) -> np.ndarray:
    """Where in its period each environment is, in [0, 1)."""
    return np.mod(time / period + phase, 1.0)
