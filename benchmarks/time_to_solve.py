"""Time to solve: wall clock from the start of training to a module that passes its evaluation.

- base: ball2d reaching from the whole workspace, >= 95% success;
- obstacle: reaching + obstacle, >= 95% clean success (reached, no collision).

The evaluation: 200 deterministic episodes at random level 1, seed 1000. Both learners follow the
same protocol, one of two (``--protocol``):

- ``first-pass`` (the default): the policy is evaluated every ``--chunk`` steps, and training stops
  at the first evaluation that passes (calnet: ``eval.every`` / ``eval.stop_at`` in its config;
  SB3: ``learn`` in chunks, as with its EvalCallback); the time is training plus those
  evaluations. Choosing the first pass favours a lucky evaluation, so the module it stopped with
  is also checked on 400 fresh episodes (seed 3000), printed beside it and not counted in the time;
- ``held-out``: the evaluations that decide the stop use ``--stop-episodes`` episodes of seed
  2000, and the module it stopped with is then judged on the evaluation above; only that
  judgement counts, and the time includes it.

``--no-stop`` trains calnet for its whole budget instead and judges the end. calnet trains with
its defaults (the base: examples/configs/base.toml, or ``--base-config``; the obstacle module on
the shipped base: examples/configs/obstacle.toml, or ``--obstacle-config`` such as obstacle_fast.toml,
``--obstacle-steps`` its budget). SB3 PPO (its
defaults but 64 envs of calnet's batched env, the strongest fair setup) learns from scratch on the
same training reward (for the obstacle: shaped reaching, a collision ends the episode), up to
``--sb3-cap`` steps. Median over the seeds.

    pip install ".[bench]"; python benchmarks/time_to_solve.py [--seeds 3] [--obstacle-steps 3000000]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from calnet_core.apps.composition import composition_task
from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.train import train_attribute, train_base
from calnet_core.tasks.task import TaskSpec

HERE = Path(__file__).parent.parent
EPISODES, EVAL_SEED, STOP_SEED, FRESH_SEED, FRESH_EPISODES, TARGET = 200, 1000, 2000, 3000, 400, 0.95
Run = tuple[float, float, int, float | None]  # seconds, the evaluation's rate, steps, the fresh check


def stop_rule(chunk: int, episodes: int, seed: int, metric: str, stop_at: float | None = None) -> list[str]:
    """calnet's config for the protocol's stop: evaluate every ``chunk`` steps, stop at the
    config's own ``eval.stop_at`` if it has one at or above the target, else at the target."""
    stop_at = stop_at if stop_at is not None and stop_at >= TARGET else TARGET
    return [f"eval.every={chunk}", f"eval.episodes={episodes}", f"eval.seed={seed}", f"eval.metric='{metric}'", f"eval.stop_at={stop_at}"]


def stop_of(first_pass: bool, stop_episodes: int) -> tuple[int, int]:
    """The episodes and seed of the evaluations that decide the stop."""
    return (EPISODES, EVAL_SEED) if first_pass else (stop_episodes, STOP_SEED)


def finish(start: float, steps: int, first_pass: bool, stopped_at: float | None, judge) -> Run:  # type: ignore[no-untyped-def]
    """The run's time and result: first pass, the stopping evaluation (or, not stopped, the
    evaluation of the end) and a fresh check outside the time; held out, the judgement."""
    if first_pass:
        rate = stopped_at if stopped_at is not None and stopped_at >= TARGET else judge(EPISODES, EVAL_SEED)
        seconds = time.perf_counter() - start
        return seconds, rate, steps, judge(FRESH_EPISODES, FRESH_SEED)
    rate = judge(EPISODES, EVAL_SEED)
    return time.perf_counter() - start, rate, steps, None


def calnet_base(
    seed: int,
    config: str = "base.toml",
    workers: int = 1,
    sets: list[str] | None = None,
    chunk: int = 0,
    stop_episodes: int = EPISODES,
    first_pass: bool = True,
) -> Run:
    start = time.perf_counter()
    episodes, stop_seed = stop_of(first_pass, stop_episodes)
    cfg = TrainConfig.load(
        HERE / "examples" / "configs" / config,
        [
            f"seed={seed}",
            "checkpoint_every=0",
            f"workers={workers}",
            *(stop_rule(chunk, episodes, stop_seed, "success") if chunk else []),
            *(sets or []),
        ],
        defaults_for("base"),
    )
    result = train_base(cfg, progress=False)
    found = result.module.meta.evaluation
    return finish(
        start,
        result.module.meta.steps,
        first_pass,
        found["success"] if found else None,
        lambda n, s: evaluate(Cascade.of_base(result.module), episodes=n, seed=s).success.rate,
    )


