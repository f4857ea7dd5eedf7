import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from calnet_core.adapters.gym_env import BUILTIN_ROBOTS, TASK_IDS
from calnet_core.tasks.registry import load_registry

ROBOTS = BUILTIN_ROBOTS
TASKS = TASK_IDS  # every attribute alone on the base, and two obstacles


@pytest.fixture
def registry():
    """A fresh registry of the installed plugins, independent of the process-wide one."""
    return load_registry()


def random_actions(env, steps, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        yield env.step(rng.uniform(-1, 1, (env.num_envs, env.robot.nu)))
