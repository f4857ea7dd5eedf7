"""calnet's PPO against Stable-Baselines3's with RL Zoo's tuned hyperparameters, on a Gymnasium
MuJoCo task: the same settings for both learners (examples/configs/hopper_rl_zoo.toml is RL Zoo's
Hopper-v3 entry), each trained for the budget and then evaluated on the same deterministic
episodes. RL Zoo's published number (benchmark.md, one run on Hopper-v3 with mujoco-py) is the
context, not the baseline: the baseline is SB3 on the same env, machine and evaluation.

    python benchmarks/rl_zoo_peer.py calnet [--seed 0] [--steps 1000000] [--set net.init=torch]
    python benchmarks/rl_zoo_peer.py sb3 [--seed 0] [--steps 1000000]

Each prints one JSON line: the learner, the seed, steps, training seconds and the evaluation's
mean return (and its spread) over ``--episodes`` episodes. One torch thread each, so that the two
can run side by side on two cores.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

HERE = Path(__file__).parent.parent
CONFIG = HERE / "examples" / "configs" / "hopper_rl_zoo.toml"
EVAL_SEED = 10_000
RL_ZOO = {"Hopper-v3": 2410.435}  # RL Zoo benchmark.md, PPO, 1M steps, one run


def calnet(env_id: str, seed: int, steps: int, episodes: int, out: Path, sets: list[str]) -> tuple[float, list[float]]:
    from calnet_core.learn.config import TrainConfig, defaults_for
    from calnet_core.learn.train import train_gym

    cfg = TrainConfig.load(
        CONFIG, [f"seed={seed}", f"total_steps={steps}", "checkpoint_every=0", f"env_id='{env_id}'", *sets], defaults_for("ppo")
    )
    start = time.perf_counter()
    module = train_gym(cfg, out, progress=False).module
    seconds = time.perf_counter() - start
    env = gym.make(env_id)
    low, high = np.asarray(module.meta.action_low), np.asarray(module.meta.action_high)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + k)
        total, done = 0.0, False
        while not done:
            a = module.act(torch.as_tensor(obs, dtype=torch.float32)[None], deterministic=True)[0].clamp(-1, 1).numpy()
            obs, r, term, trunc, _ = env.step(low + (a + 1.0) * 0.5 * (high - low))
            total, done = total + float(r), term or trunc
        returns.append(total)
    return seconds, returns


def sb3(env_id: str, seed: int, steps: int, episodes: int) -> tuple[float, list[float]]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make(env_id)]), gamma=0.999)  # RL Zoo passes the algorithm's gamma
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=512,
        batch_size=32,
        n_epochs=5,
        gamma=0.999,
        gae_lambda=0.99,
        learning_rate=9.80828e-05,
        ent_coef=0.00229519,
        clip_range=0.2,
        max_grad_norm=0.7,
        vf_coef=0.835671,
        policy_kwargs={
            "log_std_init": -2,
            "ortho_init": False,
            "activation_fn": torch.nn.ReLU,
            "net_arch": {"pi": [256, 256], "vf": [256, 256]},
        },
        seed=seed,
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    venv.training, venv.norm_reward = False, False
    env = gym.make(env_id)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + k)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(venv.normalize_obs(obs[None]), deterministic=True)
            obs, r, term, trunc, _ = env.step(action[0])
            total, done = total + float(r), term or trunc
        returns.append(total)
    return seconds, returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("who", choices=["calnet", "sb3"])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="runs/rl_zoo_peer", help="calnet's run folder")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a change to calnet's config, as `calnet train --set` (e.g. net.init=torch, SB3's ortho_init=False)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.who == "calnet":
        seconds, returns = calnet(args.env, args.seed, args.steps, args.episodes, Path(args.out) / f"seed_{args.seed}", args.set)
    else:
        seconds, returns = sb3(args.env, args.seed, args.steps, args.episodes)
    print(
        json.dumps(
            {
                "who": args.who,
                "env": args.env,
                "seed": args.seed,
                "steps": args.steps,
                "set": args.set,
                "train_seconds": round(seconds, 1),
                "episodes": args.episodes,
                "mean_return": round(statistics.mean(returns), 1),
                "std_return": round(statistics.pstdev(returns), 1),
                "min_return": round(min(returns), 1),
                "rl_zoo_v3": RL_ZOO.get(args.env.replace("-v5", "-v3")),
            }
        )
    )


if __name__ == "__main__":
    main()
