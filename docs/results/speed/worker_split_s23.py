"""Two workers split by data against split by networks (``worker_split``), in alternating order.

    python docs/results/speed/worker_split_s23.py [ROUNDS] [--task base|obstacle]

Each round trains once with each split (``calnet train ... --workers 2 --steps 262144``; the
order alternates round by round) and reads the run's metrics: the median rollout and update
time of an iteration, and the wall clock per iteration from the fifth iteration on. ``base``:
ball2d reaching at the defaults (64 envs x 64 steps), no curriculum. ``obstacle``: the obstacle
module on the shipped base with ``examples/configs/obstacle_fast.toml`` (256 envs x 16 steps)
without its evaluations and stop. Prints each run and the per-round ratio data / networks of the
wall clock per iteration.
"""

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def command(task: str, split: str, out: Path, config: Path) -> list[str]:
    common = ["--steps", "262144", "--set", f"worker_split={split}", "--workers", "2", "-q", "-o", str(out), "--force"]
    if task == "base":
        return ["calnet", "train", "base", "--set", "curriculum.enabled=false", *common]
    return [
        "calnet",
        "train",
        "attribute",
        "obstacle",
        "--on",
        str(ROOT / "examples/modules/ball2d_base.safetensors"),
        "--config",
        str(config),
        "--set",
        "min_steps=0",
        *common,
    ]


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 4
    task = sys.argv[sys.argv.index("--task") + 1] if "--task" in sys.argv else "base"
    walls: dict[str, list[float]] = {"data": [], "networks": []}
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "obstacle_no_stop.toml"  # obstacle_fast.toml without [eval]: no evaluations, no stop
        text = (ROOT / "examples/configs/obstacle_fast.toml").read_text()
        config.write_text(text[: text.index("[eval]")] + text[text.index("[compensate]") :])
        for r in range(rounds):
            for split in ("data", "networks") if r % 2 == 0 else ("networks", "data"):
                out = Path(tmp) / split
                subprocess.run(command(task, split, out, config), check=True, capture_output=True)
                rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()][4:]
                rollout = statistics.median(x["rollout_seconds"] for x in rows) * 1e3
                update = statistics.median(x["update_seconds"] for x in rows) * 1e3
                wall = (rows[-1]["time"] - rows[0]["time"]) / (len(rows) - 1) * 1e3
                walls[split].append(wall)
                print(f"{split:9s} rollout {rollout:6.1f} ms  update {update:6.1f} ms  wall per iteration {wall:6.1f} ms", flush=True)
    ratios = [d / n for d, n in zip(walls["data"], walls["networks"], strict=True)]
    print(
        f"{task}: data / networks, wall per iteration, per round: {', '.join(f'{x:.2f}' for x in ratios)}; "
        f"median {statistics.median(ratios):.2f}x [{min(ratios):.2f}, {max(ratios):.2f}]"
    )


if __name__ == "__main__":
    main()
