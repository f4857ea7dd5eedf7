"""One-off, test time: every compensate module sees the other modules' corrections.

Pass 1 is the cascade as assembled (in series, ``--order auto``). In each further pass, module k
gets as its a_{k-1} the base's action plus every other module's weighted (and presence-masked)
correction of the last pass, and the action is the base's plus every module's correction of that
pass: a Jacobi iteration, where in series the first module never sees what the later ones add.

python docs/results/composition/see_all_corrections_s21.py "DIR/{attr}.safetensors" \\
    "obstacle>obstacle>obstacle,obstacle>obstacle" 1,2,3 [EVAL_SEED]
"""

import sys

import torch

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade, presence_mask
from calnet_core.cascade.evaluate import evaluate


class SeeAll(Cascade):
    def __init__(self, cascade: Cascade, passes: int):
        super().__init__(cascade.task, cascade.modules, cascade.bindings, cascade.order)
        self.passes = passes

    def correction(self, k: int, obs, prev, deterministic, generator, present) -> torch.Tensor:  # type: ignore[no-untyped-def]
        b = self.bindings[k]
        m = self.modules[b.module]
        out = m.act(torch.as_tensor(obs[b.instance]), prev, deterministic, generator)
        return m.meta.weight * out * presence_mask(present, b.instance)

    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        b0 = self.bindings[0]
        base = self.modules[b0.module].act(torch.as_tensor(obs[b0.instance]), None, deterministic, generator)
        base = base.clamp(-1.0, 1.0)
        action, corrections = base, []
        for k in range(1, len(self.bindings)):  # pass 1: in series
            corrections.append(self.correction(k, obs, action, deterministic, generator, present))
            action = (action + corrections[-1]).clamp(-1.0, 1.0)
        for _ in range(self.passes - 1):
            total = sum(corrections)
            corrections = [
                self.correction(k + 1, obs, (base + total - c).clamp(-1.0, 1.0), deterministic, generator, present)
                for k, c in enumerate(corrections)
            ]
            action = (base + sum(corrections)).clamp(-1.0, 1.0)
        return action


def main() -> None:
    modules = ModuleSet.from_pattern("set", sys.argv[1])
    seed = int(sys.argv[4]) if len(sys.argv) > 4 else 1000
    for names in (tuple(t.split(">")) for t in sys.argv[2].split(",")):
        task = modules.task(names)
        cascade = modules.cascade(names, task, order="auto")
        for passes in (int(p) for p in sys.argv[3].split(",")):
            r = evaluate(SeeAll(cascade, passes), episodes=400, seed=seed)
            rates = ", ".join(f"{k} {x.rate:.3f}" for k, x in r.violations_by_attribute.items())
            by_instance = " / ".join(f"{r.violations[i].rate:.3f}" for i in r.instances.get("obstacle", []))
            print(
                f"seed {seed} {' > '.join(names):34s} passes {passes}  clean {r.clean_success.rate:.3f} "
                f"success {r.success.rate:.3f}  {rates}  ({by_instance})",
                flush=True,
            )


if __name__ == "__main__":
    main()
