"""The order of a cascade's modules, and how ``--order auto`` picks one.

In a cascade the last module has the last word: a_j = a_{j-1} + w_j a^c_j acts on everything the
earlier modules did. A module's *activity* is how much it changes the action on its own training
task, with its base before it: the mean of ||w a^c|| over deterministic steps. A module that acts
everywhere (a speed limit scales every action) and one that acts only near its attribute (an
obstacle) disagree only where both are at stake. ``auto`` puts the modules in ascending order of
activity, the most active last; docs/results.md gives the measurements behind that rule.
"""

from __future__ import annotations

import itertools
from typing import Literal

import numpy as np
import torch

from calnet_core.cascade import Cascade
from calnet_core.env import BatchEnv
from calnet_core.errors import IncompatibleError
from calnet_core.module import PolicyModule
from calnet_core.registry import Registry
from calnet_core.task import TaskSpec

Order = Literal["given", "auto", "search"]
AUTO_RULE = "auto: ascending activity (mean ||w a^c|| on the module's own task), the most active last"
ACTIVITY_STEPS = 200
ACTIVITY_ENVS = 32


@torch.no_grad()
def activity(module: PolicyModule, base: PolicyModule, registry: Registry | None = None, seed: int = 0) -> float:
    """Mean ||w a^c|| of ``module`` on its training task with ``base`` before it (deterministic;
    ACTIVITY_ENVS environments for ACTIVITY_STEPS steps from the whole workspace)."""
    if module.meta.kind != "compensate" or module.meta.task is None:
        raise IncompatibleError(f"activity is measured for compensate modules, found a {module.meta.describe()}")
    data = dict(module.meta.task)
    data["random_level"] = 1.0
    task = TaskSpec.from_dict(data, where=f"the training task of {module.meta.describe()}")
    env = BatchEnv(task, ACTIVITY_ENVS, seed=seed, nthread=1, registry=registry)
    base_instance = task.attributes[0].id or ""
    obs, _ = env.reset(seed=seed)
    total = 0.0
    try:
        for _ in range(ACTIVITY_STEPS):
            prev = base.act(torch.as_tensor(obs[base_instance])).clamp(-1.0, 1.0)
            out = module.meta.weight * module.act(torch.as_tensor(obs[module.meta.instance]), prev)
            total += float(out.norm(dim=-1).mean())
            obs, *_ = env.step((prev + out).clamp(-1.0, 1.0).numpy().astype(np.float64))
    finally:
        env.close()
    return total / ACTIVITY_STEPS


def module_activity(module: PolicyModule, base: PolicyModule, registry: Registry | None = None) -> float:
    """The activity recorded in the module's file at the end of training, else measured now."""
    recorded = module.meta.activity
    return recorded if recorded is not None else activity(module, base, registry)


def auto_order(modules: list[PolicyModule], base: PolicyModule,
               registry: Registry | None = None) -> tuple[list[PolicyModule], dict[str, float]]:
    """``modules`` sorted for a cascade (ascending activity; stable for ties) and the activities."""
    keys = {id(m): module_activity(m, base, registry) for m in modules}
    ordered = sorted(modules, key=lambda m: keys[id(m)])
    return ordered, {m.meta.attribute or "": keys[id(m)] for m in modules}


SEARCH_EPISODES = 100
SEARCH_SEED = 2000  # not the evaluation's default seed (1000): the order is not picked on the episodes it is judged on
MAX_ORDERS = 24


def search_order(cascade: Cascade, episodes: int = SEARCH_EPISODES, seed: int = SEARCH_SEED,
                 registry: Registry | None = None) -> tuple[list[int], dict[str, float]]:
    """Try every order of the cascade's distinct modules after the base on its own task (at most
    MAX_ORDERS) and return the best (clean success, then fewer violations, then the given order
    on ties) as module indices, with each order's clean success."""
    from calnet_core.evaluate import evaluate

    stages = list(dict.fromkeys(b.module for b in cascade.bindings[1:]))
    orders = list(itertools.islice(itertools.permutations(stages), MAX_ORDERS))
    scores: dict[str, float] = {}
    best: tuple[float, float, int] | None = None
    chosen = stages
    for k, perm in enumerate(orders):
        trial = reordered(cascade, list(perm))
        report = evaluate(trial, episodes=episodes, seed=seed, registry=registry)
        name = " > ".join(cascade.modules[m].meta.attribute or str(m) for m in perm)
        scores[name] = report.clean_success.rate
        violations = sum(r.rate for r in report.violations_by_attribute.values())
        key = (report.clean_success.rate, -violations, -k)
        if best is None or key > best:
            best, chosen = key, list(perm)
    return chosen, scores


def reordered(cascade: Cascade, module_order: list[int], record: dict | None = None) -> Cascade:
    """The cascade with its stages after the base sorted by ``module_order`` (module indices);
    the instances one module serves keep their order."""
    rank = {m: k for k, m in enumerate(module_order)}
    bindings = [cascade.bindings[0], *sorted(cascade.bindings[1:], key=lambda b: rank[b.module])]
    return Cascade(cascade.task, cascade.modules, bindings, record or cascade.order)
