"""``calnet demo``: the whole of CALNet on ball2d in a few minutes.

1. train the base module (reaching) under the curriculum;
2. train an obstacle compensate module on top of it, the base frozen;
3. assemble base + the obstacle module twice for a task with two obstacles, never trained;
4. evaluate all three, plot the training curves, record a video, and write report.md.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from calnet_core.apps.plot import plot_runs
from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import EvalReport, evaluate, record_video
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_attribute, train_base
from calnet_core.policy.module import versions
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.files import atomic_write_text

TWO_OBSTACLES = {
    "robot": "ball2d",
    "control": "position",
    "max_episode_steps": 200,
    "random_level": 1.0,
    "attributes": [
        {"name": "reaching", "params": {"shaping": 2.0}},
        {"name": "obstacle", "params": {"between_range": [0.25, 0.45]}},
        {"name": "obstacle", "params": {"between_range": [0.55, 0.75]}},
    ],
}

ONE_OBSTACLE = {
    "robot": "ball2d",
    "control": "position",
    "max_episode_steps": 200,
    "random_level": 1.0,
    "attributes": [{"name": "reaching", "params": {"shaping": 2.0}}, {"name": "obstacle"}],
}

# Budgets of the default demo and of --quick (a smoke run: it finishes, its numbers mean little).
BUDGETS = {
    "full": {"base": 1_000_000, "obstacle": 1_200_000, "episodes": 200},
    "quick": {"base": 16_384, "obstacle": 16_384, "episodes": 20},
}


@dataclass
class DemoResult:
    out_dir: Path
    reports: dict[str, EvalReport]
    seconds: float
    report_path: Path


def _config(kind: str, budget: int, seed: int, quick: bool) -> TrainConfig:
    overrides = [f"total_steps={budget}", f"seed={seed}"]
    # the full demo trains in two processes (calnet_core.learn.group), one per core of a 2-core
    # machine; the quick one in one (starting a worker costs about 2 s), its physics on 2 threads
    overrides += ["nthread=2"] if quick else ["workers=2"]
    if not quick:  # the same 4,096 steps a rollout over more envs, the env's per-step cost shared by more
        # of them: 128 x 32 for the base, 256 x 16 for the obstacle module, about 1.2x and 1.35x faster
        # than 64 x 64 at the same clean success (docs/results.md, "Time to solve" and "The demo")
        overrides += ["ppo.num_envs=128", "ppo.rollout_steps=32"] if kind == "base" else ["ppo.num_envs=256", "ppo.rollout_steps=16"]
    if kind == "base" and not quick:  # examples/configs/base_fast.toml: the same base, in two thirds of the steps
        overrides += ["curriculum.initial_level=0.3", "curriculum.rate=0.5", "curriculum.hold_iterations=80"]
    if quick:
        overrides += [
            "ppo.num_envs=16",
            "ppo.rollout_steps=64",
            "ppo.minibatch_size=256",
            "curriculum.hold_iterations=0",
            "compensate.weight_ramp_steps=8192",
        ]
    if kind == "attribute":
        # a collision ends a training episode: a sharper signal than its per-step penalty alone;
        # the whole budget is used so that the learning rate anneals; GAE lambda 0.8 learns the
        # obstacle in about half the steps (examples/configs/obstacle_fast.toml, docs/results.md)
        overrides += ['attribute={name="obstacle", params={terminate_on_collision=true}, ranges={}}', f"min_steps={budget}"]
        if not quick:
            overrides += ["ppo.gae_lambda=0.8"]
    return TrainConfig.load(None, overrides, defaults_for(kind))  # type: ignore[arg-type]


def _rate(r: Any) -> str:
    return f"{r.rate:.1%} [{r.low:.1%}, {r.high:.1%}]"


def _row(name: str, r: EvalReport) -> str:
    coll = r.violations_by_attribute.get("obstacle")
    return (
        f"| {name} | {r.episodes} | {_rate(r.clean_success)} | {_rate(r.success)} "
        f"| {_rate(coll) if coll else '-'} | {r.episode_return.mean:.2f} | {r.episode_length.mean:.1f} |"
    )


def run_demo(
    out_dir: str | Path = "calnet-demo", quick: bool = False, seed: int = 0, progress: bool = True, video: bool = True, log: Any = print
) -> DemoResult:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    budget = BUDGETS["quick" if quick else "full"]
    start = time.perf_counter()
    timings: dict[str, float] = {}

    log("1/4 training the base module (reaching) on ball2d")
    t = time.perf_counter()
    base = train_base(_config("base", budget["base"], seed, quick), out / "base", progress=progress)
    timings["train base"] = time.perf_counter() - t

    log("2/4 training the obstacle module on the frozen base")
    t = time.perf_counter()
    obstacle = train_attribute(
        _config("attribute", budget["obstacle"], seed, quick), out / "base" / "module.safetensors", out / "obstacle", progress=progress
    )
    timings["train obstacle"] = time.perf_counter() - t

    log("3/4 assembling base + obstacle + obstacle for two obstacles (zero-shot)")
    two_task = TaskSpec.from_dict(TWO_OBSTACLES, where="demo task")
    two = assemble(base.module, [obstacle.module], two_task)
    two.save(out / "two_obstacles.safetensors")
    two_task.save(out / "two_obstacles.toml")

    log("4/4 evaluating, plotting and recording")
    t = time.perf_counter()
    n = budget["episodes"]
    assert obstacle.cascade is not None
    one_task = TaskSpec.from_dict(ONE_OBSTACLE, where="demo task")
    base_only = Cascade.of_base(base.module)
    on = {"episodes": n, "seed": seed + 1000, "nthread": 2}  # the demo trains on two cores; it evaluates on them
    reports = {
        "base (reaching)": evaluate(base_only, **on),
        "base + obstacle": evaluate(obstacle.cascade, one_task, **on),
        "base alone, one obstacle": evaluate(base_only, one_task, **on),
        "base + obstacle x2, two obstacles (zero-shot)": evaluate(two, **on),
        "base alone, two obstacles": evaluate(base_only, two_task, **on),
    }
    timings["evaluate"] = time.perf_counter() - t
    plot = plot_runs([out / "base", out / "obstacle"], out / "training.png", labels=["base (reaching)", "obstacle module"])
    video_path: Path | None = None
    video_note = ""
    if video:
        try:
            video_path = record_video(two, out / "two_obstacles.mp4", episodes=4, seed=seed)
        except Exception as exc:  # rendering needs an OpenGL backend (MUJOCO_GL=egl); the rest stands
            video_note = f"video skipped: {type(exc).__name__}: {exc}"
            log(video_note)
    seconds = time.perf_counter() - start

    lines = [
        "# calnet demo report",
        "",
        f"ball2d, position control, seed {seed}{' (quick smoke run: tiny budgets)' if quick else ''}. "
        f"Wall clock {seconds:.0f} s ({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}).",
        "",
        f"Versions: {json.dumps(versions())}",
        "",
        "| policy, task | episodes | clean success [95% CI] | success [95% CI] | collision rate [95% CI] | return | length |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [_row(name, r) for name, r in reports.items()]
    lines += [
        "",
        "Evaluated from the whole workspace (random level 1), deterministic actions. Clean success: "
        "the target reached with no collision; success also counts episodes that collided. A collision "
        "is an episode with any step touching an obstacle.",
        "",
        f"- base module: `base/module.safetensors`, {base.module.meta.steps:,} steps, "
        f"random level reached {base.module.meta.random_level:g}",
        f"- obstacle module: `obstacle/module.safetensors`, {obstacle.module.meta.steps:,} steps, "
        f"weight reached {obstacle.module.meta.weight:g}",
        "- zero-shot cascade: `two_obstacles.safetensors` (task `two_obstacles.toml`)",
        "",
        f"![training curves]({plot.name})",
        "",
    ]
    lines.append(f"Video of the zero-shot cascade: [{video_path.name}]({video_path.name})" if video_path else video_note)
    report_path = out / "report.md"
    atomic_write_text(report_path, "\n".join(lines) + "\n")
    atomic_write_text(
        out / "report.json",
        json.dumps(
            {
                "seconds": seconds,
                "timings": timings,
                "quick": quick,
                "seed": seed,
                "reports": {k: v.model_dump() for k, v in reports.items()},
            },
            indent=2,
        ),
    )
    return DemoResult(out, reports, seconds, report_path)
