"""One-off: a fixed-radius gate on the obstacle module at test time. Each obstacle instance's
correction is scaled by a ramp of its gap (the ball's distance to that obstacle's surface): 1
within R_IN, 0 beyond R_OUT, linear between; one, two and three obstacles, 400 episodes, seed 1000.

python docs/results/composition/radius_gate_s22.py "DIR/{attr}.safetensors" R_IN R_OUT [R_IN R_OUT ...]
"""

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "examples"))
from test_time_variants import state_slice

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade, presence_mask
from calnet_core.cascade.evaluate import evaluate


class RadiusGate(Cascade):
    def __init__(self, *args, r_in=0.2, r_out=0.4, **kwargs):  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.r_in, self.r_out = r_in, r_out

    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        action = None
        for b in self.bindings[:upto]:
            module = self.modules[b.module]
            out = module.act(torch.as_tensor(obs[b.instance]), action, deterministic, generator)
            if action is None:
                action = out
            else:
                scale = presence_mask(present, b.instance)
                if module.meta.attribute == "obstacle":
                    s = obs[b.instance]
                    rel, radius = state_slice(module.meta, "obstacle_rel"), state_slice(module.meta, "obstacle_radius")
                    gap = np.linalg.norm(s[:, rel], axis=1) - s[:, radius.start]
                    g = np.clip((self.r_out - gap) / (self.r_out - self.r_in), 0.0, 1.0)
                    scale = scale * torch.as_tensor(g, dtype=torch.float32)[:, None]
                action = action + module.meta.weight * out * scale
            action = action.clamp(-1.0, 1.0)
        return action


def main() -> None:
    if len(sys.argv) < 4 or len(sys.argv) % 2:
        raise SystemExit(__doc__)
    torch.set_num_threads(1)
    modules = ModuleSet.from_pattern("set", sys.argv[1], ("obstacle",))
    modules.instances = "series"  # as measured, before a cascade fed one module's instances a shared input
    radii = [(float(a), float(b)) for a, b in zip(sys.argv[2::2], sys.argv[3::2], strict=True)]
    for k in (1, 2, 3):
        names = ("obstacle",) * k
        task = modules.task(names)
        c = modules.cascade(names, task)
        gated = [(f"gate {a}-{b}", RadiusGate(task, c.modules, c.bindings, r_in=a, r_out=b)) for a, b in radii]
        for label, casc in [("as assembled", c), *gated]:
            r = evaluate(casc, episodes=400, seed=1000)
            by = " / ".join(f"{r.violations[i].rate:.3f}" for i in r.instances["obstacle"])
            print(
                f"{k} obstacles {label:14s} clean {r.clean_success.rate:.3f} success {r.success.rate:.3f} "
                f"collisions {r.violations_by_attribute['obstacle'].rate:.3f} ({by})",
                flush=True,
            )


if __name__ == "__main__":
    main()
