"""The PPO update alone: the lean update (calnet_core.learn.lean) against the reference (autograd,
per-parameter Adam), the same rollout and minibatch order, interleaved in one process.

    python benchmarks/update_speed.py [--repeats 4]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import torch

from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ppo_oracle import ppo_update


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=4, help="updates of each kind; the fastest counts")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for gate in (False, True):
        for minibatch in (1024, 256):
            torch.manual_seed(0)
            net = NetConfig(gate=gate)
            policy, value = GaussianPolicy(12, 2, net, gate_inputs=10), ValueNet(12, net)
            rollout = Rollout.empty(64, 64, 12, 12, 2)
            rollout.policy_in.normal_()
            rollout.value_in.normal_()
            rollout.actions.normal_()
            with torch.no_grad():
                rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0])
            adv, ret = torch.randn(64, 64), torch.randn(64, 64)
            cfg = PPOConfig(minibatch_size=minibatch)
            ref_policy, ref_value = copy.deepcopy(policy), copy.deepcopy(value)
            optimizer = torch.optim.Adam([*ref_policy.parameters(), *ref_value.parameters()], lr=3e-4, eps=1e-5, fused=True)
            lean = LeanUpdater(policy, value, 3e-4)
            ref, ours = [], []
            for k in range(args.repeats):
                start = time.perf_counter()
                ppo_update(ref_policy, ref_value, optimizer, rollout, adv, ret, cfg, torch.Generator().manual_seed(k))
                ref.append(time.perf_counter() - start)
                start = time.perf_counter()
                lean.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(k))
                ours.append(time.perf_counter() - start)
            print(
                f"64 envs x 64 steps, 10 epochs, minibatch {minibatch:4}, gate {gate!s:5}: reference "
                f"{min(ref) * 1000:6.1f} ms, lean {min(ours) * 1000:6.1f} ms, {min(ref) / min(ours):.2f}x"
            )


if __name__ == "__main__":
    main()
