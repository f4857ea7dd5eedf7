# One-off: python demo_overlap_s22.py SEED VARIANT, one JSON line (clean success, success, collisions per report row)
# VARIANT: workers2 (the demo as shipped) | overlap2t (each training in one process, overlapped, physics on 2 threads)
#   | networks (two workers split by networks, worker_split = "networks"; session 23)
import json
import re
import sys
from pathlib import Path

import torch

import calnet_core.apps.demo as D


def rates(v):
    collisions = v.violations_by_attribute.get("obstacle")
    return round(v.clean_success.rate, 3), round(v.success.rate, 3), round(collisions.rate, 3) if collisions else None


torch.set_num_threads(1)
seed, variant = int(sys.argv[1]), sys.argv[2]
shipped = D._config


def overlapped(kind, budget, seed, quick):
    cfg = shipped(kind, budget, seed, quick)
    data = cfg.model_dump()
    data.update(workers=1, nthread=2)
    data["ppo"]["overlap"] = True
    return type(cfg).model_validate(data)


def by_networks(kind, budget, seed, quick):
    return shipped(kind, budget, seed, quick).model_copy(update={"worker_split": "networks"})


if variant == "overlap2t":
    D._config = overlapped
elif variant == "networks":
    D._config = by_networks
elif variant != "workers2":
    raise SystemExit(f"unknown variant {variant}")
out = f"demo_s{seed}_{variant}"
r = D.run_demo(out, seed=seed, progress=False, video=False, log=lambda *a: None)
rep = {k: rates(v) for k, v in r.reports.items()}
wall = re.search(r"Wall clock[^\n]*", (Path(out) / "report.md").read_text()).group(0)
print(json.dumps({"seed": seed, "variant": variant, "seconds": round(r.seconds, 1), "timings": wall, "reports": rep}), flush=True)
