"""Training state: everything a run needs to continue exactly where it stopped.

A checkpoint is two files written at the end of an iteration: ``iter_NNNNN.safetensors``, the
module (networks and normalizers, an ordinary module file), and ``state_NNNNN.safetensors``, the
rest: the optimizer, the curriculum, the step count, every random generator, the environments'
physics state and per-episode facts, and the episodes in progress. Both are safetensors with
JSON metadata; loading them runs no code from the file.

What an environment must provide to be resumable is ``get_state()`` and ``set_state()``
(``BatchEnv`` has them, from ``calnet_core.tasks.snapshot``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from calnet_core.policy.module import read_file, write_file
from calnet_core.tasks.snapshot import Arrays
from calnet_core.util.errors import ModuleFileError
from calnet_core.util.keys import under

STATE_FORMAT = "calnet.train_state"
STATE_VERSION = 1


class TrainState:
    """A flat bag of named arrays and JSON facts, with a file form."""

    def __init__(self, arrays: Arrays | None = None, facts: dict[str, Any] | None = None):
        self.arrays: Arrays = arrays if arrays is not None else {}
        self.facts: dict[str, Any] = facts if facts is not None else {}

    def put(self, scope: str, arrays: Arrays) -> None:
        for k, v in arrays.items():
            self.arrays[f"{scope}{k}"] = np.ascontiguousarray(v)

    def take(self, scope: str) -> Arrays:
        return under(self.arrays, scope)

    def save(self, path: str | Path) -> Path:
        tensors = {k: torch.from_numpy(np.array(v, copy=True)) for k, v in self.arrays.items()}
        meta = {"format": STATE_FORMAT, "format_version": STATE_VERSION, "facts": self.facts}
        return write_file(path, tensors, meta)

    @classmethod
    def load(cls, path: str | Path) -> TrainState:
        tensors, meta = read_file(path)
        if meta.get("format") != STATE_FORMAT or meta.get("format_version") != STATE_VERSION:
            raise ModuleFileError(
                f"{path}: expected a calnet training state (format {STATE_FORMAT!r} version "
                f"{STATE_VERSION}), found {meta.get('format')!r} version {meta.get('format_version')!r}"
            )
        facts = meta.get("facts")
        if not isinstance(facts, dict):
            raise ModuleFileError(f"{path}: expected the training state's facts as a JSON object, found {type(facts).__name__}")
        return cls({k: v.numpy() for k, v in tensors.items()}, facts)


class Optimizer(Protocol):
    """What a checkpoint needs of an optimizer: ``torch.optim.Adam``, or ``calnet_core.learn.lean.FlatAdam``
    (the same layout)."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def optimizer_state(optimizer: Optimizer) -> tuple[Arrays, dict[str, Any]]:
    """Adam's moments and step counts as arrays; its hyperparameters as JSON."""
    sd = optimizer.state_dict()
    arrays: Arrays = {}
    for index, entry in sd["state"].items():
        for name, value in entry.items():
            arrays[f"{index}.{name}"] = value.detach().cpu().numpy().copy() if torch.is_tensor(value) else np.asarray(value)
    return arrays, {"param_groups": sd["param_groups"], "dtypes": {k: str(v.dtype) for k, v in arrays.items()}}


def load_optimizer_state(optimizer: Optimizer, arrays: Arrays, facts: dict[str, Any]) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in arrays.items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = torch.from_numpy(np.array(value))
    optimizer.load_state_dict({"state": state, "param_groups": facts["param_groups"]})


def generator_state(generator: torch.Generator) -> np.ndarray:
    return generator.get_state().numpy().copy()


def set_generator_state(generator: torch.Generator, state: np.ndarray) -> None:
    generator.set_state(torch.from_numpy(np.array(state, dtype=np.uint8)))


def state_path(run_dir: Path, iteration: int) -> Path:
    return run_dir / "checkpoints" / f"state_{iteration:05d}.safetensors"


def module_path(run_dir: Path, iteration: int) -> Path:
    return run_dir / "checkpoints" / f"iter_{iteration:05d}.safetensors"


def latest_checkpoint(run_dir: Path) -> int | None:
    """The last iteration with both a module and a state file (a kill between the two leaves the
    previous checkpoint as the last whole one)."""
    folder = run_dir / "checkpoints"
    if not folder.is_dir():
        return None
    done = []
    for path in folder.glob("state_*.safetensors"):
        try:
            iteration = int(path.stem.split("_")[1])
        except (IndexError, ValueError):
            continue
        if module_path(run_dir, iteration).is_file():
            done.append(iteration)
    return max(done) if done else None
