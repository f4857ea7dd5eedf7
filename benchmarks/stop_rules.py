"""Stop rules for the held-out time to solve, judged offline on recorded trainings.

``time_to_solve.py --protocol held-out`` stops the obstacle module's training at the first
evaluation (200 episodes, seed 2000) that reaches 95% clean success and then judges the module on
200 other episodes (seed 1000). A stop on a lucky evaluation fails the judgement. This records, for
each seed, the whole trajectory of one training with the held-out settings (every 131,072 steps:
the stopping evaluation, a checkpoint, and the judgement of that checkpoint on seed 1000), and then
replays stop rules on it: for each rule, where it would stop, the time it would take (the training's
clock at the stop, plus the stopping evaluation and the judgement, each taken as long as a recorded
judgement) and whether the judgement passes.

    python benchmarks/stop_rules.py record --seeds 0 1 2 --out runs/stop_rules
    python benchmarks/stop_rules.py replay --out runs/stop_rules
    python benchmarks/stop_rules.py record --seeds 0 4 --set compensate.action_penalty=0.03 --out runs/other

A training's randomness does not depend on its evaluations, so a recorded trajectory is what a
stopping run with the same seed would have done up to its stop (checked: ``time_to_solve.py``'s
stops for seeds 0-2 at 0.95 fall on the same steps). Recording also saves a checkpoint with each
evaluation, so its clock runs a little slow, and it counts from the first iteration, not from the
start of the command: the times are approximate, a rule's real time comes from running it.
A rule chosen on some seeds should be checked on others, then run for real.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from pathlib import Path

import torch

from calnet_core.apps.composition import composition_task
from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.evaluate import TrainingEval, evaluate
from calnet_core.learn.config import EvalConfig, TrainConfig, defaults_for
from calnet_core.learn.train import TrainingInterrupted, train_attribute
from calnet_core.policy.module import PolicyModule

HERE = Path(__file__).parent.parent
BASE = HERE / "examples" / "modules" / "ball2d_base.safetensors"
CHUNK, EPISODES, STOP_SEED, JUDGE_SEED, TARGET = 131_072, 200, 2000, 1000, 0.95
HELD_OUT = ["ppo.num_envs=256", "ppo.rollout_steps=16", "ppo.gae_lambda=0.8", "workers=2"]


def record(seed: int, out: Path, until: int, sets: list[str]) -> None:
    """Train seed ``seed`` with evaluations and checkpoints every CHUNK steps up to ``until`` steps
    (then stop it as Ctrl-C would), and judge each checkpoint once the training has ended."""
    judged = composition_task(("obstacle",))
    run_dir = out / f"seed{seed}"
    cfg = TrainConfig.load(
        HERE / "examples" / "configs" / "obstacle.toml",
        [
            f"seed={seed}",
            *HELD_OUT,
            f"eval.every={CHUNK}",
            f"eval.episodes={EPISODES}",
            f"eval.seed={STOP_SEED}",
            "eval.metric='clean_success'",
            *sets,
        ],
        defaults_for("attribute"),
    )
    per_iteration = cfg.ppo.num_envs * cfg.ppo.rollout_steps
    if CHUNK % per_iteration or until % CHUNK:
        raise SystemExit(
            f"expected {CHUNK:,} steps between evaluations to be whole iterations of {per_iteration:,} "
            f"and --until a multiple of {CHUNK:,}, found {until:,}"
        )
    cfg = cfg.model_copy(update={"checkpoint_every": CHUNK // per_iteration, "eval": cfg.eval.model_copy(update={"task": judged})})
    stopped = threading.Event()

    def watch() -> None:  # stop the training after the checkpoint at ``until`` (as a SIGTERM would)
        while not stopped.wait(0.5):
            if (run_dir / "checkpoints" / f"iter_{until // per_iteration:05d}.safetensors").exists():
                os.kill(os.getpid(), signal.SIGTERM)
                return

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        train_attribute(cfg, BASE, run_dir, progress=False)
    except TrainingInterrupted:
        pass
    stopped.set()
    watcher.join()
    base = PolicyModule.load(BASE)
    with (run_dir / "judged.jsonl").open("w") as f:
        for path in sorted((run_dir / "checkpoints").glob("iter_*.safetensors")):
            module = PolicyModule.load(path)
            start = time.perf_counter()
            rate = evaluate(assemble(base, [module], judged), judged, episodes=EPISODES, seed=JUDGE_SEED).clean_success.rate
            f.write(json.dumps({"steps": module.meta.steps, "judged": rate, "judge_seconds": round(time.perf_counter() - start, 3)}) + "\n")


def trajectory(run_dir: Path) -> list[dict[str, float]]:
    """One row per evaluation: steps, the training's clock, the stopping evaluation, the judgement."""
    judged = {r["steps"]: r for r in map(json.loads, (run_dir / "judged.jsonl").read_text().splitlines())}
    rows = []
    for row in map(json.loads, (run_dir / "metrics.jsonl").read_text().splitlines()):
        if "eval_clean_success" not in row or row["steps"] not in judged:
            continue
        j = judged[row["steps"]]
        rows.append(
            {
                "steps": row["steps"],
                "time": row["time"],
                "stop_eval": row["eval_clean_success"],
                "judged": j["judged"],
                "judge_seconds": j["judge_seconds"],
            }
        )
    return rows


RULES = {
    "first >= 0.95": (0.95, 1),
    "first >= 0.96": (0.96, 1),
    "first >= 0.97": (0.97, 1),
    "two in a row >= 0.95": (0.95, 2),
    "two in a row >= 0.96": (0.96, 2),
}


def first_stop(rows: list[dict[str, float]], at: float, times: int) -> dict[str, float] | None:
    """The row where training's own stop (``TrainingEval``, ``eval.stop_at`` and
    ``eval.stop_after``) would end the run on these evaluations, or None."""
    evaluator = TrainingEval(EvalConfig(every=CHUNK, stop_at=at, stop_after=times), play=lambda: {})
    for r in rows:
        evaluator.play = lambda r=r: {"clean_success": r["stop_eval"]}
        evaluator(int(r["steps"]))
        if evaluator.passed:
            return r
    return None


def replay(out: Path) -> None:
    runs = {p.name: trajectory(p) for p in sorted(out.glob("seed*")) if (p / "judged.jsonl").exists()}
    for name, rows in runs.items():
        print(f"{name}: " + ", ".join(f"{r['steps'] // 1000}k {r['stop_eval']:.3f}/{r['judged']:.3f}" for r in rows))
    for rule, (at, times) in RULES.items():
        cells = []
        for name, rows in runs.items():
            stop = first_stop(rows, at, times)
            if stop is None:
                cells.append(f"{name}: no stop by {rows[-1]['steps']:,}")
            else:
                ok = "passes" if stop["judged"] >= TARGET else "FAILS"
                cells.append(
                    f"{name}: {stop['steps']:,} steps, {stop['time'] + 2 * stop['judge_seconds']:.0f} s, judged {stop['judged']:.1%} {ok}"
                )
        print(f"{rule:22} " + "; ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["record", "replay"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=Path("runs/stop_rules"))
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a change to the held-out config (repeatable), e.g. compensate.action_penalty=0.03",
    )
    parser.add_argument("--until", type=int, default=1_703_936, help="record up to this many steps (13 evaluations)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.what == "record":
        for seed in args.seeds:
            record(seed, args.out, args.until, args.sets)
    else:
        replay(args.out)


if __name__ == "__main__":
    main()
