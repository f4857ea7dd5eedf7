"""The radius-0.2 stress task on the 12M modules (held out from the 16 modules it was found on)."""
import sys
import torch
from pathlib import Path
from calnet_core.composition import ATTRIBUTES, ModuleSet
from calnet_core.evaluate import evaluate
from calnet_core.module import PolicyModule
torch.set_num_threads(1)
M = Path("/work/main/examples/modules")
shipped = ModuleSet.from_pattern("shipped", str(M / "ball2d_{attr}.safetensors"), ATTRIBUTES)
for s in sys.argv[1:]:
    module = PolicyModule.load(f"/work/s18/cp30_12M_l{s}/seed_{s}/module.safetensors")
    out = []
    for name, params in {"default": {}, "radius 0.2": {"radius": 0.2}, "near start 0.2-0.35": {"between_range": [0.2, 0.35]}}.items():
        ms = ModuleSet("m", shipped.base, {**shipped.modules, "obstacle": module}, {"obstacle": params})
        r = evaluate(ms.cascade(("obstacle",), ms.task(("obstacle",))), episodes=500, seed=2000)
        out.append(f"{name}: {r.clean_success.rate:.1%}/{r.success.rate:.1%}")
    print(f"p30_12M_s{s}", " ".join(out), flush=True)
