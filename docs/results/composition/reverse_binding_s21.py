"""One-off: two and three obstacles with the obstacle instances bound in the task's order (the
obstacle nearest the start first in the chain) and in reverse, on a module set, at test time.

python docs/results/composition/reverse_binding_s21.py "DIR/{attr}.safetensors"
"""

import sys

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import evaluate


def main() -> None:
    modules = ModuleSet.from_pattern("set", sys.argv[1], ("obstacle",))
    modules.instances = "series"  # as measured, before a cascade fed one module's instances a shared input
    for seed in (1000, 2000):
        for k in (2, 3):
            names = ("obstacle",) * k
            task = modules.task(names)
            cascade = modules.cascade(names, task)
            first, rest = cascade.bindings[0], cascade.bindings[1:]
            for label, bindings in (("given", cascade.bindings), ("reversed", [first, *reversed(rest)])):
                r = evaluate(Cascade(task, cascade.modules, bindings, instances="series"), episodes=400, seed=seed)
                by_instance = " / ".join(f"{r.violations[i].rate:.3f}" for i in r.instances["obstacle"])
                print(
                    f"seed {seed} {k} obstacles {label:9s} chain {[b.instance for b in bindings[1:]]} "
                    f"clean {r.clean_success.rate:.3f} success {r.success.rate:.3f} "
                    f"collisions {r.violations_by_attribute['obstacle'].rate:.3f} ({by_instance})",
                    flush=True,
                )


if __name__ == "__main__":
    main()
