"""One-off: where a run of one module's instances, fed one shared input, is clipped into the action
box; three obstacles, 400 episodes of seed 2000 (to choose on) and of seed 1000 (the matrix's).
A: the corrections summed, clipped once; B: each added and clipped in turn (the order matters a
little); C: each instance's correction clipped as if it acted alone, the deltas summed, clipped
once (what ``instances = "shared"`` became). Series for reference.

python docs/results/composition/instances_clip_s24.py DIR/{attr}.safetensors [...]
"""

import sys

import torch

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade, presence_mask
from calnet_core.cascade.evaluate import evaluate


class SharedInput(Cascade):
    rule = "A"

    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        b0 = self.bindings[0]
        a0 = self.modules[b0.module].act(torch.as_tensor(obs[b0.instance]), None, deterministic, generator).clamp(-1, 1)
        action, total = a0, torch.zeros_like(a0)
        for b in self.bindings[1:upto]:
            m = self.modules[b.module]
            c = m.meta.weight * m.act(torch.as_tensor(obs[b.instance]), a0, deterministic, generator)
            c = c * presence_mask(present, b.instance)
            if self.rule == "A":
                total = total + c
            elif self.rule == "B":
                action = (action + c).clamp(-1, 1)
            else:
                total = total + ((a0 + c).clamp(-1, 1) - a0)
        return action if self.rule == "B" else (a0 + total).clamp(-1, 1)


def main() -> None:
    names = ("obstacle",) * 3
    for pattern in sys.argv[1:]:
        modules = ModuleSet.from_pattern("set", pattern, ("obstacle",))
        task = modules.task(names)
        c = modules.cascade(names, task)
        for seed in (2000, 1000):
            out = []
            for rule in ("series", "A", "B", "C"):
                policy = Cascade(task, c.modules, c.bindings, instances="series")
                if rule != "series":
                    policy = SharedInput(task, c.modules, c.bindings)
                    policy.rule = rule
                r = evaluate(policy, episodes=400, seed=seed)
                out.append(f"{rule} {r.clean_success.rate:.3f}/{r.violations_by_attribute['obstacle'].rate:.3f}")
            print(f"{pattern}, episodes of seed {seed}: clean/collisions  " + "  ".join(out), flush=True)


if __name__ == "__main__":
    main()
