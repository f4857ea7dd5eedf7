"""The order of a cascade's modules, and how ``--order auto`` and ``--order search`` pick one.

In a cascade the last module has the last word: a_j = a_{j-1} + w_j a^c_j acts on everything the
earlier modules did, and what a later module adds can break an earlier module's attribute. How
much that hurts depends on the attribute: any extra push can take the robot over a speed limit or
into a closed door, while only a push towards it makes an obstacle collide. A module's
*fragility* measures this: the rise in its attribute's violation rate, on its own training task
with its base before it, when a correlated random offset (what later modules would add) is added
to its output. ``auto`` puts the modules in ascending order of fragility, the most fragile last;
where two fragilities are too close for their measurement to tell apart (FRAGILITY_TIE), it tries
those modules' orders on the task itself. docs/results.md has the measurements behind the rule.
``search`` tries every order on the task.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from calnet_core.cascade.chain import Binding, Cascade
from calnet_core.cascade.evaluate import evaluate
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.registry import Registry
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.errors import IncompatibleError

AUTO_RULE = (
    "auto: ascending fragility (violation rise under a later offset), the most fragile last; "
    "fragilities less than 0.1 apart ordered by search on the task"
)
FRAGILITY_EPISODES = 100
FRAGILITY_NOISE = 0.3  # std of the offset, as a later module's correction (compensate.prev_noise's scale)
FRAGILITY_CORR = 0.9
FRAGILITY_SEED = 3000


class _Offset(Cascade):
    """A cascade whose action gets a stationary AR(1) offset: a stand-in for modules after it."""

    def __init__(self, cascade: Cascade, std: float, corr: float, seed: int):
        super().__init__(cascade.task, cascade.modules, cascade.bindings, cascade.order, cascade.instances)
        self.std, self.corr = std, corr
        self.rng = np.random.default_rng(seed)
        self.offset: np.ndarray | None = None

    def __call__(
        self,
        obs: dict[str, np.ndarray],
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        present: Mapping[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        action = super().__call__(obs, deterministic, generator, present)
        if self.offset is None or self.offset.shape != action.shape:
            self.offset = self.rng.normal(0.0, self.std, action.shape)
        else:
            noise = self.rng.normal(0.0, self.std, action.shape)
            self.offset = self.corr * self.offset + np.sqrt(1 - self.corr**2) * noise
        return np.clip(action + self.offset, -1.0, 1.0)


def _own_task(module: PolicyModule, what: str) -> TaskSpec:
    """The task a compensate module was trained on, from the whole workspace (random level 1)."""
    if module.meta.kind != "compensate" or module.meta.task is None:
        raise IncompatibleError(f"{what} is measured for compensate modules, found a {module.meta.describe()}")
    return TaskSpec.from_dict({**module.meta.task, "random_level": 1.0}, where=f"the training task of {module.meta.describe()}")


def fragility(
    module: PolicyModule,
    base: PolicyModule,
    registry: Registry | None = None,
    episodes: int = FRAGILITY_EPISODES,
    seed: int = FRAGILITY_SEED,
    nthread: int = 1,
) -> float:
    """Violation rate of base + ``module`` on the module's training task (random level 1) with
    an offset of std FRAGILITY_NOISE added to its action, minus the rate without; 0 for an
    attribute without violations. ``nthread``: physics threads (they do not change the result)."""
    task = _own_task(module, "fragility")
    cascade = Cascade(task, [base, module], [Binding(0, task.attributes[0].id or ""), Binding(1, module.meta.instance)])
    clean = evaluate(cascade, episodes=episodes, seed=seed, registry=registry, nthread=nthread)
    if module.meta.instance not in clean.violations:
        return 0.0
    noisy = evaluate(
        _Offset(cascade, FRAGILITY_NOISE, FRAGILITY_CORR, seed), episodes=episodes, seed=seed, registry=registry, nthread=nthread
    )
    return noisy.violations[module.meta.instance].rate - clean.violations[module.meta.instance].rate


ACTIVITY_STEPS = 200
ACTIVITY_ENVS = 32


@torch.no_grad()
def activity(module: PolicyModule, base: PolicyModule, registry: Registry | None = None, seed: int = 0, nthread: int = 1) -> float:
    """How much a module acts: the mean ||w a^c|| of ``module`` on its training task with ``base``
    before it (deterministic; ACTIVITY_ENVS environments for ACTIVITY_STEPS steps from the whole
    workspace). A quiet module keeps it low where its attribute is not at stake."""
    task = _own_task(module, "activity")
    env = BatchEnv(task, ACTIVITY_ENVS, seed=seed, nthread=nthread, registry=registry)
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


def module_fragility(module: PolicyModule, base: PolicyModule, registry: Registry | None = None) -> float:
    """The fragility recorded in the module's file at the end of training, else measured now."""
    recorded = module.meta.fragility
    return recorded if recorded is not None else fragility(module, base, registry)


