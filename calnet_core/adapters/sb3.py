"""calnet's batched environment for Stable-Baselines3: one ``VecEnv`` that steps all N copies of a
task in one ``mujoco.batch`` call, instead of N Python envs in a ``DummyVecEnv``.

    pip install "calnet[sb3]"

    from stable_baselines3 import PPO
    from calnet_core.adapters.sb3 import CalnetVecEnv
    from calnet_core.tasks.task import simple_task

    venv = CalnetVecEnv(simple_task("ball2d", "reaching"), num_envs=64, seed=0)
    PPO("MlpPolicy", venv, n_steps=64, batch_size=1024).learn(200_000)

Observations are the task's instances concatenated in task order (a flat Box, as the paper's
monolithic baseline sees them). Episodes that end are reset in the same step, the SB3 way:
``infos[i]["terminal_observation"]`` holds the last observation and
``infos[i]["TimeLimit.truncated"]`` marks a time limit, so SB3 bootstraps the value there.
Each info also carries ``success`` and, when an episode ends, ``episode`` (``r``, ``l``) for
``ep_info_buffer``, ``is_success`` for SB3's success logging and ``violated`` (any attribute's
violation during the episode), so that clean success can be counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices
except ImportError as exc:  # pragma: no cover - the optional extra
    raise ImportError("calnet_core.adapters.sb3 needs Stable-Baselines3: pip install 'calnet[sb3]'") from exc

from calnet_core.tasks.compose import ComposedTask
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.episodes import Episodes
from calnet_core.tasks.registry import Registry
from calnet_core.tasks.spaces import flat_obs
from calnet_core.tasks.task import TaskSpec


class CalnetVecEnv(VecEnv):
    """A calnet task as an SB3 vectorized environment (flat observations, actions in [-1, 1])."""

    def __init__(
        self, task: TaskSpec | ComposedTask, num_envs: int = 64, seed: int | None = None, nthread: int = 1, registry: Registry | None = None
    ):
        self.env = BatchEnv(task, num_envs, seed=seed, nthread=nthread, registry=registry)
        self.ids = self.env.ids
        size = sum(space.shape[0] for space in self.env.observation_spaces.values())
        observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.render_mode = None
        super().__init__(num_envs, observation_space, self.env.action_space)
        self._first_seed = seed
        self._actions: np.ndarray | None = None
        self._episodes = Episodes(num_envs)

    def _flat(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return flat_obs(obs, self.ids)

    def reset(self) -> np.ndarray:
        # SB3 seeds through seed(), which fills _seeds; one batched env takes the first
        seed = self._seeds[0] if self._seeds[0] is not None else self._first_seed
        self._first_seed = None
        obs, _ = self.env.reset(seed=seed)
        self._reset_seeds()
        self._episodes = Episodes(self.num_envs)
        return self._flat(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        assert self._actions is not None, "step_async first"
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        self._episodes.add(reward, dones, info)
        infos: list[dict[str, Any]] = [{"success": bool(s)} for s in info["success"]]
        if dones.any():
            final = self._flat(info["final_obs"])
            for i, episode in zip(np.flatnonzero(dones), self._episodes.take(), strict=True):
                infos[i]["terminal_observation"] = final[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["is_success"] = bool(info["success"][i])
                infos[i]["violated"] = any(episode["violation"].values())  # any attribute, at any step of the episode
                infos[i]["episode"] = {"r": episode["return"], "l": episode["length"]}
        return self._flat(obs), reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.env.close()

    # SB3 asks these of per-env wrappers; one batched env has none of its own
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name) if attr_name == "render_mode" else getattr(self.env, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.env.render(i) for i in range(self.num_envs)]
