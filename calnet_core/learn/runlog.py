"""What a training run shows and keeps: metrics.jsonl and metrics.csv, and a rich progress bar."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from calnet_core.util.files import atomic_write_text


def finite_or_null(row: dict[str, Any]) -> dict[str, Any]:
    """NaN and infinities become null: metrics files are valid JSON (``json.dumps`` writes bare NaN)."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


class RunLog:
    """metrics.jsonl as the run goes (so a crash keeps what was done), metrics.csv at the end,
    and with ``tensorboard`` a TensorBoard event file beside them."""

    def __init__(self, run_dir: Path | None, resume_after: int | None = None, tensorboard: bool = False):
        """``resume_after``: keep the rows of the iterations up to this one (a resumed run)."""
        self.run_dir = run_dir
        self.rows: list[dict[str, Any]] = []
        self._file = None
        self._events = None
        if run_dir is not None and tensorboard:
            from calnet_core.learn.tensorboard import EventWriter

            self._events = EventWriter(run_dir)
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            path = run_dir / "metrics.jsonl"
            if resume_after is not None and path.is_file():
                for line in path.read_text().splitlines():
                    try:
                        row = json.loads(line)
                    except json.JSONDecodeError:
                        break  # a line cut by a kill: the rows before it are whole
                    if isinstance(row, dict) and row.get("iteration", 0) <= resume_after:
                        self.rows.append(row)
            self._file = path.open("w")
            for row in self.rows:
                self._file.write(json.dumps(row, allow_nan=False) + "\n")
            self._file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if self._file is not None:
            self._file.write(json.dumps(finite_or_null(row), allow_nan=False) + "\n")
            self._file.flush()
        if self._events is not None:
            self._events.add_scalars(int(row.get("steps", len(self.rows))), row)

    def close(self) -> None:
        if self._events is not None:
            self._events.close()
        if self._file is None or self.run_dir is None:
            return
        self._file.close()
        keys: list[str] = []
        for row in self.rows:
            keys += [k for k in row if k not in keys]
        buffer = io.StringIO(newline="")
        writer = csv.DictWriter(buffer, fieldnames=keys)
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.run_dir / "metrics.csv", buffer.getvalue())


ProgressHook = Callable[[dict[str, Any]], None]


@contextmanager
def rich_progress(total: int, description: str, enabled: bool = True) -> Iterator[ProgressHook]:
    """A rich progress bar over environment steps, showing the level and the success rate."""
    if not enabled:
        yield lambda row: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        transient=False,
    ) as bar:
        task = bar.add_task(description, total=total, status="")
        evaluated = ""  # the last evaluation during training (eval.every), kept on the bar

        def hook(row: dict[str, Any]) -> None:
            nonlocal evaluated
            status = f"level {row['random_level']:.2f}"
            if "success_rate" in row:
                status += f"  success {row['success_rate']:.0%}"
            if "episode_return" in row:
                status += f"  return {row['episode_return']:.2f}"
            if row.get("weight", 1.0) < 1.0:
                status += f"  w {row['weight']:.2f}"
            if "eval_clean_success" in row:
                evaluated = f"  eval: clean {row['eval_clean_success']:.0%}"
            elif "eval_return" in row:
                evaluated = f"  eval: return {row['eval_return']:.2f}"
            bar.update(task, completed=min(row["steps"], total), status=status + evaluated)

        yield hook