def calnet_obstacle(
    seed: int,
    steps: int,
    workers: int = 1,
    sets: list[str] | None = None,
    chunk: int = 0,
    stop_episodes: int = EPISODES,
    first_pass: bool = True,
    config: str = "obstacle.toml",
) -> Run:
    start = time.perf_counter()
    judged = composition_task(("obstacle",))  # the evaluation's task: a collision does not end the episode
    episodes, stop_seed = stop_of(first_pass, stop_episodes)
    path = HERE / "examples" / "configs" / config
    own_stop = TrainConfig.load(path, [], defaults_for("attribute")).eval.stop_at
    cfg = TrainConfig.load(
        path,
        [
            f"seed={seed}",
            "checkpoint_every=0",
            f"total_steps={steps}",
            f"min_steps={steps}",
            f"workers={workers}",
            *(stop_rule(chunk, episodes, stop_seed, "clean_success", own_stop) if chunk else []),
            *(sets or []),
        ],
        defaults_for("attribute"),
    )
    if chunk:
        cfg = cfg.model_copy(update={"eval": cfg.eval.model_copy(update={"task": judged})})
    result = train_attribute(cfg, HERE / "examples" / "modules" / "ball2d_base.safetensors", progress=False)
    cascade = result.cascade
    assert cascade is not None
    found = result.module.meta.evaluation
    return finish(
        start,
        result.module.meta.steps,
        first_pass,
        found["clean_success"] if found else None,
        lambda n, s: evaluate(cascade, judged, episodes=n, seed=s).clean_success.rate,
    )


def sb3_rate_of(model, task, clean: bool, episodes: int, seed: int) -> float:
    from calnet_core.adapters.sb3 import CalnetVecEnv

    venv = CalnetVecEnv(task, num_envs=50, seed=seed)
    obs = venv.reset()
    outcomes: list[bool] = []
    counted = np.zeros(50, dtype=int)
    quota = episodes // 50
    while (counted < quota).any():
        action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = venv.step(action)
        for i in np.flatnonzero(dones):
            if counted[i] < quota:
                outcomes.append(infos[i]["is_success"] and not (clean and infos[i]["violated"]))
            counted[i] += 1
    return float(np.mean(outcomes))


