"""The lean update's two kernel choices, each against the plain one, interleaved in one process:
tanh as 2 sigmoid(2z) - 1 instead of ``torch.tanh``, and a first layer's weight gradient as
(x^T d)^T instead of d^T x. Prints the median time of a whole update (64 envs x 64 steps, 10
epochs) and how far each lands from the reference update (autograd) after one update.

    python benchmarks/lean_kernels.py [--repeats 8]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

from calnet_core.learn.lean import _MLP, LeanUpdater
from calnet_core.learn.ppo import PPOConfig, Rollout
from calnet_core.policy.nets import GaussianPolicy, NetConfig, ValueNet

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ppo_oracle import ppo_update


class PlainMLP(_MLP):
    """The lean update's MLP with ``torch.tanh`` and d^T x for every layer (the last release's)."""

    def hidden(self, i: int, x: torch.Tensor) -> torch.Tensor:
        y = torch.addmm(self.biases[i], x, self.weights_t[i])
        return y.tanh_() if self.tanh else y.clamp_(min=0.0)

    @staticmethod
    def weight_grad(lin: nn.Linear, x: torch.Tensor, d: torch.Tensor) -> None:
        torch.mm(d.t(), x, out=lin.weight.grad)


def updater(policy: GaussianPolicy, value: ValueNet, plain: bool) -> LeanUpdater:
    up = LeanUpdater(policy, value, 3e-4)
    if plain:
        up.mean_mlp, up.value_mlp = PlainMLP(policy.mean), PlainMLP(value.net)
        up.gate_mlp = PlainMLP(policy.gate) if policy.gate is not None else None
    return up


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=8, help="updates of each kind; the median counts")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for gate in (False, True):
        for minibatch in (1024, 512, 256):
            torch.manual_seed(0)
            net = NetConfig(gate=gate)
            policy, value = GaussianPolicy(12, 2, net, gate_inputs=10), ValueNet(12, net)
            rollout = Rollout.empty(64, 64, 12, 12, 2)
            for t in (rollout.policy_in, rollout.value_in, rollout.actions):
                t.normal_()
            with torch.no_grad():
                rollout.log_probs.copy_(policy.log_prob(rollout.policy_in, rollout.actions)[0])
            adv, ret = torch.randn(64, 64), torch.randn(64, 64)
            cfg = PPOConfig(minibatch_size=minibatch)
            nets = {k: (copy.deepcopy(policy), copy.deepcopy(value)) for k in ("plain", "lean", "reference")}
            # one update each from the same start and minibatch order: the distance to the reference
            ref_p, ref_v = nets["reference"]
            optimizer = torch.optim.Adam([*ref_p.parameters(), *ref_v.parameters()], lr=3e-4, eps=1e-5, fused=True)
            ppo_update(ref_p, ref_v, optimizer, rollout, adv, ret, cfg, torch.Generator().manual_seed(0))
            reference = torch.cat([q.detach().reshape(-1) for q in [*ref_p.parameters(), *ref_v.parameters()]])
            ups = {k: updater(*nets[k], plain=k == "plain") for k in ("plain", "lean")}
            dist = {}
            for k, up in ups.items():
                up.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(0))
                dist[k] = float((up.flat.detach() - reference).abs().max())
            times: dict[str, list[float]] = {k: [] for k in ups}
            for r in range(args.repeats):
                for k, up in ups.items():
                    start = time.perf_counter()
                    up.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(r + 1))
                    times[k].append(time.perf_counter() - start)
            plain, lean = (statistics.median(times[k]) for k in ("plain", "lean"))
            print(
                f"gate {gate!s:5}  minibatch {minibatch:4d}: plain kernels {plain * 1e3:6.1f} ms, these {lean * 1e3:6.1f} ms, "
                f"{plain / lean:.2f}x; largest parameter difference to the reference after one update: plain "
                f"{dist['plain']:.1e}, these {dist['lean']:.1e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
