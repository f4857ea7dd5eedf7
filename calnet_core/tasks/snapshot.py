"""Snapshots of an environment's per-episode state, for resumable training.

Robots and attributes keep their per-episode state in numpy arrays whose first axis is the
environment (``self.phase = np.zeros(sim.n)``): those are saved and restored without any code of
theirs; other per-episode state needs ``get_state``/``set_state`` methods of their own returning
and taking a dict of arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calnet_core.util.errors import ModuleFileError

Arrays = dict[str, np.ndarray]


def object_arrays(obj: Any, n: int) -> Arrays:
    """The per-environment numpy arrays an object holds (first axis ``n``, writable), by name."""
    if hasattr(obj, "get_state"):
        return {k: np.array(v) for k, v in obj.get_state().items()}
    return {
        k: v.copy() for k, v in vars(obj).items() if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n and v.flags.writeable
    }


def set_object_arrays(obj: Any, arrays: Arrays, where: str) -> None:
    if hasattr(obj, "set_state"):
        obj.set_state(arrays)
        return
    for name, value in arrays.items():
        current = getattr(obj, name, None)
        if not isinstance(current, np.ndarray) or current.shape != value.shape:
            raise ModuleFileError(
                f"{where}.{name}: expected an array of shape {value.shape} to restore, "
                f"found {getattr(current, 'shape', type(current).__name__)}; "
                "the run was made by another version of this plugin"
            )
        current[...] = value


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return rng.bit_generator.state


def set_rng_state(rng: np.random.Generator, state: dict[str, Any]) -> None:
    rng.bit_generator.state = state
