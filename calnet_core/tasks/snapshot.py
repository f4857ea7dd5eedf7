"""Snapshots of an environment's per-episode state, for resumable training.

Robots and attributes keep their per-episode state in numpy arrays whose first axis is the
environment (``self.phase = np.zeros(sim.n)``): those are saved and restored without any code of
theirs; other per-episode state needs ``get_state``/``set_state`` methods of their own returning
and taking a dict of arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calnet_core.util.errors import ModuleFileError, PluginError

Arrays = dict[str, np.ndarray]


def episode_arrays(obj: Any, n: int) -> list[str]:
    """The names of the arrays that hold ``obj``'s episode state: those its class declares
    (``episode_state``), or, undeclared (plugin API 1.0), its writable arrays of first axis ``n``."""
    declared = getattr(type(obj), "episode_state", None)
    if declared is not None:
        return list(declared)
    return [k for k, v in vars(obj).items() if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n and v.flags.writeable]


def check_episode_state(obj: Any, n: int, who: str) -> None:
    """What a class declares in ``episode_state`` is there after ``bind``: writable arrays whose
    first axis is the environment (a PluginError naming ``who`` otherwise)."""
    for name in getattr(type(obj), "episode_state", None) or ():
        value = getattr(obj, name, None)
        if not isinstance(value, np.ndarray) or value.ndim < 1 or value.shape[0] != n or not value.flags.writeable:
            found = f"shape {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
            raise PluginError(
                f"{who}: episode_state names {name!r}, expected a writable numpy array of first axis {n} (the environments) "
                f"after bind, found {found}"
            )


def object_arrays(obj: Any, n: int) -> Arrays:
    """Copies of the arrays that hold ``obj``'s episode state, by name (``get_state()`` where it has one)."""
    if hasattr(obj, "get_state"):
        return {k: np.array(v) for k, v in obj.get_state().items()}
    return {k: getattr(obj, k).copy() for k in episode_arrays(obj, n)}


def set_object_arrays(obj: Any, arrays: Arrays, where: str) -> None:
    """Put saved arrays back in place. An object that declares its ``episode_state`` takes those
    names (a checkpoint written before it declared them has them too, among others it ignores)."""
    if hasattr(obj, "set_state"):
        obj.set_state(arrays)
        return
    declared = getattr(type(obj), "episode_state", None)
    if declared is not None:
        missing = [k for k in declared if k not in arrays]
        if missing:
            raise ModuleFileError(f"{where}: expected the saved arrays {missing} to restore, found only {sorted(arrays)}")
        arrays = {k: arrays[k] for k in declared}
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
