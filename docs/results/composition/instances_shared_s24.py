"""One-off: three obstacles with the cascade's obstacle instances in series and with a shared input
(``Cascade.instances``), for obstacle modules whose whole matrix is recorded in
``penalty30_6M_seed_S_order_auto.json`` (400 episodes, seed 1000, ``--order auto``). The series
cell must equal the recorded one, which shows the module is the recorded one; the shared cell then
takes its place in the count of composed tasks meeting the target (the other twelve tasks have no
two instances of one module, so the choice does not touch them).

python docs/results/composition/instances_shared_s24.py S=DIR/{attr}.safetensors [S=...]
"""

import json
import sys
from pathlib import Path

from calnet_core.apps.composition import Cell, ModuleSet, alone_rates, meets_targets
from calnet_core.cascade.chain import Cascade
from calnet_core.cascade.evaluate import evaluate

HERE = Path(__file__).parent
THREE = ("obstacle",) * 3


def main() -> None:
    for item in sys.argv[1:]:
        seed, _, pattern = item.partition("=")
        recorded = json.loads((HERE / f"penalty30_6M_seed_{seed}_order_auto.json").read_text())
        cells = [Cell.model_validate(c) for c in recorded["cells"]]
        alone = alone_rates(cells)
        three = next(c for c in cells if c.names == THREE)
        others = [c for c in cells if len(c.names) > 1 and c.names != THREE]
        met = sum(meets_targets(c, alone) for c in others)
        modules = ModuleSet.from_pattern(f"seed {seed}", pattern)
        task = modules.task(THREE)
        assembled = modules.cascade(THREE, task, order="auto")
        print(
            f"seed {seed}: alone collisions {alone['obstacle']:.1%} (bar {alone['obstacle'] + 0.05:.1%}); "
            f"the other composed tasks meeting the target: {met} / {len(others)}"
        )
        for mode in ("series", "shared"):
            r = evaluate(Cascade(task, assembled.modules, assembled.bindings, instances=mode), episodes=400, seed=1000)
            ok = meets_targets(Cell(names=THREE, cascade=r, base_alone=three.base_alone), alone)
            by = " / ".join(f"{r.violations[i].rate:.1%}" for i in r.instances["obstacle"])
            same = ""
            if mode == "series":
                counts = (r.clean_success.count, r.violations_by_attribute["obstacle"].count)
                want = (three.cascade.clean_success.count, three.cascade.violations_by_attribute["obstacle"].count)
                same = " (= recorded)" if counts == want else " (differs from the recorded cell)"
            pair = modules.cascade(THREE[:2], modules.task(THREE[:2]), order="auto")
            two = evaluate(Cascade(pair.task, pair.modules, pair.bindings, instances=mode), episodes=400, seed=1000)
            print(
                f"  {mode}: clean {r.clean_success.rate:.1%} success {r.success.rate:.1%} collisions "
                f"{r.violations_by_attribute['obstacle'].rate:.1%} ({by}); meets {ok}{same}; all 13: {met + ok} / 13; "
                f"two obstacles clean {two.clean_success.rate:.1%} (collisions "
                f"{two.violations_by_attribute['obstacle'].rate:.1%})",
                flush=True,
            )


if __name__ == "__main__":
    main()
