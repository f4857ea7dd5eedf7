"""Zero-shot composition: cascades of separately trained modules on tasks none of them saw.

A *module set* is a base module and one compensate module per attribute, each trained alone on
the base. ``composition_tasks`` gives the tasks of the composition matrix (each attribute alone,
every ordered pair of different attributes, three obstacles) and ``evaluate_set`` evaluates a set
on them, each cascade beside the base alone on the same task, with the same episodes.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from calnet_core.cascade import Cascade, assemble
from calnet_core.evaluate import EvalReport, evaluate
from calnet_core.module import PolicyModule
from calnet_core.registry import Registry
from calnet_core.task import TaskSpec

ATTRIBUTES = ("obstacle", "door", "speed_limit", "force_disturbance")

# Obstacles kept apart along the way from the start to the target, so that a task with several
# obstacles really has several in the way (one range each, in order).
OBSTACLE_RANGES = {1: [(0.3, 0.7)], 2: [(0.25, 0.45), (0.55, 0.75)], 3: [(0.2, 0.35), (0.45, 0.6), (0.7, 0.85)]}


def composition_task(names: Iterable[str], robot: str = "ball2d", control: str = "position") -> TaskSpec:
    """Reaching plus the attributes ``names`` in cascade order, each at its default parameters;
    obstacles of one task get separate stretches of the way to the target."""
    names = list(names)
    ranges = iter(OBSTACLE_RANGES.get(names.count("obstacle"), []))
    attributes: list[dict[str, Any]] = [{"name": "reaching"}]
    for n in names:
        params = {"between_range": list(next(ranges))} if n == "obstacle" and names.count("obstacle") > 1 else {}
        attributes.append({"name": n, "params": params})
    return TaskSpec.from_dict({"robot": robot, "control": control, "attributes": attributes},
                              where="composition task")


def composition_tasks(attributes: Iterable[str] = ATTRIBUTES) -> list[tuple[str, ...]]:
    """The matrix: each attribute alone, every ordered pair of different ones, three obstacles."""
    attributes = list(attributes)
    out: list[tuple[str, ...]] = [(a,) for a in attributes]
    out += list(itertools.permutations(attributes, 2))
    if "obstacle" in attributes:
        out.append(("obstacle", "obstacle", "obstacle"))
    return out


class ModuleSet:
    """A base module and one compensate module per attribute, loaded from files."""

    def __init__(self, name: str, base: PolicyModule, modules: dict[str, PolicyModule]):
        self.name, self.base, self.modules = name, base, modules

    @classmethod
    def from_pattern(cls, name: str, pattern: str, attributes: Iterable[str] = ATTRIBUTES) -> ModuleSet:
        """``pattern`` names each file with ``{attr}``: ``runs/v1/{attr}/module.safetensors``;
        ``{attr}`` is ``base`` for the base module."""
        base = PolicyModule.load(pattern.format(attr="base"))
        return cls(name, base, {a: PolicyModule.load(pattern.format(attr=a)) for a in attributes
                                if Path(pattern.format(attr=a)).is_file()})

    def cascade(self, names: tuple[str, ...], task: TaskSpec, registry: Registry | None = None,
                order: str = "given") -> Cascade:
        """One module per distinct attribute, in the order of ``names`` (or as ``order`` picks);
        repeats reuse it."""
        return assemble(self.base, [self.modules[n] for n in dict.fromkeys(names)], task, registry, order=order)


class Cell(BaseModel):
    """One task of the matrix: the cascade's report and the base alone's on the same episodes."""

    names: tuple[str, ...]
    cascade: EvalReport
    base_alone: EvalReport
    stages: tuple[str, ...] = ()  # the cascade's order after the base, as assembled


    @property
    def label(self) -> str:
        return " > ".join(self.names)


def evaluate_set(modules: ModuleSet, tasks: list[tuple[str, ...]], episodes: int = 400, seed: int = 1000,
                 registry: Registry | None = None, order: str = "given",
                 on_cell: Callable[[Cell], None] | None = None) -> list[Cell]:
    """Evaluate every task of ``tasks`` that the set has modules for (deterministic actions,
    random level 1, the same seed for the cascade and the base alone). ``order`` is the
    assembler's: 'given' keeps the task's order, 'auto' and 'search' pick one."""
    cells = []
    for names in tasks:
        if any(n not in modules.modules for n in names):
            continue
        task = composition_task(names, modules.base.meta.robot or "ball2d", modules.base.meta.control or "position")
        cascade = modules.cascade(names, task, registry, order)
        stages = tuple(cascade.task.attributes[[a.id for a in cascade.task.attributes].index(b.instance)].name
                       for b in cascade.bindings[1:])
        cell = Cell(names=names, stages=stages,
                    cascade=evaluate(cascade, episodes=episodes, seed=seed, registry=registry),
                    base_alone=evaluate(Cascade.of_base(modules.base), task, episodes=episodes, seed=seed,
                                        registry=registry))
        cells.append(cell)
        if on_cell is not None:
            on_cell(cell)
    return cells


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
    return all(rate.rate <= alone.get(name, 1.0) + slack
               for name, rate in cell.cascade.violations_by_attribute.items())
