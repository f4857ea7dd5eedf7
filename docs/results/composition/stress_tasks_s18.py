"""Exploratory: which single-obstacle stress task (the module alone, no composed task) tracks a
module's three-obstacle cell? Each module beside the shipped base, 500 episodes of seed 2000 (not the
matrix's), clean success and success per stress task; then each task's correlation with the
three-obstacle clean success of the matrix (400 episodes, seed 1000, from the logs)."""
import sys
from pathlib import Path

import numpy as np
import torch

from calnet_core.composition import ATTRIBUTES, ModuleSet
from calnet_core.evaluate import evaluate
from calnet_core.module import PolicyModule

torch.set_num_threads(1)
M = Path("/work/main/examples/modules")
shipped = ModuleSet.from_pattern("shipped", str(M / "ball2d_{attr}.safetensors"), ATTRIBUTES)
X3 = {  # three obstacles, clean, from the matrix logs
    **{f"p10_6M_s{s}": (f"/work/s16/cp10_6m_l{s // 2 * 2}/seed_{s}/module.safetensors", v)
       for s, v in enumerate([83.8, 87.2, 86.2, 86.2, 81.0, 88.5, 89.0, 84.5])},
    **{f"p30_6M_s{s}": (f"/work/s17/cp30_l{s // 2 * 2}/seed_{s}/module.safetensors", v)
       for s, v in enumerate([87.2, 90.8, 88.8, 88.2, 83.2, 89.5, 74.2, 86.0])},
}
STRESS = {"default": {}, "wide 0.15-0.9": {"between_range": [0.15, 0.9]}, "radius 0.2": {"radius": 0.2},
          "near target 0.7-0.85": {"between_range": [0.7, 0.85]}, "near start 0.2-0.35": {"between_range": [0.2, 0.35]}}
only = sys.argv[1:]
rows = {}
for label, (path, x3) in X3.items():
    if only and label not in only:
        continue
    module = PolicyModule.load(path)
    out = []
    for name, params in STRESS.items():
        ms = ModuleSet(label, shipped.base, {**shipped.modules, "obstacle": module}, {"obstacle": params})
        r = evaluate(ms.cascade(("obstacle",), ms.task(("obstacle",))), episodes=500, seed=2000)
        out.append((r.clean_success.rate, r.success.rate))
    rows[label] = (x3, out)
    print(label, x3, " ".join(f"{n}: {c:.1%}/{s:.1%}" for n, (c, s) in zip(STRESS, out)), flush=True)
x3 = np.array([v[0] for v in rows.values()])
print("\ncorrelation with three obstacles' clean success, over", len(rows), "modules")
for k, name in enumerate(STRESS):
    clean = np.array([v[1][k][0] for v in rows.values()]); succ = np.array([v[1][k][1] for v in rows.values()])
    print(f"  {name:22} clean r = {np.corrcoef(clean, x3)[0, 1]:+.2f}   success r = {np.corrcoef(succ, x3)[0, 1]:+.2f}")
