"""Two test-time changes to the cascade, tried on the shipped ball2d modules (no retraining),
each against the cascade as it is (`--order auto`, 400 episodes, seed 1000):

- *parallel inputs*: every compensate module sees the base's action a_0 (what it saw in
  training, where it came right after the base) instead of a_{i-1}; the corrections still add up;
- *stochastic*: actions sampled from each module's Gaussian instead of its mean (noise might
  shake a cascade out of a standstill);
- *nearest acts*: of the instances that one obstacle module serves, only the one whose obstacle
  is nearest to the robot adds its correction (per environment and step), so that corrections
  of one module for different obstacles do not cancel; *soft*: each adds its correction weighted
  by softmax(-gap / t) over the instances (the weights sum to one);
- *nearest last*: the instances one obstacle module serves stay in the chain, each env and step
  in the order of its obstacles' distance, the farthest first and the nearest last (the last word
  to the obstacle most at stake); *nearest first*, the reverse.

    python examples/test_time_variants.py

docs/results.md ("Three obstacles: why the ball stops") has the table this prints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade, presence_mask
from calnet_core.cascade.evaluate import evaluate

PATTERN = str(Path(__file__).parent / "modules" / "ball2d_{attr}.safetensors")
TASKS = [
    ("obstacle",) * 2,
    ("obstacle",) * 3,
    ("obstacle", "door"),
    ("door", "obstacle"),
    ("door", "speed_limit"),
    ("obstacle", "speed_limit"),
    ("speed_limit", "door"),
]


class ParallelInputs(Cascade):
    """The cascade with every compensate module fed a_0 instead of a_{i-1}."""

    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        action = base = None
        for k, b in enumerate(self.bindings[:upto]):
            module = self.modules[b.module]
            out = module.act(torch.as_tensor(obs[b.instance]), base, deterministic, generator) * presence_mask(present, b.instance)
            if k == 0:
                action = base = out.clamp(-1.0, 1.0)
            else:
                action = (action + module.meta.weight * out).clamp(-1.0, 1.0)
        return action


def state_slice(meta, name: str) -> slice:
    at = 0
    for field, size in meta.state_fields:
        if field == name:
            return slice(at, at + size)
        at += size
    raise KeyError(name)


class NearestActs(Cascade):
    """Of the instances one obstacle module serves, only the nearest obstacle's adds its
    correction (``soft`` > 0: all, weighted by softmax(-gap / soft), weights summing to one)."""

    def __init__(self, *args, soft: float = 0.0, **kwargs):  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.soft = soft

    def shares(self, obs) -> dict[str, torch.Tensor]:  # type: ignore[no-untyped-def]
        groups: dict[int, list[str]] = {}
        for b in self.bindings[1:]:
            groups.setdefault(b.module, []).append(b.instance)
        out: dict[str, torch.Tensor] = {}
        for k, instances in groups.items():
            meta = self.modules[k].meta
            if len(instances) < 2 or meta.attribute != "obstacle":
                continue
            rel, radius = state_slice(meta, "obstacle_rel"), state_slice(meta, "obstacle_radius")
            gap = np.stack([np.linalg.norm(obs[i][:, rel], axis=1) - obs[i][:, radius.start] for i in instances])
            if self.soft > 0:
                w = np.exp(-(gap - gap.min(0)) / self.soft)
                w = w / w.sum(0)
            else:
                w = (gap == gap.min(0)).astype(float)
            out.update({i: torch.as_tensor(w[j], dtype=torch.float32)[:, None] for j, i in enumerate(instances)})
        return out

    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        share = self.shares(obs)
        action = None
        for b in self.bindings[:upto]:
            module = self.modules[b.module]
            out = module.act(torch.as_tensor(obs[b.instance]), action, deterministic, generator) * presence_mask(present, b.instance)
            action = out if action is None else action + module.meta.weight * out * share.get(b.instance, 1.0)
            action = action.clamp(-1.0, 1.0)
        return action


class DistanceOrdered(Cascade):
    """Every instance of a repeated obstacle module acts, chained in order of distance (per
    environment and step): the farthest first and the nearest last, or the reverse."""

    def __init__(self, *args, nearest_last: bool = True, **kwargs):  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.nearest_last = nearest_last

    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        base, rest = self.bindings[0], self.bindings[1:upto]
        assert len({b.module for b in rest}) == 1, "one module serving every instance after the base"
        module = self.modules[rest[0].module]
        instances = [b.instance for b in rest]
        rel, radius = state_slice(module.meta, "obstacle_rel"), state_slice(module.meta, "obstacle_radius")
        here = np.stack([np.broadcast_to(np.asarray(presence_mask(present, i), dtype=float).reshape(-1), len(obs[i])) for i in instances])
        gap = np.stack([np.linalg.norm(obs[i][:, rel], axis=1) - obs[i][:, radius.start] for i in instances])
        gap = np.where(here > 0, gap, np.inf)  # an obstacle put aside goes first, where it adds nothing
        order = np.argsort(-gap if self.nearest_last else gap, axis=0, kind="stable")
        states, envs = np.stack([obs[i] for i in instances]), np.arange(gap.shape[1])
        action = self.modules[base.module].act(torch.as_tensor(obs[base.instance]), None, deterministic, generator).clamp(-1.0, 1.0)
        for k in range(len(instances)):
            out = module.act(torch.as_tensor(states[order[k], envs]), action, deterministic, generator)
            mask = torch.as_tensor(here[order[k], envs], dtype=torch.float32)[:, None]
            action = (action + module.meta.weight * out * mask).clamp(-1.0, 1.0)
        return action


def row(label: str, names: tuple[str, ...], cascade: Cascade, deterministic: bool = True) -> str:
    rep = evaluate(cascade, episodes=400, seed=1000, deterministic=deterministic)
    rates = ", ".join(f"{k} {r.rate:.1%}" for k, r in rep.violations.items())
    return f"| {' > '.join(names)} | {label} | {rep.clean_success.rate:.1%} | {rep.success.rate:.1%} | {rates} |"


def main() -> None:
    torch.set_num_threads(1)
    modules = ModuleSet.from_pattern("shipped", PATTERN, ("obstacle", "door", "speed_limit", "force_disturbance"))
    print("| task | cascade | clean success | success | violations |\n|---|---|---|---|---|")
    for names in TASKS:
        cascade = modules.cascade(names, modules.task(names), order="auto")
        parallel = ParallelInputs(cascade.task, cascade.modules, cascade.bindings, cascade.order)
        print(row("as assembled", names, cascade), flush=True)
        print(row("parallel inputs", names, parallel), flush=True)
        if names in (("obstacle",) * 3, ("obstacle", "door")):
            print(row("stochastic", names, cascade, deterministic=False), flush=True)
        if set(names) == {"obstacle"}:  # repeated instances of one obstacle module
            for label, soft in (("nearest acts", 0.0), ("soft, t = 0.05", 0.05), ("soft, t = 0.1", 0.1)):
                variant = NearestActs(cascade.task, cascade.modules, cascade.bindings, cascade.order, soft=soft)
                print(row(label, names, variant), flush=True)
            for label, last in (("nearest last", True), ("nearest first", False)):
                variant = DistanceOrdered(cascade.task, cascade.modules, cascade.bindings, cascade.order, nearest_last=last)
                print(row(label, names, variant), flush=True)


if __name__ == "__main__":
    main()
