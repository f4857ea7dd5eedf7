"""Two test-time changes to the cascade, tried on the shipped ball2d modules (no retraining),
each against the cascade as it is (`--order auto`, 400 episodes, seed 1000):

- *parallel inputs*: every compensate module sees the base's action a_0 (what it saw in
  training, where it came right after the base) instead of a_{i-1}; the corrections still add up;
- *stochastic*: actions sampled from each module's Gaussian instead of its mean (noise might
  shake a cascade out of a standstill).

    python examples/test_time_variants.py

docs/results.md ("Three obstacles: why the ball stops") has the table this prints.
"""

from __future__ import annotations

from pathlib import Path

import torch

from calnet_core.cascade import Cascade
from calnet_core.composition import ModuleSet
from calnet_core.evaluate import evaluate

PATTERN = str(Path(__file__).parent / "modules" / "ball2d_{attr}.safetensors")
TASKS = [("obstacle",) * 2, ("obstacle",) * 3, ("obstacle", "door"), ("door", "obstacle"), ("door", "speed_limit"),
         ("obstacle", "speed_limit"), ("speed_limit", "door")]


class ParallelInputs(Cascade):
    """The cascade with every compensate module fed a_0 instead of a_{i-1}."""

    def act(self, obs, deterministic=True, generator=None, upto=None):  # type: ignore[no-untyped-def]
        action = base = None
        for k, b in enumerate(self.bindings[:upto]):
            module = self.modules[b.module]
            out = module.act(torch.as_tensor(obs[b.instance]), base, deterministic, generator)
            if k == 0:
                action = base = out.clamp(-1.0, 1.0)
            else:
                action = (action + module.meta.weight * out).clamp(-1.0, 1.0)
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


if __name__ == "__main__":
    main()
