"""Stable-Baselines3 on calnet's batched environment (calnet_core.adapters.sb3)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from calnet_core.adapters.sb3 import CalnetVecEnv
from calnet_core.learn.config import default_base_task
from calnet_core.tasks.task import TaskSpec


def success_rate(model, venv, episodes: int) -> float:
    obs = venv.reset()
    outcomes: list[bool] = []
    while len(outcomes) < episodes:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = venv.step(action)
        outcomes += [infos[i]["is_success"] for i in np.flatnonzero(dones)]
    return float(np.mean(outcomes[:episodes]))


@pytest.mark.slow
def test_sb3_ppo_learns_ball2d_reaching_through_the_batched_env():
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    torch.set_num_threads(1)
    task = TaskSpec.from_dict({**default_base_task().to_dict(), "random_level": 0.5})
    venv = CalnetVecEnv(task, num_envs=32, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=512, n_epochs=5, device="cpu", seed=0, verbose=0)
    model.set_logger(Logger(None, []))  # SB3 would make a /tmp/SB3-* folder each learn()
    before = success_rate(model, CalnetVecEnv(task, num_envs=32, seed=1000), 64)
    model.learn(60_000)
    after = success_rate(model, CalnetVecEnv(task, num_envs=32, seed=1000), 128)
    assert after >= 0.9 and after > before + 0.3


def test_sb3_adapter_follows_the_vecenv_contract():
    from stable_baselines3.common.vec_env import VecMonitor

    task = TaskSpec.from_dict({"robot": "ball2d", "max_episode_steps": 5, "attributes": [{"name": "reaching"}, {"name": "obstacle"}]})
    venv = CalnetVecEnv(task, num_envs=4, seed=0)
    assert venv.observation_space.shape == (12 + 13,) and venv.action_space.shape == (2,)
    first = venv.reset()
    assert first.shape == (4, 25) and first.dtype == np.float32
    other = CalnetVecEnv(task, num_envs=4, seed=0)
    other.reset()
    venv.seed(7)
    other.seed(7)
    seeded = venv.reset()
    np.testing.assert_array_equal(seeded, other.reset())  # seed() reaches the next reset
    assert not np.array_equal(seeded, first)
    monitor = VecMonitor(venv)
    monitor.reset()
    for t in range(5):
        obs, rewards, dones, infos = monitor.step(np.zeros((4, 2)))
    assert dones.all() and rewards.shape == (4,)
    assert all(info["TimeLimit.truncated"] for info in infos)  # the time limit, not a terminal state
    assert all(info["terminal_observation"].shape == (25,) for info in infos)
    assert all(info["episode"]["l"] == 5 for info in infos)
    assert all(isinstance(info["violated"], bool) for info in infos)
    assert venv.env_is_wrapped(object) == [False] * 4 and venv.get_attr("num_envs") == [4] * 4
