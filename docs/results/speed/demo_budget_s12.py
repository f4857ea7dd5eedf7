# One-off: python demo_budget_s12.py SEED OBSTACLE_BUDGET, one JSON line (clean success, success, collisions per report row)
import json
import sys

import torch

import calnet_core.apps.demo as D


def rates(v):
    collisions = v.violations_by_attribute.get("obstacle")
    return round(v.clean_success.rate, 3), round(v.success.rate, 3), round(collisions.rate, 3) if collisions else None


torch.set_num_threads(1)
seed, budget = int(sys.argv[1]), int(sys.argv[2])
D.BUDGETS["full"]["obstacle"] = budget
out = f"demo_s{seed}_{budget}"
r = D.run_demo(out, seed=seed, progress=False, video=False, log=lambda *a: None)
rep = {k: rates(v) for k, v in r.reports.items()}
print(json.dumps({"seed": seed, "budget": budget, "seconds": round(r.seconds, 1), "reports": rep}), flush=True)
