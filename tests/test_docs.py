"""The plugin guide's code runs: its attribute registers, composes and steps."""

import re
import types
from pathlib import Path

import numpy as np
import tomllib

from calnet_core import BatchEnv, TaskSpec
from calnet_core.registry import load_registry

GUIDE = Path(__file__).parents[1] / "docs" / "plugins.md"


def blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", GUIDE.read_text(), flags=re.S)


def test_guide_attribute_registers_and_runs():
    (source,) = blocks("python")
    module = types.ModuleType("ceiling_plugin")
    exec(compile(source, str(GUIDE), "exec"), module.__dict__)
    registry = load_registry(extra_plugins=[("ceiling", module)])
    assert registry.broken == []
    task_toml = [b for b in blocks("toml") if "[[attributes]]" in b][0]
    spec = TaskSpec.from_dict(tomllib.loads(task_toml))
    env = BatchEnv(spec, num_envs=8, seed=0, registry=registry)
    obs, _ = env.reset()
    np.testing.assert_allclose(obs["ceiling"][:, -1], 0.4 - env.robot.ee_pos[:, 2], rtol=1e-5)
    above = 0
    rng = np.random.default_rng(0)
    for _ in range(50):
        _, reward, _, _, info = env.step(rng.uniform(-1, 1, (8, 3)))
        np.testing.assert_allclose(reward, sum(info["reward_terms"].values()))
        above += info["violation"]["ceiling"].sum()
    assert above > 0
