"""One-off: how an obstacle module's correction moves with the action it is fed, d c / d a_prev
(central differences, deterministic actions), at each instance of three obstacles in series, on
the matrix's 400 episodes (seed 1000). Prints the mean 2 x 2 Jacobian over the steps where the
instance's obstacle is in the episode, where it hardly acts (|c| < 0.05) and where it acts (|c| >= 0.2).

python docs/results/composition/input_jacobian_s24.py DIR/{attr}.safetensors
"""

import sys

import numpy as np
import torch

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade, presence_mask
from calnet_core.cascade.evaluate import evaluate

H = 1e-3
RECORD: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {1: [], 2: [], 3: []}


class Recorded(Cascade):
    def act(self, obs, deterministic=True, generator=None, upto=None, present=None):  # type: ignore[no-untyped-def]
        action = None
        for k, b in enumerate(self.bindings[:upto]):
            module = self.modules[b.module]
            s = torch.as_tensor(obs[b.instance])
            out = module.act(s, action, deterministic, generator)
            if action is None:
                action = out
            else:
                jac = torch.stack(
                    [(module.act(s, action + H * e) - module.act(s, action - H * e)) / (2 * H) for e in torch.eye(action.shape[1])], -1
                )
                mask = presence_mask(present, b.instance)
                here = np.broadcast_to(np.asarray(mask), (out.shape[0], 1))[:, 0] > 0
                RECORD[k].append((jac.numpy(), out.numpy(), here))
                action = action + module.meta.weight * out * mask
            action = action.clamp(-1.0, 1.0)
        return action


def main() -> None:
    torch.set_num_threads(1)
    modules = ModuleSet.from_pattern("set", sys.argv[1], ("obstacle",))
    names = ("obstacle",) * 3
    task = modules.task(names)
    c = modules.cascade(names, task)
    r = evaluate(Recorded(task, c.modules, c.bindings, instances="series"), episodes=400, seed=1000)
    print(f"three obstacles in series: clean {r.clean_success.rate:.3f}, collisions {r.violations_by_attribute['obstacle'].rate:.3f}")
    for k, rows in RECORD.items():
        here = np.concatenate([x[2] for x in rows])
        jac, out = np.concatenate([x[0] for x in rows])[here], np.concatenate([x[1] for x in rows])[here]
        size = np.linalg.norm(out, axis=1)
        quiet = size < 0.05
        fmt = lambda j: [[round(float(v), 3) for v in row] for row in j.mean(0)]  # noqa: E731
        print(
            f"instance {k}: {len(jac)} steps, |c| median {np.median(size):.3f}; mean J {fmt(jac)}; "
            f"|c| < 0.05 ({quiet.mean():.0%} of the steps) {fmt(jac[quiet])}; |c| >= 0.2 {fmt(jac[size >= 0.2])}"
        )


if __name__ == "__main__":
    main()