def sb3(train_task, eval_task, seed: int, cap: int, chunk: int, clean: bool, stop_episodes: int = EPISODES, first_pass: bool = True) -> Run:
    """SB3 PPO trained on ``train_task`` (the reward calnet's module trains on), evaluated on
    ``eval_task`` every ``chunk`` steps until it passes or reaches ``cap``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    from calnet_core.adapters.sb3 import CalnetVecEnv

    start = time.perf_counter()
    model = PPO(
        "MlpPolicy", CalnetVecEnv(train_task, num_envs=64, seed=seed), n_steps=64, batch_size=1024, device="cpu", seed=seed, verbose=0
    )
    model.set_logger(Logger(None, []))  # else each learn() leaves a /tmp/SB3-* folder
    episodes, stop_seed = stop_of(first_pass, stop_episodes)
    rate = None
    while model.num_timesteps < cap:
        model.learn(chunk, reset_num_timesteps=False)
        rate = sb3_rate_of(model, eval_task, clean, episodes, stop_seed)
        if rate >= TARGET:
            break
    return finish(start, model.num_timesteps, first_pass, rate, lambda n, s: sb3_rate_of(model, eval_task, clean, n, s))


def report(name: str, runs: list[Run]) -> None:
    solved = [r for r in runs if r[1] >= TARGET]
    rows = ", ".join(
        f"{t:.0f} s / {s:,} steps / {rate:.1%}" + (f" (fresh {fresh:.1%})" if fresh is not None else "") for t, rate, s, fresh in runs
    )
    med = (
        f"median {statistics.median(r[0] for r in solved):.0f} s" if len(solved) == len(runs) else f"{len(solved)}/{len(runs)} seeds solved"
    )
    print(f"  {name:34} {med:16} ({rows})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--obstacle-steps", type=int, default=3_000_000)
    parser.add_argument("--sb3-cap", type=int, default=1_000_000)
    parser.add_argument(
        "--chunk", type=int, default=65_536, help="environment steps between the evaluations that decide the stop (both learners)"
    )
    parser.add_argument(
        "--stop-episodes",
        type=int,
        default=EPISODES,
        help="episodes of each evaluation that decides the stop (more: fewer stops on a lucky evaluation)",
    )
    parser.add_argument("--no-stop", action="store_true", help="calnet trains its whole budget (no evaluations)")
    parser.add_argument("--only", choices=["base", "obstacle"], default=None)
    parser.add_argument("--who", choices=["calnet", "sb3", "both"], default="both")
    parser.add_argument(
        "--protocol",
        choices=["first-pass", "held-out"],
        default="first-pass",
        help="what decides the stop and what is reported (module docstring)",
    )
    parser.add_argument("--workers", type=int, default=1, help="calnet's training processes (workers = N)")
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="KEY=VALUE for calnet's configs (base and obstacle module), e.g. ppo.num_envs=128 (repeatable)",
    )
    parser.add_argument("--base-config", default="base.toml", help="the base's config in examples/configs/ (base_fast.toml)")
    parser.add_argument(
        "--obstacle-config",
        default="obstacle.toml",
        help="the obstacle module's config in "
        "examples/configs/ (obstacle_fast.toml: its own stop at 96%% is kept); SB3 trains on its reward",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = range(args.seeds)
    chunk = 0 if args.no_stop else args.chunk
    first = args.protocol == "first-pass"
    rule = (
        "whole budget"
        if args.no_stop
        else (f"{args.protocol}, evaluated every {args.chunk:,} steps" + ("" if first else f" on {args.stop_episodes} episodes"))
    )
    stop = args.stop_episodes
    if args.only in (None, "base"):
        print(f"ball2d reaching, >= {TARGET:.0%} success over {EPISODES} episodes (wall clock, training + evaluation):")
        if args.who != "sb3":
            label = f"{args.base_config}, {args.workers} worker{'s' * (args.workers > 1)}, {rule}" + "".join(f", {x}" for x in args.sets)
            report(
                f"calnet train base ({label})",
                [calnet_base(s, args.base_config, args.workers, args.sets, chunk, stop, first) for s in seeds],
            )
        if args.who != "calnet":
            report(
                "SB3 PPO, 64 envs of CalnetVecEnv",
                [sb3(default_base_task(), default_base_task(), s, args.sb3_cap, args.chunk, False, stop, first) for s in seeds],
            )
    if args.only in (None, "obstacle"):
        print(f"ball2d reaching + obstacle, >= {TARGET:.0%} clean success over {EPISODES} episodes:")
        if args.who != "sb3":
            label = f"{args.obstacle_config}, budget {args.obstacle_steps:,} steps, {args.workers} w., {rule}" + "".join(
                f", {x}" for x in args.sets
            )
            report(
                f"calnet obstacle module ({label})",
                [calnet_obstacle(s, args.obstacle_steps, args.workers, args.sets, chunk, stop, first, args.obstacle_config) for s in seeds],
            )
        # the reward of the module's training: shaped reaching, and the obstacle as its config trains
        # it (a collision ends the episode and costs its collision_penalty)
        obstacle = TrainConfig.load(HERE / "examples" / "configs" / args.obstacle_config, [], defaults_for("attribute"))
        train = TaskSpec.from_dict(
            {
                "robot": "ball2d",
                "attributes": [
                    {"name": "reaching", "params": {"shaping": 2.0}},
                    {"name": "obstacle", "params": dict(obstacle.attribute.params)},
                ],
            }
        )
        if args.who != "calnet":
            report(
                "SB3 PPO from scratch, 64 envs",
                [sb3(train, composition_task(("obstacle",)), s, args.sb3_cap, args.chunk, True, stop, first) for s in seeds],
            )


if __name__ == "__main__":
    main()
