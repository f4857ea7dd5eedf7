"""Gymnasium adapters over the batched core: one ``gymnasium.Env`` and one ``VectorEnv``.

``import calnet_core`` registers ids such as ``calnet/Ball2D-Reaching-v0`` (registering builds no
plugin manager; plugins load at the first ``make``). ``gym.make("calnet/Task-v0", task=spec)``
makes any task spec; so does ``make_env(spec)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from calnet_core.tasks.env import BatchEnv, as_actions
from calnet_core.tasks.registry import on_registry_load
from calnet_core.tasks.task import TaskSpec, simple_task

BUILTIN_ROBOTS = ("ball2d", "arm2d", "arm3d")  # registered at import, before any plugin loads
TASK_IDS: dict[str, tuple[str, ...]] = {
    "Reaching": ("reaching",),
    "Obstacle": ("reaching", "obstacle"),
    "TwoObstacles": ("reaching", "obstacle", "obstacle"),
    "Door": ("reaching", "door"),
    "SpeedLimit": ("reaching", "speed_limit"),
    "ForceDisturbance": ("reaching", "force_disturbance"),
}


def to_task(
    task: TaskSpec | dict | str | Path | None = None,
    robot: str | None = None,
    attributes: list[str] | tuple[str, ...] | None = None,
    **overrides: Any,
) -> TaskSpec:
    """A TaskSpec from a spec, a dict, a TOML/JSON path, or a robot and attribute names."""
    if isinstance(task, TaskSpec):
        data = task.to_dict()
    elif isinstance(task, dict):
        data = dict(task)
    elif isinstance(task, (str, Path)):
        data = TaskSpec.load(task).to_dict()
    elif robot is not None:
        return simple_task(robot, *(attributes or ("reaching",)), **overrides)
    else:
        raise ValueError("give a task (spec, dict or file) or a robot and its attributes")
    data.update(overrides)
    return TaskSpec.from_dict(data)


def _flat_info(info: dict[str, Any], index: int) -> dict[str, Any]:
    """One environment's info, with Gymnasium's ``reward_<term>`` keys."""
    out: dict[str, Any] = {f"reward_{k}": float(v[index]) for k, v in info["reward_terms"].items()}
    out["success"] = bool(info["success"][index])
    out["diverged"] = bool(info["diverged"][index])
    for k, v in info["violation"].items():
        out[f"violation_{k}"] = bool(v[index])
    for k, v in info["attribute_info"].items():
        out[k] = float(v[index])
    return out


class CalnetEnv(gym.Env):
    """One environment of a calnet task. Observations are a Dict of the per-attribute states."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        task: TaskSpec | dict | str | Path | None = None,
        robot: str | None = None,
        attributes: list[str] | tuple[str, ...] | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        **overrides: Any,
    ):
        self.task_spec = to_task(task, robot, attributes, **overrides)
        self.core = BatchEnv(self.task_spec, num_envs=1, autoreset=False)
        self.observation_space = self.core.observation_space
        self.action_space = self.core.action_space
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, found {render_mode!r}")
        self.render_mode = render_mode
        self.width, self.height = width, height
        self.metadata = {**self.metadata, "render_fps": round(1 / self.task_spec.control_dt)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and "random_level" in options:
            self.core.set_random_level(float(options["random_level"]), options.get("init_mode"))
        obs, _ = self.core.reset(seed=seed)  # unseeded, the core's own RNG goes on
        return {k: v[0] for k, v in obs.items()}, {}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.core.step(as_actions(action, (self.core.robot.nu,))[None, :])
        return ({k: v[0] for k, v in obs.items()}, float(reward[0]), bool(terminated[0]), bool(truncated[0]), _flat_info(info, 0))

    def render(self):
        if self.render_mode == "rgb_array":
            return self.core.render(0, self.width, self.height)
        return None

    def close(self):
        self.core.close()


class CalnetVectorEnv(gym.vector.VectorEnv):
    """num_envs environments of a task in one process, stepped by mujoco.batch.

    Resets in the same step (``AutoresetMode.SAME_STEP``): ``info["final_obs"]`` holds the last
    observation of each episode that ended, where ``info["_final_obs"]`` is True.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        task: TaskSpec | dict | str | Path | None = None,
        num_envs: int = 1,
        robot: str | None = None,
        attributes: list[str] | tuple[str, ...] | None = None,
        render_mode: str | None = None,
        nthread: int = 0,
        **overrides: Any,
    ):
        self.task_spec = to_task(task, robot, attributes, **overrides)
        self.core = BatchEnv(self.task_spec, num_envs=num_envs, nthread=nthread, autoreset=True)
        self.num_envs = num_envs
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options and "random_level" in options:
            self.core.set_random_level(float(options["random_level"]), options.get("init_mode"))
        return self.core.reset(seed=seed)

    def step(self, actions):
        return self.core.step(np.asarray(actions))

    def render(self):
        return self.core.render(0) if self.render_mode == "rgb_array" else None

    def set_random_level(self, level: float) -> None:
        self.core.set_random_level(level)

    def close_extras(self, **kwargs: Any) -> None:
        self.core.close()


def make_env(task: TaskSpec | dict | str | Path, num_envs: int | None = None, **kwargs: Any):
    """A CalnetEnv, or a CalnetVectorEnv when ``num_envs`` is given."""
    if num_envs is None:
        return CalnetEnv(task, **kwargs)
    return CalnetVectorEnv(task, num_envs=num_envs, **kwargs)


def robot_id(name: str) -> str:
    """The Gymnasium spelling of a robot name: ``ball2d`` -> ``Ball2D``, ``my_arm`` -> ``MyArm``."""
    out = []
    for part in name.split("_"):
        chars = list(part[:1].upper() + part[1:])
        for k in range(1, len(chars)):
            if chars[k - 1].isdigit():
                chars[k] = chars[k].upper()
        out.append("".join(chars))
    return "".join(out)


def env_ids(robots: tuple[str, ...] | list[str] = BUILTIN_ROBOTS) -> list[str]:
    return [f"calnet/{robot_id(r)}-{t}-v0" for r in robots for t in TASK_IDS] + ["calnet/Task-v0"]


def register_envs(robots: tuple[str, ...] | list[str] | None = None) -> None:
    """Register ``calnet/<Robot>-<Task>-v0`` for every robot x task family (idempotent). At import,
    the built-in robots (no plugin loads then); when the registry loads, every installed robot,
    a third-party one included (``register_envs(list(get_registry().robots))`` does it at once)."""
    for robot in BUILTIN_ROBOTS if robots is None else robots:
        for task_id, attributes in TASK_IDS.items():
            env_id = f"calnet/{robot_id(robot)}-{task_id}-v0"
            if env_id not in gym.registry:
                gym.register(
                    env_id,
                    entry_point=CalnetEnv,
                    vector_entry_point=CalnetVectorEnv,
                    kwargs={"robot": robot, "attributes": list(attributes)},
                    disable_env_checker=True,
                )
    if "calnet/Task-v0" not in gym.registry:
        gym.register("calnet/Task-v0", entry_point=CalnetEnv, vector_entry_point=CalnetVectorEnv, disable_env_checker=True)


# Gymnasium ids for every installed robot, third-party ones too, once the plugins load
on_registry_load(lambda registry: register_envs(list(registry.robots)))
