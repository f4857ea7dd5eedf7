"""The readable PPO update, with autograd and torch's Adam: the oracle that
``calnet_core.learn.lean.LeanUpdater`` (the update calnet runs) is checked against.

It is the clipped-surrogate update of CleanRL's ``ppo_continuous_action.py`` and SB3's
``PPO.train()``, plus a compensate module's two regularizers; tests/test_lean.py runs both on the
same rollouts and compares losses, statistics and weights.
"""

from __future__ import annotations

import numpy as np
import torch

from calnet_core.learn.ppo import PPOConfig, Rollout, explained_variance
from calnet_core.policy.nets import GaussianPolicy, ValueNet, gaussian_log_prob


def ppo_update(
    policy: GaussianPolicy,
    value: ValueNet,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    advantages: torch.Tensor,
    returns: torch.Tensor,
    config: PPOConfig,
    generator: torch.Generator,
    gate_sparsity: float = 0.0,
    output_l2: float = 0.0,
) -> dict[str, float]:
    """``config.epochs`` passes of clipped-surrogate minibatch updates over one rollout.

    ``gate_sparsity`` adds ``gate_sparsity * mean g(s)`` to the loss of a gated policy: the gate
    closes wherever opening it does not pay in advantage. ``output_l2`` adds
    ``output_l2 * mean ||mean action||^2``: a compensate module's output is pulled to zero
    wherever the advantage does not hold it up."""
    flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731 - (T, N, ...) -> (T*N, ...)
    p_in, v_in, acts = flat(rollout.policy_in), flat(rollout.value_in), flat(rollout.actions)
    old_logp, old_v, adv, ret = flat(rollout.log_probs), flat(rollout.values), flat(advantages), flat(returns)
    n = p_in.shape[0]
    params = [*policy.parameters(), *value.parameters()]
    stats: dict[str, list[float]] = {"policy_loss": [], "value_loss": [], "entropy": [], "approx_kl": [], "clip_fraction": []}
    stop = False
    for _ in range(config.epochs):
        order = torch.randperm(n, generator=generator)
        for start in range(0, n - config.minibatch_size + 1, config.minibatch_size):
            idx = order[start : start + config.minibatch_size]
            mean, gate = policy.mean_and_gate(p_in[idx])
            logp = gaussian_log_prob(mean, policy.log_std, acts[idx])
            log_ratio = logp - old_logp[idx]
            ratio = log_ratio.exp()
            mb_adv = adv[idx]
            if config.normalize_advantages:
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
            surrogate = torch.max(-mb_adv * ratio, -mb_adv * ratio.clamp(1 - config.clip_range, 1 + config.clip_range))
            policy_loss = surrogate.mean()
            v = value(v_in[idx])
            if config.clip_value is not None:
                v_clipped = old_v[idx] + (v - old_v[idx]).clamp(-config.clip_value, config.clip_value)
                value_loss = 0.5 * torch.max((v - ret[idx]).square(), (v_clipped - ret[idx]).square()).mean()
            else:
                value_loss = 0.5 * (v - ret[idx]).square().mean()
            entropy = policy.entropy()
            loss = policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy
            if gate is not None:
                stats.setdefault("gate", []).append(float(gate.detach().mean()))
                if gate_sparsity:
                    loss = loss + gate_sparsity * gate.mean()
            if output_l2:
                loss = loss + output_l2 * mean.square().sum(-1).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                approx_kl = float(((ratio - 1) - log_ratio).mean())  # the low-variance k3 estimator
                stats["approx_kl"].append(approx_kl)
                stats["clip_fraction"].append(float(((ratio - 1).abs() > config.clip_range).float().mean()))
            stats["policy_loss"].append(policy_loss.item())
            stats["value_loss"].append(value_loss.item())
            stats["entropy"].append(entropy.item())
            if config.target_kl is not None and approx_kl > 1.5 * config.target_kl:
                stop = True
                break
        if stop:
            break
    out = {k: float(np.mean(v)) for k, v in stats.items()}
    out["explained_variance"] = explained_variance(old_v, ret)
    return out
