"""Evaluation of a cascade on a task: success, return and violations, each with a 95% interval."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, Field

from calnet_core.cascade import coverage
from calnet_core.cascade.chain import Cascade, FlatPolicy, check_flat, validate
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.compose import compose
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.episodes import Episodes
from calnet_core.tasks.registry import Registry
from calnet_core.tasks.spaces import from_unit
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.checks import MAX_ENVS
from calnet_core.util.errors import CalnetError

Z95 = 1.959964
MAX_EPISODES = 10_000_000


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate; sensible at 0% and 100% too."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


class Rate(BaseModel):
    rate: float
    low: float
    high: float
    count: int

    @classmethod
    def of(cls, flags: list[bool]) -> Rate:
        k, n = int(sum(flags)), len(flags)
        low, high = wilson(k, n)
        return cls(rate=k / n if n else 0.0, low=low, high=high, count=k)

    def text(self) -> str:
        return f"{self.rate:6.1%}  [{self.low:.1%}, {self.high:.1%}]"


class Mean(BaseModel):
    mean: float
    low: float
    high: float

    @classmethod
    def of(cls, values: list[float]) -> Mean:
        x = np.asarray(values, dtype=float)
        half = Z95 * x.std(ddof=1) / math.sqrt(len(x)) if len(x) > 1 else float("inf")
        return cls(mean=float(x.mean()), low=float(x.mean() - half), high=float(x.mean() + half))

    def text(self) -> str:
        return f"{self.mean:7.2f}  [{self.low:.2f}, {self.high:.2f}]"


class EvalReport(BaseModel):
    """What ``calnet eval`` prints. Clean success, the headline, is an episode that reached the
    target with no violation of any attribute; ``success`` also counts episodes that violated.
    Violation rates are per episode (any violating step counts)."""

    clean_success: Rate
    success: Rate
    task: dict[str, Any]
    episodes: int
    deterministic: bool
    random_level: float
    seed: int
    episode_return: Mean
    episode_length: Mean
    violations: dict[str, Rate]
    diverged: Rate | None = Field(
        None,
        description="episodes whose physics diverged (ended early, never a success); None in reports written before calnet measured it",
    )
    violations_by_attribute: dict[str, Rate]
    labels: dict[str, str]
    instances: dict[str, list[str]]

    def lines(self) -> list[str]:
        rows = [
            ("clean success (reached, no violation)", self.clean_success.text()),
            ("success (violations included)", self.success.text()),
        ]
        for name, rate in self.violations_by_attribute.items():
            rows.append((f"{self.labels[name]} ({name})", rate.text()))
            insts = self.instances.get(name, [])
            if len(insts) > 1:
                rows += [(f"  {i}", self.violations[i].text()) for i in insts]
        if self.diverged is not None:
            rows.append(("physics diverged", self.diverged.text()))
        rows += [("return", self.episode_return.text()), ("episode length", self.episode_length.text())]
        width = max(len(k) for k, _ in rows) + 2
        out = [
            f"{self.episodes} episodes, random level {self.random_level:g}, "
            f"{'deterministic' if self.deterministic else 'sampled'} actions, seed {self.seed}"
        ]
        out += [f"  {k:<{width}}{v}" for k, v in rows]
        return out


def check_policy(policy: Cascade | FlatPolicy, composed) -> None:
    """``policy`` fits the composed task (its modules' state spaces, robot and order), or an
    IncompatibleError says how not."""
    if isinstance(policy, FlatPolicy):
        check_flat(policy, composed)
    else:
        validate(policy, composed)


def evaluate(
    cascade: Cascade | FlatPolicy,
    task: TaskSpec | None = None,
    episodes: int = 200,
    num_envs: int = 50,
    seed: int = 0,
    deterministic: bool = True,
    random_level: float | None = None,
    registry: Registry | None = None,
    nthread: int = 1,
    strict: bool = False,
) -> EvalReport:
    """Run ``episodes`` episodes (at least; a whole number per environment) and summarize them.

    A task parameter outside the range a module was trained for is an ``OutsideRangeWarning``
    (``calnet_core.cascade.coverage``), or with ``strict`` an IncompatibleError."""
    if not 0 < episodes <= MAX_EPISODES:
        raise CalnetError(f"episodes must be between 1 and {MAX_EPISODES:,}, found {episodes}")
    if not 0 < num_envs <= MAX_ENVS:
        raise CalnetError(f"num_envs must be between 1 and {MAX_ENVS}, found {num_envs}")
    task = task or cascade.task
    if random_level is not None:  # validated like a task file's (model_copy would skip the checks)
        task = TaskSpec.from_dict({**task.to_dict(), "random_level": random_level}, where="--random-level")
    composed = compose(task, registry)
    check_policy(cascade, composed)
    if isinstance(cascade, Cascade):
        coverage.check(cascade, composed, strict)
    num_envs = min(num_envs, episodes)  # never more environments than episodes
    quota = math.ceil(episodes / num_envs)
    env = BatchEnv(composed, num_envs, seed=seed, nthread=nthread)
    generator = torch.Generator().manual_seed(seed)
    tracker = Episodes(num_envs)
    per_env: list[list[dict[str, Any]]] = [[] for _ in range(num_envs)]
    obs, _ = env.reset(seed=seed)
    counted = np.zeros(num_envs, dtype=np.int64)
    while (counted < quota).any():
        action = cascade(obs, deterministic=deterministic, generator=generator, present=env.presence())
        obs, reward, terminated, truncated, info = env.step(action)
        ended = terminated | truncated
        before = len(tracker.done)
        tracker.add(reward, ended, info)
        for i, record in zip(np.flatnonzero(ended), tracker.done[before:], strict=True):
            if counted[i] < quota:
                per_env[i].append(record)
            counted[i] += 1
    env.close()
    records = [r for rs in per_env for r in rs]
    by_instance = {a.instance: a for a in composed.attributes if a.has_violation}
    violations = {inst: Rate.of([r["violation"].get(inst, False) for r in records]) for inst in by_instance}
    by_attribute: dict[str, Rate] = {}
    labels: dict[str, str] = {}
    instances: dict[str, list[str]] = {}
    for name in dict.fromkeys(a.name for a in by_instance.values()):
        insts = [i for i, a in by_instance.items() if a.name == name]
        instances[name] = insts
        by_attribute[name] = Rate.of([any(r["violation"].get(i, False) for i in insts) for r in records])
        labels[name] = by_instance[insts[0]].violation_label
    return EvalReport(
        task=task.to_dict(),
        episodes=len(records),
        deterministic=deterministic,
        random_level=task.random_level,
        seed=seed,
        success=Rate.of([r["success"] for r in records]),
        clean_success=Rate.of([r["success"] and not any(r["violation"].values()) for r in records]),
        episode_return=Mean.of([r["return"] for r in records]),
        episode_length=Mean.of([float(r["length"]) for r in records]),
        violations=violations,
        diverged=Rate.of([r["diverged"] for r in records]),
        violations_by_attribute=by_attribute,
        labels=labels,
        instances=instances,
    )


def record_video(
    cascade: Cascade | FlatPolicy,
    path: str | Path,
    task: TaskSpec | None = None,
    episodes: int = 3,
    seed: int = 0,
    deterministic: bool = True,
    size: int = 360,
    fps: int | None = None,
    shadows: bool = False,
    registry: Registry | None = None,
) -> Path:
    """Render ``episodes`` episodes of one environment to an mp4 (or gif) file."""
    import imageio.v2 as imageio

    task = task or cascade.task
    composed = compose(task, registry)
    check_policy(cascade, composed)
    env = BatchEnv(composed, 1, seed=seed, autoreset=False)
    generator = torch.Generator().manual_seed(seed)
    fps = fps or round(1.0 / task.control_dt)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            frames.append(env.render(0, size, size, shadows))
            for _ in range(task.max_episode_steps):
                obs, _, terminated, truncated, _ = env.step(cascade(obs, deterministic, generator, env.presence()))
                frames.append(env.render(0, size, size, shadows))
                if terminated[0] or truncated[0]:
                    break
            frames.extend([frames[-1]] * (fps // 2))  # a pause between episodes
    finally:
        env.close()
    if path.suffix == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    return path


def evaluate_gym(module: PolicyModule, episodes: int = 20, seed: int = 0, deterministic: bool = True) -> Mean:
    """Mean episode return of a plain PPO module on its Gymnasium env (one env, sequential)."""
    import gymnasium as gym

    if module.meta.env_id is None:
        raise CalnetError(f"{module.meta.describe()} has no Gymnasium id; evaluate it with evaluate()")
    env = gym.make(module.meta.env_id)
    low, high = np.asarray(module.meta.action_low), np.asarray(module.meta.action_high)
    generator = torch.Generator().manual_seed(seed)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            out = (
                module.act(torch.as_tensor(obs, dtype=torch.float32)[None], deterministic=deterministic, generator=generator)[0]
                .clamp(-1, 1)
                .numpy()
            )
            obs, reward, terminated, truncated, _ = env.step(from_unit(out, low, high))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return Mean.of(returns)


class TrainingEval:
    """Evaluation during training (``TrainConfig.eval``): when one is due, what it found, the best
    so far and whether the policy passed. ``play()`` evaluates the policy as it is and returns
    its numbers by metric name; ``keep_best(last)`` is called when an evaluation beats every
    earlier one (``best``: what a resumed run's earlier evaluations reached)."""

    def __init__(
        self,
        config: Any,
        play: Callable[[], dict[str, float]],
        keep_best: Callable[[dict[str, float]], None] | None = None,
        after: int = 0,
        best: float = -math.inf,
    ):
        self.config, self.play, self.keep_best = config, play, keep_best
        self.next_at = (after // config.every + 1) * config.every if config.every else 0  # resumed: the next due
        self.best = best
        self.last: dict[str, float] | None = None
        self.streak = 0  # evaluations in a row that reached stop_at

    def due(self, steps: int) -> bool:
        return self.config.every > 0 and steps >= self.next_at

    def __call__(self, steps: int) -> dict[str, float]:
        """Evaluate now; the metrics row's columns (``eval_*``)."""
        found = self.play()
        while self.next_at <= steps:
            self.next_at += self.config.every
        self.last = {"steps": steps, **found}
        stop = self.config.stop_at
        self.streak = self.streak + 1 if stop is not None and found[self.config.metric] >= stop else 0
        if found[self.config.metric] > self.best:
            self.best = found[self.config.metric]
            if self.keep_best is not None:
                self.keep_best(self.last)
        return {f"eval_{k}": v for k, v in found.items()}

    @property
    def passed(self) -> bool:
        """The last ``stop_after`` evaluations (the last one, by default) reached ``stop_at``."""
        return self.config.stop_at is not None and self.streak >= self.config.stop_after


def report_numbers(report: EvalReport) -> dict[str, float]:
    """An evaluation's numbers by metric name, as ``TrainingEval`` wants them."""
    return {"clean_success": report.clean_success.rate, "success": report.success.rate, "return": report.episode_return.mean}
