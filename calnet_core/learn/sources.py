"""What the training loop can step besides a BatchEnv: a Gymnasium id, or a whole task as one observation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.spaces import flat_obs, from_unit
from calnet_core.util.errors import ConfigError, IncompatibleError


class GymSource:
    """A Gymnasium vector env (same-step autoreset) seen the way the loop sees a BatchEnv:
    observations are a dict with one key, ``obs``, and actions in [-1, 1] are mapped to the bounds."""

    def __init__(self, env_id: str, num_envs: int):
        try:
            self.env = gym.make_vec(
                env_id, num_envs=num_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
            )
        except gym.error.Error as exc:
            raise ConfigError(f"cannot make Gymnasium env {env_id!r}: {exc}") from exc
        space = self.env.single_action_space
        obs_space = self.env.single_observation_space
        if not isinstance(space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise IncompatibleError(
                f"calnet's PPO expects a Box observation (flat) and a Box action space; {env_id} has {obs_space} and {space}"
            )
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.env_id = env_id
        self.num_envs = num_envs
        self.ids = ["obs"]
        self.obs_size = int(obs_space.shape[0])
        self.action_size = int(space.shape[0])

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict]:
        obs, _ = self.env.reset(seed=seed)
        return {"obs": obs.astype(np.float32)}, {}

    def step(self, action: np.ndarray):
        scaled = from_unit(action, self.low, self.high)
        obs, reward, terminated, truncated, info = self.env.step(scaled)
        if "final_obs" in info:
            mask = info["_final_obs"]
            final = np.zeros_like(obs, dtype=np.float32)
            for i in np.flatnonzero(mask):
                final[i] = info["final_obs"][i]
            info = {"final_obs": {"obs": final}, "_final_obs": mask}
        else:
            info = {}
        return {"obs": obs.astype(np.float32)}, reward, terminated, truncated, info

    def set_random_level(self, level: float, init_mode: str | None = None) -> None:
        """A Gymnasium env has its own initial states: only the terminal level (no curriculum) fits."""
        if level < 1.0 or init_mode not in (None, "curriculum"):
            raise ConfigError(
                f"a curriculum needs a calnet task; {self.env_id} has its own initial states (expected random level 1, found {level:g})"
            )

    def close(self) -> None:
        self.env.close()


class FlatSource:
    """A calnet task seen whole, for the paper's baseline: one policy on one observation, every
    instance's state concatenated (``all``), trained from scratch with or without curriculum."""

    def __init__(self, env: BatchEnv):
        self.env = env
        self.num_envs = env.num_envs
        self.ids = ["all"]
        self.state_fields = [(f"{i}.{f.name}", f.size) for i in env.ids for f in env.state_fields[i]]

    def _flat(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {"all": flat_obs(obs, self.env.ids)}

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict]:
        obs, info = self.env.reset(seed=seed)
        return self._flat(obs), info

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "final_obs" in info:
            info = {**info, "final_obs": self._flat(info["final_obs"])}
        return self._flat(obs), reward, terminated, truncated, info

    def set_random_level(self, level: float, init_mode: str | None = None) -> None:
        self.env.set_random_level(level, init_mode)  # type: ignore[arg-type]

    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        return self.env.get_state()

    def set_state(self, arrays: dict[str, np.ndarray], facts: dict) -> None:
        self.env.set_state(arrays, facts)

    def close(self) -> None:
        self.env.close()
