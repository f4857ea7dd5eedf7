"""One point of a sweep of obstacle-module configs: train with checkpoints on the shipped base, then
evaluate every checkpoint (200 episodes, seed 1000, clean success), and append the curve to a JSONL.

    python benchmarks/obstacle_sweep.py NAME SEED STEPS CHECKPOINT_EVERY [KEY=VALUE ...] [--out FILE]

e.g. ``python benchmarks/obstacle_sweep.py lr1e3 0 1200000 25 ppo.learning_rate=1e-3``. The runs of
docs/results.md ("Tuning the obstacle module") are in docs/results/sweeps/obstacle_1200k_seed0.jsonl.
Run it from an installed, frozen copy of calnet: a run reads calnet's code as it goes.
"""

import json
import shutil
import sys
import time
from pathlib import Path

import torch

from calnet_core.apps.composition import composition_task
from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_attribute
from calnet_core.policy.module import PolicyModule

HERE = Path(__file__).parent.parent
torch.set_num_threads(1)
base = PolicyModule.load(HERE / "examples/modules/ball2d_base.safetensors")
task = composition_task(("obstacle",))
name, seed, steps, every = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
args = sys.argv[5:]
results = Path(args[args.index("--out") + 1]) if "--out" in args else Path("sweep_results.jsonl")
if "--out" in args:
    del args[args.index("--out") : args.index("--out") + 2]
out = Path(f"runs/sweep/{name}_s{seed}")
shutil.rmtree(out, ignore_errors=True)
cfg = TrainConfig.load(
    HERE / "examples/configs/obstacle.toml",
    [f"seed={seed}", f"checkpoint_every={every}", f"total_steps={steps}", f"min_steps={steps}", *args],
    defaults_for("attribute"),
)
t0 = time.perf_counter()
res = train_attribute(cfg, HERE / "examples/modules/ball2d_base.safetensors", out, progress=False)
train_s = time.perf_counter() - t0
rows = {r["iteration"]: r for r in res.metrics}
curve = []
for ck in [*sorted((out / "checkpoints").glob("iter_*.safetensors")), out / "module.safetensors"]:
    m = PolicyModule.load(ck)
    it = int(ck.stem.split("_")[1]) if ck.stem.startswith("iter") else max(rows)
    rep = evaluate(assemble(base, [m], task), episodes=200, seed=1000)
    curve.append(
        {"ck": ck.name, "steps": rows[it]["steps"], "time": rows[it]["time"], "clean": rep.clean_success.rate, "success": rep.success.rate}
    )
    print(name, seed, curve[-1], flush=True)
first = next((c for c in curve if c["clean"] >= 0.95), None)
rec = {"name": name, "seed": seed, "overrides": args, "train_s": train_s, "curve": curve, "first95": first}
with results.open("a") as f:
    f.write(json.dumps(rec) + "\n")
print("DONE", name, seed, "train_s", round(train_s), "first95", first, flush=True)
