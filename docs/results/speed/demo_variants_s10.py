"""One-off (this release): the demo with other env counts and obstacle budgets, timed, and its report.

    PYTHONPATH=. python docs/results/speed/demo_variants_s10.py {A,B,C} SEED OUT_DIR  (one JSON line; rounds interleaved by hand)

A: the last release's demo (128 x 32 for both trainings, 1,500,000 obstacle steps); B: 256 x 16 for both;
C: 256 x 16 and 1,200,000 obstacle steps. Written for e937d49 (its demo is A); later demos differ."""

import json
import sys
import time

import calnet_core.apps.demo as d
from calnet_core.learn.config import TrainConfig

variant, seed, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
EXTRA = {"A": [], "B": ["ppo.num_envs=256", "ppo.rollout_steps=16"], "C": ["ppo.num_envs=256", "ppo.rollout_steps=16"]}
if variant == "C":
    d.BUDGETS["full"]["obstacle"] = 1_200_000


class TC:
    @staticmethod
    def load(path, overrides, defaults):
        return TrainConfig.load(path, list(overrides) + EXTRA[variant], defaults)


d.TrainConfig = TC
t = time.perf_counter()
r = d.run_demo(out, seed=seed, progress=False, log=lambda *a: None)
rep = json.load(open(f"{out}/report.json"))
cells = {k: (v["clean_success"]["rate"], v["violations_by_attribute"].get("obstacle", {}).get("rate")) for k, v in rep["reports"].items()}
print(
    json.dumps(
        {
            "variant": variant,
            "seed": seed,
            "wall": time.perf_counter() - t,
            "timings": rep["timings"],
            "one": cells["base + obstacle"],
            "two": cells["base + obstacle x2, two obstacles (zero-shot)"],
        }
    ),
    flush=True,
)
