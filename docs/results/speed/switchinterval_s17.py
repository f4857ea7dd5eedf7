"""One-off: the overlapped loop's rate against sys.setswitchinterval (64 and 1024 envs), interleaved
with the synchronous loop and raw physics. Run from the repository root:
python docs/results/speed/switchinterval_s17.py 64 1024"""

import os
import statistics
import sys

import torch

sys.path.insert(0, "benchmarks")
from train_speed import calnet_rate, raw_rate, settings_for

VARIANTS = [("sync", None), ("ov 5ms", 0.005), ("ov 1ms", 0.001), ("ov 0.2ms", 0.0002), ("ov 0.05ms", 0.00005)]

torch.set_num_threads(1)
for envs in [int(a) for a in sys.argv[1:]] or [64]:
    settings = settings_for(envs)
    rates: dict[str, list[float]] = {}
    for _ in range(3):
        for name, interval in VARIANTS:
            if interval is not None:
                sys.setswitchinterval(interval)
            rates.setdefault(name, []).append(calnet_rate(131072, settings, overlap=interval is not None))
            sys.setswitchinterval(0.005)  # Python's default
        rates.setdefault("raw", []).append(raw_rate(131072, envs))
    print(envs, "envs, load", os.getloadavg()[0])
    for name, values in rates.items():
        ratio = statistics.median([a / b for a, b in zip(values, rates["raw"], strict=True)])
        print(f"  {name:10} {statistics.median(values):8,.0f} [{min(values):,.0f}, {max(values):,.0f}]  / raw {ratio:.2f}")
