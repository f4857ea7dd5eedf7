"""The lean update before and after gathering each epoch's buffers once (commit 300e8f6), interleaved.

    python docs/results/speed/update_gather_s19.py [ROUNDS] [--gate] [--envs N] [--before COMMIT]

Loads the lean update as it was at 7e58954 (or COMMIT; from git, so run it in a checkout) beside the current
one, gives both the same ball2d-sized rollout (64 envs x 64 steps, minibatch 1024, 10 epochs, 64-64
tanh), after one untimed update of each times one update of each per round in alternating order, and prints the per-round ratio
(old time / new time) with its median and range, and whether the two left the same parameters.
"""

import copy
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from calnet_core.learn import lean
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet

ROOT = Path(__file__).resolve().parents[3]
BEFORE = sys.argv[sys.argv.index("--before") + 1] if "--before" in sys.argv else "7e58954"


def load_source(source: str, name: str):
    """A module made from ``source`` (it keeps its code once loaded)."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{name}.py"
        path.write_text(source)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def old_lean():
    source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{BEFORE}:calnet_core/learn/lean.py"], check=True, capture_output=True, text=True
    ).stdout
    return load_source(source, "lean_before")


def case(gate: bool, steps: int = 64, envs: int = 64, obs: int = 8, act: int = 2):
    torch.manual_seed(0)
    net = NetConfig(gate=gate)
    policy = GaussianPolicy(obs + act, act, net, gate_inputs=obs) if gate else GaussianPolicy(obs, act, net)
    width = obs + act if gate else obs
    value = ValueNet(width, net)
    rollout = Rollout.empty(steps, envs, width, width, act)
    rollout.policy_in.normal_()
    rollout.value_in.copy_(rollout.policy_in)
    with torch.no_grad():
        mean = policy(rollout.policy_in)
        rollout.actions.copy_(mean + 0.6 * torch.randn_like(mean))
        rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0])
        rollout.values.copy_(value(rollout.value_in))
    return policy, value, rollout, torch.randn(steps, envs), torch.randn(steps, envs)


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 12
    gate = "--gate" in sys.argv
    envs = int(sys.argv[sys.argv.index("--envs") + 1]) if "--envs" in sys.argv else 64
    steps = max(8, 4096 // envs)  # train_speed.py's settings
    torch.set_num_threads(1)
    cfg = PPOConfig(num_envs=envs, rollout_steps=steps, minibatch_size=1024, epochs=10)
    policy, value, rollout, adv, ret = case(gate, steps, envs)
    before = old_lean()
    nets = {"before": (copy.deepcopy(policy), copy.deepcopy(value)), "after": (policy, value)}
    updaters = {
        "before": before.LeanUpdater(*nets["before"], cfg.learning_rate),
        "after": lean.LeanUpdater(*nets["after"], cfg.learning_rate),
    }
    for updater in updaters.values():  # one untimed update each: the first pays for allocations
        updater.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(rounds))
    times: dict[str, list[float]] = {"before": [], "after": []}
    for r in range(rounds):
        for name in ("before", "after") if r % 2 == 0 else ("after", "before"):
            t0 = time.perf_counter()
            updaters[name].update(rollout, adv, ret, cfg, torch.Generator().manual_seed(r))
            times[name].append(time.perf_counter() - t0)
    ratios = [b / a for b, a in zip(times["before"], times["after"], strict=True)]
    same = all(torch.equal(p, q) for p, q in zip(updaters["before"].flat, updaters["after"].flat, strict=True))
    print(f"lean update, {envs} envs x {steps} steps, minibatch 1024, 10 epochs, gate={gate}, {rounds} rounds")
    print(f"  before {statistics.median(times['before']) * 1e3:.1f} ms, after {statistics.median(times['after']) * 1e3:.1f} ms (medians)")
    print(f"  before / after per round: median {statistics.median(ratios):.2f}x [{min(ratios):.2f}, {max(ratios):.2f}]")
    print(f"  the same parameters after {rounds + 1} updates: {same}")


if __name__ == "__main__":
    main()
