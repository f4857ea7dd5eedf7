"""One-off: three obstacles with one module's instances fed one input, and their brakes not added up.
Each instance's correction, clipped as it would act alone, is split into its part along the run's
input a (a brake where negative) and its part across a; the parts across and the positive parts
along are summed, and of the brakes only the strongest is kept. Against ``instances = "shared"``
(every part summed), 400 episodes of the seed given.

python docs/results/composition/max_brake_s24.py EPISODE_SEED S=DIR/{attr}.safetensors [S=...] [--blend L]

``--blend L`` keeps the strongest brake plus L times the rest of the brakes' sum (0: the strongest
alone, the default; 1: every brake, as ``"shared"``).
"""

import sys

import torch

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade, presence_mask
from calnet_core.cascade.evaluate import evaluate

BLEND = 0.0


class StrongestBrake(Cascade):
    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        b0 = self.bindings[0]
        a = self.modules[b0.module].act(torch.as_tensor(obs[b0.instance]), None, deterministic, generator).clamp(-1, 1)
        u = a / a.norm(dim=1, keepdim=True).clamp(min=1e-6)
        across, up, brake, brakes = torch.zeros_like(a), *(torch.zeros(a.shape[0], 1) for _ in range(3))
        for b in self.bindings[1:upto]:
            m = self.modules[b.module]
            c = m.meta.weight * m.act(torch.as_tensor(obs[b.instance]), a, deterministic, generator)
            d = (a + c * presence_mask(present, b.instance)).clamp(-1, 1) - a
            along = (d * u).sum(1, keepdim=True)
            across = across + d - along * u
            up = up + along.clamp(min=0)
            brake = torch.minimum(brake, along.clamp(max=0))
            brakes = brakes + along.clamp(max=0)
        return (a + across + (up + brake + BLEND * (brakes - brake)) * u).clamp(-1, 1)


def main() -> None:
    global BLEND
    args = sys.argv[1:]
    if "--blend" in args:
        k = args.index("--blend")
        BLEND = float(args[k + 1])
        del args[k : k + 2]
    names = ("obstacle",) * 3
    seed = int(args[0])
    for item in args[1:]:
        label, _, pattern = item.partition("=")
        modules = ModuleSet.from_pattern(label, pattern, ("obstacle",))
        task = modules.task(names)
        c = modules.cascade(names, task, order="auto")
        out = []
        for name, policy in (
            ("shared", Cascade(task, c.modules, c.bindings, instances="shared")),
            (f"strongest brake + {BLEND:g} x the rest", StrongestBrake(task, c.modules, c.bindings)),
        ):
            r = evaluate(policy, episodes=400, seed=seed)
            out.append(
                f"{name}: clean {r.clean_success.rate:.1%} success {r.success.rate:.1%} collisions "
                f"{r.violations_by_attribute['obstacle'].rate:.1%}"
            )
        print(f"seed {label}, episodes of seed {seed}: " + " | ".join(out), flush=True)


if __name__ == "__main__":
    main()