FRAGILITY_TIE = 0.1  # closer fragilities are within their noise: over FRAGILITY_EPISODES episodes each,
# the difference of two has a standard error of about 0.06


def tied_groups(ordered: list[int], keys: Mapping[int, float], tie: float = FRAGILITY_TIE) -> list[list[int]]:
    """``ordered`` (ascending ``keys``) cut into runs whose neighbours are less than ``tie`` apart."""
    groups: list[list[int]] = []
    for k in ordered:
        if groups and keys[k] - keys[groups[-1][-1]] < tie:
            groups[-1].append(k)
        else:
            groups.append([k])
    return groups


def auto_order(cascade: Cascade, registry: Registry | None = None) -> tuple[list[int], dict[str, Any]]:
    """The stages after the base (module indices) in ascending fragility, and the record of how.
    Where neighbouring fragilities are within FRAGILITY_TIE, the measurement cannot tell the
    modules apart: the orders within such runs are tried on the task (``search_order``) and the
    best is kept, the fragility order winning ties."""
    base = cascade.modules[cascade.bindings[0].module]
    stages = list(dict.fromkeys(b.module for b in cascade.bindings[1:]))
    keys = {k: module_fragility(cascade.modules[k], base, registry) for k in stages}
    ordered = sorted(stages, key=lambda k: keys[k])
    record: dict[str, Any] = {"rule": AUTO_RULE, "fragility": {_name(cascade, k): keys[k] for k in stages}}
    groups = tied_groups(ordered, keys)
    if all(len(g) == 1 for g in groups):
        return ordered, record
    runs = itertools.product(*(itertools.permutations(g) for g in groups))
    candidates = [list(itertools.chain.from_iterable(r)) for r in itertools.islice(runs, MAX_ORDERS)]
    chosen, scores = search_order(cascade, orders=candidates, registry=registry)
    record["tied"] = [[_name(cascade, k) for k in g] for g in groups if len(g) > 1]
    record["clean_success"] = scores
    return chosen, record


def _name(cascade: Cascade, module: int) -> str:
    return cascade.modules[module].meta.attribute or str(module)


SEARCH_EPISODES = 100
SEARCH_SEED = 2000  # not the evaluation's default seed (1000): the order is not picked on the episodes it is judged on
MAX_ORDERS = 24


def search_order(
    cascade: Cascade,
    episodes: int = SEARCH_EPISODES,
    seed: int = SEARCH_SEED,
    registry: Registry | None = None,
    orders: list[list[int]] | None = None,
) -> tuple[list[int], dict[str, float]]:
    """Try ``orders`` of the cascade's distinct modules after the base (module indices; by default
    every order, at most MAX_ORDERS) on its own task and return the best (clean success, then fewer
    violations, then the earlier order on ties), with each order's clean success."""
    if orders is None:
        stages = list(dict.fromkeys(b.module for b in cascade.bindings[1:]))
        orders = [list(p) for p in itertools.islice(itertools.permutations(stages), MAX_ORDERS)]
    scores: dict[str, float] = {}
    best: tuple[float, float, int] | None = None
    chosen = orders[0]
    for k, perm in enumerate(orders):
        trial = reordered(cascade, list(perm))
        report = evaluate(trial, episodes=episodes, seed=seed, registry=registry)
        name = " > ".join(_name(cascade, m) for m in perm)
        scores[name] = report.clean_success.rate
        violations = sum(r.rate for r in report.violations_by_attribute.values())
        key = (report.clean_success.rate, -violations, -k)
        if best is None or key > best:
            best, chosen = key, list(perm)
    return chosen, scores


def describe_order(record: Mapping[str, Any]) -> list[str]:
    """How a cascade's order was picked (its ``order`` record), a line each; none for the given order."""
    rule = str(record.get("rule", "given"))
    if rule == "given":
        return []
    lines = [f"order: {rule}"]
    if "fragility" in record:
        lines.append("fragility: " + ", ".join(f"{k} {v:.2f}" for k, v in record["fragility"].items()))
    if "tied" in record:
        lines.append("too close to tell apart, so tried on the task: " + "; ".join(", ".join(g) for g in record["tied"]))
    if "clean_success" in record:
        lines.append("clean success of each order tried: " + ", ".join(f"{k} {v:.1%}" for k, v in record["clean_success"].items()))
    return lines


def reordered(cascade: Cascade, module_order: list[int], record: dict[str, Any] | None = None) -> Cascade:
    """The cascade with its stages after the base sorted by ``module_order`` (module indices);
    the instances one module serves keep their order."""
    rank = {m: k for k, m in enumerate(module_order)}
    bindings = [cascade.bindings[0], *sorted(cascade.bindings[1:], key=lambda b: rank[b.module])]
    return Cascade(cascade.task, cascade.modules, bindings, record or cascade.order, cascade.instances)
