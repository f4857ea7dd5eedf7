"""Draws docs/images/cpu_work_64.png from cpu_work_s26.txt (session 26): each
setting's wall clock and busy CPU an iteration at 64 envs against what 0.8 of the raw physics allows.

    python docs/results/speed/plot_cpu_work_s26.py
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

HERE = Path(__file__).resolve().parent
OUT = HERE.parents[1] / "images" / "cpu_work_64.png"
SETTINGS = ("2 workers by networks", "2 workers by data", "one process")


def runs() -> list[dict[str, tuple[float, float] | float]]:
    """Each run of cpu_work_s26.py: its raw physics (ms an iteration) and each setting's (wall, CPU)."""
    out: list[dict[str, tuple[float, float] | float]] = []
    for line in (HERE / "cpu_work_s26.txt").read_text().splitlines():
        if line.startswith("raw physics"):
            out.append({"raw": float(re.search(r": ([\d.]+) ms", line).group(1))})
        for name in SETTINGS:
            if line.startswith(name + " "):
                wall, cpu = re.search(r"wall\s+([\d.]+) ms, CPU\s+([\d.]+) core-ms", line).groups()
                out[-1][name] = (float(wall), float(cpu))
    return out


def main() -> None:
    data = runs()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=False)
    width = 0.8 / len(data)
    for k, run in enumerate(data):
        raw = run["raw"]
        assert isinstance(raw, float)
        for ax, column, budget in ((axes[0], 0, raw / 0.8), (axes[1], 1, 2 * raw / 0.8)):
            values = [run[name][column] for name in SETTINGS]  # type: ignore[index]
            xs = [i + (k - (len(data) - 1) / 2) * width for i in range(len(SETTINGS))]
            ax.bar(xs, values, width, color=f"C{k}", label=f"run {k + 1} (raw physics {raw:.1f} ms)")
            ax.axhline(budget, color=f"C{k}", linestyle="--", linewidth=1)
    axes[0].set_title("wall clock an iteration (dashed: 0.8 of the raw physics)")
    axes[0].set_ylabel("ms an iteration of 4,096 steps")
    axes[1].set_title("busy CPU an iteration (dashed: both cores, all of it)")
    axes[1].set_ylabel("core-ms an iteration")
    for ax in axes:
        ax.set_xticks(range(len(SETTINGS)), SETTINGS, fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("ball2d base, 64 envs x 64 steps, minibatch 1024, 10 epochs (cpu_work_s26.py)", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
