"""Zero-shot composition: cascades of separately trained modules on tasks none of them saw.

A *module set* is a base module and one compensate module per attribute, each trained alone on
the base. ``composition_tasks`` gives the tasks of the composition matrix (each attribute alone,
every ordered pair of different attributes, three obstacles) and ``evaluate_set`` evaluates a set
on them, each cascade beside the base alone on the same task, with the same episodes.
"""

from __future__ import annotations

import itertools
import tempfile
import tomllib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import EvalReport, Mean, Rate, evaluate, wilson
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import finetune
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.registry import Registry
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import ConfigError

ATTRIBUTES = ("obstacle", "door", "speed_limit", "force_disturbance")

# Obstacles kept apart along the way from the start to the target, so that a task with several
# obstacles really has several in the way (one range each, in order).
OBSTACLE_RANGES = {1: [(0.3, 0.7)], 2: [(0.25, 0.45), (0.55, 0.75)], 3: [(0.2, 0.35), (0.45, 0.6), (0.7, 0.85)]}


# With a door around the target, an obstacle keeps this far clear of the target. At its default
# clearance (0.05 m) 36% of obstacles are centred within 0.41 m of the target (the door's half size
# 0.16 + the obstacle's radius 0.15 + the ball's diameter), so that the ball cannot wait at the
# closed door without touching the obstacle, whatever the policy.
CLEARANCE_WITH_DOOR = 0.35


def composition_task(names: Iterable[str], robot: str = "ball2d", control: str = "position") -> TaskSpec:
    """Reaching plus the attributes ``names`` in cascade order, each at its default parameters,
    except that obstacles of one task get separate stretches of the way to the target and keep
    CLEARANCE_WITH_DOOR from a target that a door closes off."""
    names = list(names)
    ranges = iter(OBSTACLE_RANGES.get(names.count("obstacle"), []))
    attributes: list[dict[str, Any]] = [{"name": "reaching"}]
    for n in names:
        params: dict[str, Any] = {}
        if n == "obstacle" and names.count("obstacle") > 1:
            params["between_range"] = list(next(ranges))
        if n == "obstacle" and "door" in names:
            params["clearance"] = CLEARANCE_WITH_DOOR
        attributes.append({"name": n, "params": params})
    return TaskSpec.from_dict({"robot": robot, "control": control, "attributes": attributes}, where="composition task")


def composition_tasks(attributes: Iterable[str] = ATTRIBUTES) -> list[tuple[str, ...]]:
    """The matrix: each attribute alone, every ordered pair of different ones, three obstacles."""
    attributes = list(attributes)
    out: list[tuple[str, ...]] = [(a,) for a in attributes]
    out += list(itertools.permutations(attributes, 2))
    if "obstacle" in attributes:
        out.append(("obstacle", "obstacle", "obstacle"))
    return out


