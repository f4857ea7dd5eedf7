"""Three obstacles at a collision cost of 30: the zero-shot cascades of the ten penalty-30 obstacle
modules against plain PPO trained on three obstacles with the same reward (one-off plot).

    python docs/results/composition/three_obstacles_penalty30_plot_s19.py docs/images/three_obstacles_penalty30.png

Reads the matrix JSONs (`penalty30_6M_seed_{0..9}_order_auto.json`: 400 episodes, seed 1000) and
the first table of `three_obstacles_penalty30_s19.md` (the same episodes), both beside this file.
"""

import json
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

HERE = Path(__file__).parent
SHIPPED_SEED = 2  # examples/modules/ball2d_obstacle.safetensors is obstacle.toml's seed 2


def module_cells() -> list[tuple[int, float, float, float]]:
    """(seed, collisions %, clean %, alone collisions %) of each penalty-30 module's matrix."""
    out = []
    for seed in range(10):
        cells = json.loads((HERE / f"penalty30_6M_seed_{seed}_order_auto.json").read_text())["cells"]
        by = {tuple(c["names"]): c["cascade"] for c in cells}
        three, alone = by[("obstacle",) * 3], by[("obstacle",)]
        out.append(
            (
                seed,
                100 * three["violations_by_attribute"]["obstacle"]["rate"],
                100 * three["clean_success"]["rate"],
                100 * alone["violations_by_attribute"]["obstacle"]["rate"],
            )
        )
    return out


def reference_rows() -> dict[str, list[tuple[float, float]]]:
    text = (HERE / "three_obstacles_penalty30_s19.md").read_text()
    table = text.split("## The matrix's episodes")[1].split("## Other episodes")[0]
    rows: dict[str, list[tuple[float, float]]] = {}
    pattern = r"^\| (PPO \+ [a-z ()>.0-9]+?) on three obstacles.*?\| ([\d.]+)% \[.*?\| [\d.]+% \| ([\d.]+)% "
    for name, clean, coll in re.findall(pattern, table, re.M):
        rows.setdefault(name, []).append((float(coll), float(clean)))
    return rows


def main() -> None:
    cells = module_cells()
    bar = sum(c[3] for c in cells) / len(cells) + 5
    fig, ax = plt.subplots(figsize=(10.5, 5.5))
    ax.add_patch(
        plt.Rectangle(
            (0, 85),
            bar,
            15,
            color="tab:green",
            alpha=0.12,
            label=f"#7's target (clean >= 85%, collisions <= alone + 5 = {bar:.1f}% on the mean)",
        )
    )
    others = [(c[1], c[2]) for c in cells if c[0] != SHIPPED_SEED]
    ax.scatter(*zip(*others, strict=True), color="tab:blue", zorder=3, label="zero-shot cascade, penalty-30 modules (9 other seeds)")
    shipped = next(c for c in cells if c[0] == SHIPPED_SEED)
    ax.scatter(
        [shipped[1]],
        [shipped[2]],
        marker="*",
        s=220,
        color="tab:red",
        zorder=4,
        label=f"zero-shot cascade, the shipped module (seed {SHIPPED_SEED})",
    )
    style = {
        "PPO + curriculum": ("s", "tab:orange"),
        "PPO + reverse curriculum": ("D", "tab:brown"),
        "PPO + reverse curriculum (success rule)": ("v", "tab:gray"),
    }
    for name, pts in reference_rows().items():
        m, c = style[name]
        ax.scatter(
            *zip(*pts, strict=True), marker=m, color=c, edgecolor="k", zorder=3, label=f"{name}, trained on three obstacles (seeds 0, 1)"
        )
    ax.set_xlim(0, 16)
    ax.set_ylim(0, 100)
    ax.set_xlabel("collisions, any obstacle (% of episodes)")
    ax.set_ylabel("clean success (%)")
    ax.set_title("ball2d, three obstacles, a collision costs 30 in training (400 episodes, seed 1000)")
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(sys.argv[1], dpi=110)
    print(f"{len(cells)} modules, bar {bar:.1f}%, reference rows {[len(v) for v in reference_rows().values()]}")


if __name__ == "__main__":
    main()
