"""Train a module behind frozen shipped modules acting on instances of their own (a pool), for
example the door behind the obstacle module on a phantom obstacle (docs/results.md, "A pool of
other modules in training"):

    python examples/pool_training.py runs/door_pool 0 examples/configs/door.toml \\
        "{}" obstacle "{'solid': False, 'clearance': 0.35}"

Arguments: OUT SEED CONFIG NEW_PARAMS, then pairs POOL_ATTRIBUTE POOL_PARAMS (Python literals).
The new module's attribute is CONFIG's; each pool module is examples/modules/ball2d_ATTR.safetensors.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import torch

from calnet_core.cascade.assemble import assemble
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import train_attribute
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.task import TaskSpec

MODULES = Path(__file__).parent / "modules"


def main() -> None:
    out, seed, config_path, new_params = sys.argv[1], int(sys.argv[2]), sys.argv[3], ast.literal_eval(sys.argv[4])
    pool = [(sys.argv[k], ast.literal_eval(sys.argv[k + 1])) for k in range(5, len(sys.argv), 2)]
    torch.set_num_threads(1)
    base = PolicyModule.load(MODULES / "ball2d_base.safetensors")
    config = TrainConfig.load(config_path, [f"seed={seed}"], defaults=defaults_for("attribute"))
    if config.attribute is None:
        raise SystemExit(f"{config_path}: expected an [attribute] table, found none")
    task = dict(base.meta.task or {})
    attributes = [task["attributes"][0]] + [{"name": a, "id": f"pool_{k}", "params": p} for k, (a, p) in enumerate(pool)]
    new = config.attribute.model_dump(mode="json", exclude_none=True)
    new = {**new, "id": new["name"], "params": {**new.get("params", {}), **new_params}}
    frozen = assemble(
        base,
        [PolicyModule.load(MODULES / f"ball2d_{a}.safetensors") for a, _ in pool],
        task=TaskSpec.from_dict({**task, "attributes": attributes}, where="the pool's task"),
        order="given",  # the pool's modules in the order listed
    )
    config = config.model_copy(update={"task": TaskSpec.from_dict({**task, "attributes": [*attributes, new]}, where="the training task")})
    train_attribute(config, frozen, run_dir=out)


if __name__ == "__main__":
    main()
