"""One-off (session 25): the parts that session 25 trimmed, timed alone on one torch thread.

- the lean update's policy step and value step on one minibatch of 1,024 rows (ball2d reaching's
  sizes: 12 inputs, 2 actions, 64-64 tanh), the fastest of five rounds of 300 calls each;
- ``Collector.collect`` per step call at 32 envs (a two-worker run's share of 64) and at 64 envs,
  acting with the shipped trained base (so that episodes end and reset as in training), the fastest
  of five rounds of four rollouts of 64 steps.

It times whatever ``calnet_core`` imports, so the same script times a commit's code put first on
PYTHONPATH (a git worktree) against the checkout; alternate the two, as the machine drifts:

    python docs/results/speed/step_parts_s25.py
    PYTHONPATH=TREE python docs/results/speed/step_parts_s25.py
"""

import time
from pathlib import Path

import torch

import calnet_core
from calnet_core.learn.collector import Collector
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.ppo import PPOConfig
from calnet_core.policy.module import PolicyModule
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet
from calnet_core.tasks.env import BatchEnv

BASE = Path(__file__).resolve().parents[3] / "examples" / "modules" / "ball2d_base.safetensors"


def best_us(fn, calls: int, rounds: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls * 1e6)
    return best


def update_steps() -> tuple[float, float]:
    """The policy step and the value step of one 1,024-row minibatch, in us."""
    import inspect

    torch.manual_seed(0)
    obs, act, m = 12, 2, 1024
    policy, value = GaussianPolicy(obs, act, NetConfig()), ValueNet(obs, NetConfig())
    updater = LeanUpdater(policy, value, 3e-4)
    config = PPOConfig(num_envs=64, rollout_steps=64, minibatch_size=m, epochs=10)
    x, a, adv, logp, ret = torch.randn(m, obs), torch.randn(m, act), torch.randn(m), torch.randn(m), torch.randn(m)
    extra: tuple = ()
    if "stats" in inspect.signature(updater._policy_step).parameters:  # after session 25: rows to keep
        from calnet_core.learn.lean import _Stats

        extra = (_Stats(4, m, act, False, True, False), 0)
    with torch.no_grad():
        return (
            best_us(lambda: updater._policy_step(x, a, adv, logp, config, 0.0, 0.0, *extra), 300),
            best_us(lambda: updater._value_step(x, ret, None, config, *extra), 300),
        )


def collect_call(envs: int) -> float:
    """``Collector.collect`` per step call, in us."""
    module = PolicyModule.load(BASE)
    module.train()
    module.requires_grad_(True)  # as in training: the rollout acts with parameters that require grad
    config = TrainConfig.load(None, ["curriculum.enabled=false", f"ppo.num_envs={envs}", "ppo.rollout_steps=64"], defaults_for("base"))
    env = BatchEnv(default_base_task("ball2d"), envs, seed=0, nthread=1)
    collector = Collector(env, module, config.ppo, config.compensate, config.seed, None, torch.Generator().manual_seed(0))
    for _ in range(2):
        collector.collect(1.0, 0.0)
    return best_us(lambda: collector.collect(1.0, 0.0), 4) / 64


def main() -> None:
    torch.set_num_threads(1)
    policy_us, value_us = update_steps()
    print(f"calnet_core from {Path(calnet_core.__file__).parent}")
    print(f"  lean policy step {policy_us:7.0f} us, value step {value_us:6.0f} us (1,024 rows)")
    for envs in (32, 64):
        print(f"  collect, {envs} envs: {collect_call(envs):6.0f} us a step call")


if __name__ == "__main__":
    main()
