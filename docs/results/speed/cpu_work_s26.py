"""One-off (session 26): the CPU work of a training iteration against the budget that 0.8 of the raw
physics allows on two cores, at train_speed.py's 64-env settings (the base on ball2d reaching, 64
envs x 64 steps = 4,096 steps an iteration, minibatch 1024, 10 epochs, no curriculum, one torch
thread).

Each setting trains twice in a subprocess (phases_s25.py), for a short and a long run; the
differences of the two runs' wall clock and busy CPU time (every core's, from /proc/stat) over
the difference of their iterations are the steady state's, start-up and imports cancelled. The raw
physics (mujoco.batch alone, one thread) is timed in this process between the runs.

    python docs/results/speed/cpu_work_s26.py [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "benchmarks"))
from train_speed import raw_rate  # the benchmark's own raw-physics timing

STEPS = 4096  # an iteration's steps
SETTINGS = {"2 workers by networks": ["workers=2", "worker_split=networks"], "2 workers by data": ["workers=2"], "one process": []}
SHORT, LONG = 65536, 327680
PHASES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "phases_s25.py")


def busy_cpu() -> float:
    """The machine's busy CPU seconds so far, every core's (/proc/stat: user, nice, system, irq and
    softirq). A training's worker is the child of a forkserver, not of this process, so the
    children's rusage would miss it; nothing else runs on the machine meanwhile."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:8]]
    user, nice, system, _idle, _iowait, irq, softirq = fields
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def run(overrides: list[str], steps: int) -> tuple[float, float]:
    """Wall clock and CPU seconds of one training of ``steps`` steps, start-up included."""
    cpu, start = busy_cpu(), time.perf_counter()
    subprocess.run([sys.executable, PHASES, *overrides, f"total_steps={steps}"], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start, busy_cpu() - cpu


def raw_ms() -> float:
    """Milliseconds of the raw physics (one thread) for an iteration's 4,096 steps at 64 envs."""
    return STEPS / raw_rate(131072, 64) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    iterations = (LONG - SHORT) // STEPS
    results: dict[str, list[tuple[float, float]]] = {name: [] for name in SETTINGS}
    raws = []
    for _ in range(args.rounds):
        raws.append(raw_ms())
        for name, overrides in SETTINGS.items():
            (w0, c0), (w1, c1) = run(overrides, SHORT), run(overrides, LONG)
            results[name].append(((w1 - w0) / iterations * 1e3, (c1 - c0) / iterations * 1e3))
        raws.append(raw_ms())
    raw = statistics.median(raws)
    budget = raw / 0.8
    print(
        f"raw physics, one thread, 64 envs: {raw:.1f} ms an iteration ({STEPS / raw * 1e3:,.0f} steps/s; "
        f"rounds {', '.join(f'{r:.1f}' for r in raws)})"
    )
    print(f"0.8 of it: {budget:.1f} ms an iteration, so at most {2 * budget:.0f} core-ms on two cores")
    for name, rows in results.items():
        wall, cpu = statistics.median(r[0] for r in rows), statistics.median(r[1] for r in rows)
        print(
            f"{name:22} wall {wall:6.1f} ms, CPU {cpu:6.1f} core-ms ({cpu / wall:.2f} cores busy), "
            f"{raw / wall:.2f} of the raw physics; rounds: " + "; ".join(f"{w:.1f} ms / {c:.1f} core-ms" for w, c in rows)
        )


if __name__ == "__main__":
    main()
