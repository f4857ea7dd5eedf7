"""Print the markdown table of docs/results.md from the eval_*.json files of a results folder."""

import json
import sys
from pathlib import Path

ROWS = [
    ("base", "base (reaching)", "reaching"),
    ("obstacle", "base + obstacle module", "reaching + obstacle"),
    ("obstacle_state_only", "base + obstacle module, state only (no a_{i-1})", "reaching + obstacle"),
    ("base_on_obstacle", "base alone", "reaching + obstacle"),
    ("two_obstacles_obstacle", "base + obstacle module x2 (zero-shot)", "reaching + 2 obstacles"),
    ("two_obstacles_obstacle_state_only", "base + state-only obstacle module x2 (zero-shot)", "reaching + 2 obstacles"),
    ("base_on_two_obstacles", "base alone", "reaching + 2 obstacles"),
    ("door", "base + door module", "reaching + door"),
    ("base_on_door", "base alone", "reaching + door"),
    ("speed_limit", "base + speed-limit module", "reaching + speed limit"),
    ("base_on_speed_limit", "base alone", "reaching + speed limit"),
]


def pct(rate: dict) -> str:
    return f"{rate['rate']:.1%} [{rate['low']:.1%}, {rate['high']:.1%}]"


def main(folder: str) -> None:
    print("| policy | task | episodes | success [95% CI] | violation [95% CI] | return |")
    print("|---|---|---|---|---|---|")
    for key, policy, task in ROWS:
        path = Path(folder) / f"eval_{key}.json"
        if not path.exists():
            continue
        r = json.loads(path.read_text())
        violations = "; ".join(f"{r['labels'][name]} {pct(rate)}" for name, rate in r["violations_by_attribute"].items()) or "-"
        print(f"| {policy} | {task} | {r['episodes']} | {pct(r['success'])} | {violations} | {r['episode_return']['mean']:.2f} |")


if __name__ == "__main__":
    main(sys.argv[1])
