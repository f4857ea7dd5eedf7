"""One-off: the obstacle cells of the matrix (one, two and three obstacles, the obstacle module as
the matrix assembles it) on other episodes than the matrix's (400, seed 2000), for module sets.

python docs/results/composition/obstacle_cells_other_episodes_s21.py "NAME=DIR/{attr}.safetensors" ...
"""

import sys

from calnet_core.apps.composition import ModuleSet
from calnet_core.cascade.evaluate import evaluate


def main() -> None:
    print("| set | obstacles | clean success | success | collisions |\n|---|---|---|---|---|")
    for item in sys.argv[1:]:
        name, _, pattern = item.partition("=")
        modules = ModuleSet.from_pattern(name, pattern, ("obstacle",))
        modules.instances = "series"  # as measured, before a cascade fed one module's instances a shared input
        for k in (1, 2, 3):
            names = ("obstacle",) * k
            r = evaluate(modules.cascade(names, modules.task(names)), episodes=400, seed=2000)
            print(
                f"| {name} | {k} | {100 * r.clean_success.rate:.2f}% | {100 * r.success.rate:.2f}% | "
                f"{100 * r.violations_by_attribute['obstacle'].rate:.2f}% |",
                flush=True,
            )


if __name__ == "__main__":
    main()