def parse_task_params(items: Iterable[str]) -> dict[str, dict[str, Any]]:
    """``["obstacle.sees_target=true"]`` -> ``{"obstacle": {"sees_target": True}}`` (values in TOML),
    for ``ModuleSet.task_params``."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        attribute, dot, name = key.partition(".")
        if not sep or not dot or not attribute or not name:
            raise ConfigError(f"a task parameter: expected ATTRIBUTE.KEY=VALUE, found {item!r}")
        try:
            out.setdefault(attribute, {})[name] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"task parameter {key}: expected a TOML value, found {value!r} ({exc})") from None
    return out


class ModuleSet:
    """A base module and one compensate module per attribute, loaded from files."""

    def __init__(
        self,
        name: str,
        base: PolicyModule,
        modules: dict[str, PolicyModule],
        task_params: dict[str, dict[str, Any]] | None = None,
        instances: str = "shared",
        ranges: bool = False,
    ):
        self.name, self.base, self.modules = name, base, modules
        self.task_params = task_params or {}  # attribute -> params set on each of its instances in every task
        self.ranges = ranges  # every attribute instance draws its declared ranges at every episode
        self.instances = instances  # how the cascades feed a run of one module's instances (calnet_core.cascade.chain)

    @classmethod
    def from_pattern(cls, name: str, pattern: str, attributes: Iterable[str] = ATTRIBUTES) -> ModuleSet:
        """``pattern`` names each file with ``{attr}``: ``runs/v1/{attr}/module.safetensors``;
        ``{attr}`` is ``base`` for the base module. Patterns joined by ``|`` are tried in turn, the
        first existing file taken (``ranges/ball2d_{attr}.safetensors|ball2d_{attr}.safetensors``)."""

        def path(attr: str) -> Path:
            tried = [Path(p.format(attr=attr)) for p in pattern.split("|")]
            return next((t for t in tried if t.is_file()), tried[0])

        base = PolicyModule.load(path("base"))
        return cls(name, base, {a: PolicyModule.load(path(a)) for a in attributes if path(a).is_file()})

    def task(self, names: Iterable[str]) -> TaskSpec:
        """The composition task of ``names`` for this set's robot and control mode, with the set's
        ``task_params`` (for modules trained on a parameter that changes their state, such as the
        obstacle's ``sees_target``), and with ``ranges`` every attribute drawing its declared
        parameter ranges at every episode."""
        task = composition_task(names, self.base.meta.robot or "ball2d", self.base.meta.control or "position")
        if not self.task_params and not self.ranges:
            return task
        data = task.to_dict()
        for a in data["attributes"]:
            a["params"] = {**a.get("params", {}), **self.task_params.get(a["name"], {})}
        if self.ranges:
            for a in data["attributes"][1:]:
                a["ranges"] = "declared"
        return TaskSpec.from_dict(data, where=f"module set {self.name!r}'s task")

    def cascade(self, names: tuple[str, ...], task: TaskSpec, registry: Registry | None = None, order: str = "given") -> Cascade:
        """One module per distinct attribute, in the order of ``names`` (or as ``order`` picks);
        repeats reuse it, fed as the set's ``instances`` says."""
        return assemble(self.base, [self.modules[n] for n in dict.fromkeys(names)], task, registry, order=order, instances=self.instances)


class Cell(BaseModel):
    """One task of the matrix: the cascade's report and the base alone's on the same episodes."""

    names: tuple[str, ...]
    cascade: EvalReport
    base_alone: EvalReport
    stages: tuple[str, ...] = ()  # the cascade's order after the base, as assembled

    @property
    def label(self) -> str:
        return " > ".join(self.names)


def evaluate_set(
    modules: ModuleSet,
    tasks: list[tuple[str, ...]],
    episodes: int = 400,
    seed: int = 1000,
    registry: Registry | None = None,
    order: str = "given",
    on_cell: Callable[[Cell], None] | None = None,
) -> list[Cell]:
    """Evaluate every task of ``tasks`` that the set has modules for (deterministic actions,
    random level 1, the same seed for the cascade and the base alone). ``order`` is the
    assembler's: 'given' keeps the task's order, 'auto' and 'search' pick one."""
    cells = []
    for names in tasks:
        if any(n not in modules.modules for n in names):
            continue
        task = modules.task(names)
        cell = _cell(modules, names, task, modules.cascade(names, task, registry, order), episodes, seed, registry)
        cells.append(cell)
        if on_cell is not None:
            on_cell(cell)
    return cells


def _cell(
    modules: ModuleSet, names: tuple[str, ...], task: TaskSpec, cascade: Cascade, episodes: int, seed: int, registry: Registry | None
) -> Cell:
    """``cascade`` and the base alone on ``task``, the same episodes."""
    stages = tuple(a.name for b in cascade.bindings[1:] for a in task.attributes if a.id == b.instance)
    return Cell(
        names=names,
        stages=stages,
        cascade=evaluate(cascade, episodes=episodes, seed=seed, registry=registry),
        base_alone=evaluate(Cascade.of_base(modules.base), task, episodes=episodes, seed=seed, registry=registry),
    )


def pooled_rate(rates: list[Rate], episodes: list[int]) -> Rate:
    """One rate over all the episodes of several evaluations (counts added, a Wilson interval)."""
    k, n = sum(r.count for r in rates), sum(episodes)
    low, high = wilson(k, n)
    return Rate(rate=k / n if n else 0.0, low=low, high=high, count=k)


def pooled_report(reports: list[EvalReport]) -> EvalReport:
    """Evaluations of one policy on one task with other seeds, as one of all their episodes (the
    means of return and length weighted by episodes, their intervals those of the first)."""
    first, n = reports[0], [r.episodes for r in reports]

    def mean(pick: Callable[[EvalReport], Mean]) -> Mean:
        value = sum(pick(r).mean * k for r, k in zip(reports, n, strict=True)) / sum(n)
        half = (pick(first).high - pick(first).low) / 2 * (first.episodes / sum(n)) ** 0.5
        return Mean(mean=value, low=value - half, high=value + half)

    return first.model_copy(
        update={
            "clean_success": pooled_rate([r.clean_success for r in reports], n),
            "success": pooled_rate([r.success for r in reports], n),
            "violations": {k: pooled_rate([r.violations[k] for r in reports], n) for k in first.violations},
            "violations_by_attribute": {
                k: pooled_rate([r.violations_by_attribute[k] for r in reports], n) for k in first.violations_by_attribute
            },
            "diverged": pooled_rate([r.diverged for r in reports], n) if all(r.diverged for r in reports) else None,
            "episodes": sum(n),
            "episode_return": mean(lambda r: r.episode_return),
            "episode_length": mean(lambda r: r.episode_length),
        }
    )


def pooled_cells(runs: list[list[Cell]]) -> list[Cell]:
    """The cells of one set evaluated on several seeds, each task's pooled over the seeds."""
    by_task: dict[tuple[str, ...], list[Cell]] = {}
    for cells in runs:
        for c in cells:
            by_task.setdefault(c.names, []).append(c)
    return [
        Cell(
            names=names,
            stages=cells[0].stages,
            cascade=pooled_report([c.cascade for c in cells]),
            base_alone=pooled_report([c.base_alone for c in cells]),
        )
        for names, cells in by_task.items()
    ]


def alone_rates(cells: list[Cell]) -> dict[str, float]:
    """Each attribute's violation rate with its module alone (the single-attribute cells)."""
    out = {}
    for c in cells:
        if len(c.names) == 1 and c.names[0] in c.cascade.violations_by_attribute:
            out[c.names[0]] = c.cascade.violations_by_attribute[c.names[0]].rate
    return out


def meets_targets(cell: Cell, alone: dict[str, float], clean: float = 0.85, slack: float = 0.05) -> bool:
    """Issue 7's bar for a composed task: clean success >= 85%, and each attribute's violation
    rate at most its module-alone rate + 5 points."""
    if cell.cascade.clean_success.rate < clean:
        return False
    return all(rate.rate <= alone.get(name, 1.0) + slack for name, rate in cell.cascade.violations_by_attribute.items())


def finetune_cell(
    modules: ModuleSet,
    names: tuple[str, ...],
    steps: int,
    order: str = "given",
    seed: int = 0,
    episodes: int = 400,
    eval_seed: int = 1000,
    registry: Registry | None = None,
    work_dir: str | Path | None = None,
) -> tuple[Cell, int]:
    """The paper's fallback when zero-shot is not enough: assemble the cascade for ``names``,
    fine-tune its last module on that task for ``steps`` environment steps (the earlier ones
    frozen, ``calnet train finetune``), and evaluate it as ``evaluate_set`` does. Returns the
    cell and the steps spent."""

    task = modules.task(names)
    cascade = modules.cascade(names, task, registry, order)
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(work_dir or tmp)
        cascade.save(where / "cascade.safetensors")
        config = TrainConfig.load(None, [f"total_steps={steps}", f"seed={seed}", "checkpoint_every=0"], defaults_for("finetune"))
        result = finetune(config, where / "cascade.safetensors", where / "run", progress=False, registry=registry)
    assert result.cascade is not None
    return _cell(modules, names, task, result.cascade, episodes, eval_seed, registry), result.module.meta.steps
