"""Training curves: reward and random level against iterations (the axes of the paper's Fig. 7)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from calnet_core.util.errors import CalnetError


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    """The per-iteration rows of a run folder (its metrics.jsonl)."""
    path = Path(run_dir)
    path = path / "metrics.jsonl" if path.is_dir() else path
    if not path.is_file():
        raise CalnetError(f"expected a run folder with metrics.jsonl, found no {path}")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise CalnetError(f"{path} line {n} is not JSON ({exc.msg}); the run may have been cut off") from exc
    if not rows:
        raise CalnetError(f"{path} has no iterations yet")
    return rows


def smooth(values: list[float], window: int) -> np.ndarray:
    """Moving average that skips iterations without finished episodes (NaN)."""
    x = np.asarray(values, dtype=float)
    out = np.full_like(x, np.nan)
    for i in range(len(x)):
        seg = x[max(0, i - window + 1) : i + 1]
        seg = seg[~np.isnan(seg)]
        if len(seg):
            out[i] = seg.mean()
    return out


def plot_runs(
    run_dirs: list[str | Path], out: str | Path, labels: list[str] | None = None, window: int = 5, x_axis: str = "iteration"
) -> Path:
    """One figure: episode return, success rate and random level of each run against ``x_axis``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [read_metrics(r) for r in run_dirs]
    labels = labels or [Path(r).name for r in run_dirs]
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for rows, label in zip(runs, labels, strict=True):
        x = [r[x_axis] for r in rows]
        axes[0].plot(x, smooth([r.get("episode_return", np.nan) for r in rows], window), label=label)
        axes[1].plot(x, smooth([r.get("success_rate", np.nan) for r in rows], window), label=label)
        axes[2].plot(x, [r["random_level"] for r in rows], label=label)
    axes[0].set_ylabel("episode return")
    axes[1].set_ylabel("success rate")
    axes[1].set_ylim(-0.02, 1.02)
    axes[2].set_ylabel("random level")
    axes[2].set_ylim(0, 1.05)
    axes[2].set_xlabel("training iteration" if x_axis == "iteration" else "environment steps")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
