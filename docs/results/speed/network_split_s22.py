"""One-off: the lean update in two processes, split by data (today's ``workers = 2``: each process
takes half of every minibatch and the gradients are averaged) or by networks (a prototype: one
process updates the policy on whole minibatches, the other the value network, exchanging only
their squared gradient norms and the policy's KL each minibatch), timed in alternating blocks.

    python docs/results/speed/network_split_s22.py [ROUNDS]

The rollout is ``update_gather_s19.py``'s (64 envs x 64 steps, 10 epochs, minibatch 1024, 64-64
tanh, no gate). The prototype covers only that case (no gate, no value clipping, no target KL)
and does not exchange the weights after the update (one copy of about 10,000 floats an
iteration, not timed here); it is for timing, not for training.
"""

import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from update_gather_s19 import case

from calnet_core.learn.group import channel_sizes, context, join_group, make_group
from calnet_core.learn.lean import LeanUpdater
from calnet_core.learn.ppo import PPOConfig, Rollout


def half(rollout: Rollout, adv: torch.Tensor, ret: torch.Tensor, rank: int):
    """This rank's envs of the rollout, as a data-parallel worker steps them."""
    n = rollout.actions.shape[1] // 2
    cut = slice(rank * n, (rank + 1) * n)
    fields = {k: getattr(rollout, k)[:, cut].contiguous() for k in rollout.__dataclass_fields__}
    return Rollout(**fields), adv[:, cut].contiguous(), ret[:, cut].contiguous()


def split_update(up: LeanUpdater, part: str, group, rollout: Rollout, adv, ret, cfg: PPOConfig, gen) -> None:
    """The lean update's arithmetic, one network per process."""
    flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731
    p_in, v_in, acts = flat(rollout.policy_in), flat(rollout.value_in), flat(rollout.actions)
    old_logp, adv, ret = flat(rollout.log_probs), flat(adv), flat(ret)
    n, m, eps = p_in.shape[0], cfg.minibatch_size, cfg.clip_range
    log_std, grad = up.policy.log_std, up.flat.grad
    action_size = acts.shape[1]
    box = np.zeros(2, dtype=np.float32)
    with torch.no_grad():
        for _ in range(cfg.epochs):
            order = torch.randperm(n, generator=gen)
            if part == "policy":
                e_p, e_a, e_adv, e_lp = (torch.index_select(t, 0, order) for t in (p_in, acts, adv, old_logp))
            else:
                e_v, e_ret = (torch.index_select(t, 0, order) for t in (v_in, ret))
            for start in range(0, n - m + 1, m):
                mb = slice(start, start + m)
                grad.zero_()
                kl = 0.0
                if part == "policy":
                    mb_adv = e_adv[mb]
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                    outs = up.mean_mlp.forward(e_p[mb])
                    mean = outs[-1]
                    inv_std = torch.exp(-log_std)
                    z = (e_a[mb] - mean) * inv_std
                    z2 = z.square()
                    logp = (-0.5 * z2 - log_std).sum(-1) - 0.5 * action_size * math.log(2 * math.pi)
                    log_ratio = logp - e_lp[mb]
                    ratio = log_ratio.exp()
                    clipped = ratio.clamp(1 - eps, 1 + eps)
                    neg_adv = -mb_adv
                    unclipped_term, clipped_term = neg_adv * ratio, neg_adv * clipped
                    surrogate = torch.maximum(unclipped_term, clipped_term)
                    active = (unclipped_term >= clipped_term) | ((ratio >= 1 - eps) & (ratio <= 1 + eps))
                    d_logp = torch.where(active, neg_adv, 0.0) * ratio / m
                    d_mean = (d_logp[:, None] * z) * inv_std
                    log_std.grad.copy_((d_logp[:, None] * (z2 - 1.0)).sum(0) - cfg.ent_coef)
                    up.mean_mlp.backward(outs, d_mean)
                    ratio_minus_one = ratio - 1
                    approx_kl = (ratio_minus_one - log_ratio).mean()
                    stats = torch.stack([surrogate.mean(), approx_kl, (ratio_minus_one.abs() > eps).float().mean()])
                    kl = float(approx_kl)
                else:
                    outs = up.value_mlp.forward(e_v[mb])
                    err = outs[-1].squeeze(-1) - e_ret[mb]
                    stats = 0.5 * err.square().mean()
                    up.value_mlp.backward(outs, (cfg.vf_coef / m) * err[:, None])
                box[0], box[1] = float(torch.linalg.vector_norm(grad)) ** 2, kl
                both = group.allgather("grad", box)
                norm = math.sqrt(float(both[0, 0]) + float(both[1, 0]))
                grad.mul_(min(cfg.max_grad_norm / (norm + 1e-6), 1.0))
                up.optimizer.step()
                del stats


def run(rank: int, handles, rounds: int, out, group=None) -> None:
    torch.set_num_threads(1)
    group = group if group is not None else join_group(rank, 2, handles)
    policy, value, rollout, adv, ret = case(False)
    full = PPOConfig(num_envs=64, rollout_steps=64, minibatch_size=1024, epochs=10)
    local = PPOConfig(num_envs=32, rollout_steps=64, minibatch_size=512, epochs=10)
    data_up = LeanUpdater(*case(False)[:2], full.learning_rate, group)
    net_up = LeanUpdater(policy, value, full.learning_rate)
    mine = half(rollout, adv, ret, rank)
    part = "policy" if rank == 0 else "value"
    times: dict[str, list[float]] = {"data": [], "networks": []}
    for r in range(rounds + 1):
        for mode in ("data", "networks") if r % 2 == 0 else ("networks", "data"):
            group.barrier()
            t0 = time.perf_counter()
            if mode == "data":
                data_up.update(*mine, local, torch.Generator().manual_seed(r + 1000 * rank))
            else:
                split_update(net_up, part, group, rollout, adv, ret, full, torch.Generator().manual_seed(r))
            group.barrier()
            if r:  # the first round is untimed: allocations
                times[mode].append(time.perf_counter() - t0)
    if out is not None:
        ratios = [d / s for d, s in zip(times["data"], times["networks"], strict=True)]
        print(f"two processes, 64 envs x 64 steps, minibatch 1024, 10 epochs, 64-64 tanh, {rounds} rounds")
        print(f"  split by data (workers = 2 today): {statistics.median(times['data']) * 1e3:.1f} ms an update (median)")
        print(f"  split by networks (prototype):     {statistics.median(times['networks']) * 1e3:.1f} ms")
        print(f"  data / networks per round: median {statistics.median(ratios):.2f}x [{min(ratios):.2f}, {max(ratios):.2f}]")


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    grad_size = sum(p.numel() for net in case(False)[:2] for p in net.parameters())
    group, handles = make_group(2, channel_sizes(grad_size, 64, 4096))
    worker = context().Process(target=run, args=(1, handles, rounds, None), daemon=True)
    worker.start()
    group.peers.append(worker)
    run(0, handles, rounds, sys.stdout, group)
    worker.join()


if __name__ == "__main__":
    main()
