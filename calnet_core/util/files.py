"""Writing files so that nothing is lost: atomic replacement, no silent overwrite, clean run folders."""

from __future__ import annotations

import fnmatch
import os
import shutil
from pathlib import Path
from typing import Any

import tomli_w

from calnet_core.util.errors import CalnetError

# What calnet writes into a run folder (train) or a demo folder; --force removes exactly these.
RUN_ENTRIES = frozenset(
    {
        "checkpoints",
        "metrics.jsonl",
        "metrics.csv",
        "module.safetensors",
        "cascade.safetensors",
        "config.toml",
        "run.json",
        "state.safetensors",
        "result.json",
        "best.safetensors",
        "best_cascade.safetensors",  # eval.every: the best evaluated module (and its cascade)
        "events.out.tfevents.*.calnet",
    }
)  # TensorBoard's event files (calnet_core.learn.tensorboard)
DEMO_ENTRIES = frozenset(
    {
        "base",
        "obstacle",
        "two_obstacles.safetensors",
        "two_obstacles.toml",
        "training.png",
        "two_obstacles.mp4",
        "two_obstacles.gif",
        "report.md",
        "report.json",
    }
)


def toml_text(data: dict[str, Any]) -> str:
    """``data`` as TOML. TOML has no null: a key whose value is None is left out (it reads back
    as the field's default, None), at any depth, also inside free-form plugin params."""

    def drop(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: drop(v) for k, v in value.items() if v is not None}
        if isinstance(value, list):
            return [drop(v) for v in value]
        return value

    return tomli_w.dumps(drop(data))


class OutputExistsError(CalnetError):
    """An output path that exists, written to without --force (or that cannot be replaced)."""


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename: a reader sees the old
    file or the new one, never half of one; a failed write leaves no temporary file behind."""
    path = Path(path)
    if path.is_dir():
        raise OutputExistsError(f"{path} is a directory; expected a file path")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def refuse_existing(path: str | Path, force: bool, what: str = "file") -> None:
    """An OutputExistsError if ``path`` exists and ``force`` is not set; a directory is never a file."""
    path = Path(path)
    if path.is_dir():
        raise OutputExistsError(f"{path} is a directory; expected a {what} path")
    if path.exists() and not force:
        raise OutputExistsError(f"{path} exists; expected a new {what} (pass --force to overwrite)")


def prepare_folder(path: str | Path, force: bool, entries: frozenset[str] = RUN_ENTRIES, what: str = "run folder") -> Path:
    """A folder to write a run into: new or empty, or, with ``force``, emptied of what calnet
    wrote there before. A folder holding anything else is refused, so --force never deletes a
    user's files."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{path} is a file; expected a {what}")
    present = sorted(p.name for p in path.iterdir()) if path.is_dir() else []
    if present and not force:
        raise OutputExistsError(
            f"{path} exists and is not empty; expected a new {what} (pass --force to start it again, or --resume to continue a run)"
        )
    foreign = [name for name in present if not any(fnmatch.fnmatchcase(name, entry) for entry in entries)]
    if foreign:
        raise OutputExistsError(
            f"{path} holds files calnet did not write ({', '.join(foreign[:5])}); expected a {what}: choose another folder or remove them"
        )
    for name in present:
        target = path / name
        shutil.rmtree(target) if target.is_dir() and not target.is_symlink() else target.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path
