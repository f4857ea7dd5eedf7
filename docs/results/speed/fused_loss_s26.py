"""One-off (session 26), a what-if for a compiled core: the lean update's policy step with its
loss's elementwise part (log-probability, ratio, clipped surrogate, d log pi, d mean and log_std's
gradient: about twenty torch ops over the minibatch) fused into one C++ loop, compiled here with
``torch.utils.cpp_extension`` (needs ninja and a C++ compiler; not a dependency of calnet). The
networks' forward and backward stay torch's. It checks the fused step's gradient against the lean
step's and times both on one 1,024-row minibatch (ball2d reaching's sizes, one torch thread).

    pip install ninja; python docs/results/speed/fused_loss_s26.py
"""

from __future__ import annotations

import math
import time

import torch
from torch.utils.cpp_extension import load_inline

from calnet_core.lean import LeanUpdater, _Stats
from calnet_core.nets import GaussianPolicy, NetConfig, ValueNet
from calnet_core.ppo import PPOConfig

SOURCE = r"""
#include <torch/extension.h>
#include <cmath>

// mu, a: (m, k) float32; log_std: (k,); old_logp, neg_adv: (m,); out: d_mu (m, k), d_log_std (k,),
// and the statistics' rows log_ratio, ratio, surrogate (m,)
void fused_loss(torch::Tensor mu, torch::Tensor a, torch::Tensor log_std, torch::Tensor old_logp,
                torch::Tensor neg_adv, double eps, torch::Tensor d_mu, torch::Tensor d_log_std,
                torch::Tensor log_ratio, torch::Tensor ratio, torch::Tensor surrogate) {
  const int64_t m = mu.size(0), k = mu.size(1);
  const float* pm = mu.data_ptr<float>(); const float* pa = a.data_ptr<float>();
  const float* ls = log_std.data_ptr<float>(); const float* olp = old_logp.data_ptr<float>();
  const float* na = neg_adv.data_ptr<float>();
  float* dm = d_mu.data_ptr<float>(); float* dls = d_log_std.data_ptr<float>();
  float* lr = log_ratio.data_ptr<float>(); float* r = ratio.data_ptr<float>(); float* s = surrogate.data_ptr<float>();
  float inv_std[16], sum_ls = 0.f;
  for (int64_t j = 0; j < k; ++j) { inv_std[j] = std::exp(-ls[j]); dls[j] = 0.f; sum_ls += ls[j]; }
  const float c = 0.5f * k * std::log(2.0f * static_cast<float>(M_PI));
  const float lo = 1.0f - static_cast<float>(eps), hi = 1.0f + static_cast<float>(eps);
  for (int64_t i = 0; i < m; ++i) {
    float z2sum = 0.f, z[16];
    for (int64_t j = 0; j < k; ++j) { z[j] = (pa[i * k + j] - pm[i * k + j]) * inv_std[j]; z2sum += z[j] * z[j]; }
    const float logp = -0.5f * z2sum - sum_ls - c;
    lr[i] = logp - olp[i];
    r[i] = std::exp(lr[i]);
    const float unclipped = na[i] * r[i], clipped = na[i] * std::min(std::max(r[i], lo), hi);
    s[i] = std::max(unclipped, clipped);
    const float d_logp = unclipped >= clipped ? unclipped / m : 0.f;
    for (int64_t j = 0; j < k; ++j) {
      dm[i * k + j] = d_logp * z[j] * inv_std[j];
      dls[j] += d_logp * (z[j] * z[j] - 1.f);
    }
  }
}
"""


def fused_step(updater: LeanUpdater, kernel, x, a, mb_adv, old_logp, config, stats: _Stats, row: int,
               d_mu: torch.Tensor) -> None:
    """``LeanUpdater._policy_step`` without a gate, output_l2 or ent_coef, its loss fused."""
    neg_adv = (mb_adv.mean() - mb_adv) / (mb_adv.std() + 1e-8)
    outs = updater.mean_mlp.forward(x)
    log_std = updater.policy.log_std
    kernel.fused_loss(outs[-1], a, log_std.detach(), old_logp, neg_adv, config.clip_range, d_mu, log_std.grad,
                      stats.log_ratio[row], stats.ratio[row], stats.surrogate[row])
    updater.mean_mlp.backward(outs, d_mu)
    torch.add(log_std, 0.5 * math.log(2 * math.pi * math.e), out=stats.entropy[row])


def best_us(fn, calls: int = 300, rounds: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls * 1e6)
    return best


def main() -> None:
    torch.set_num_threads(1)
    kernel = load_inline("calnet_fused_loss_s26", cpp_sources=SOURCE, functions=["fused_loss"],
                         extra_cflags=["-O3", "-march=native"], verbose=False)
    torch.manual_seed(0)
    obs, act, m = 12, 2, 1024
    policy, value = GaussianPolicy(obs, act, NetConfig()), ValueNet(obs, NetConfig())
    updater = LeanUpdater(policy, value, 3e-4)
    config = PPOConfig(num_envs=64, rollout_steps=64, minibatch_size=m, epochs=10)
    x, a, adv = torch.randn(m, obs), torch.randn(m, act), torch.randn(m)
    with torch.no_grad():
        old_logp = policy.log_prob(x, a)[0] + 0.05 * torch.randn(m)  # ratios near 1, some clipped
        stats = _Stats(4, m, act, False, True, False)
        d_mu = torch.empty(m, act)
        updater._grad.zero_()
        updater._policy_step(x, a, adv, old_logp, config, 0.0, 0.0, stats, 0)
        lean_grad = updater.flat.grad.clone()
        updater._grad.zero_()
        fused_step(updater, kernel, x, a, adv, old_logp, config, stats, 1, d_mu)
        fused_grad = updater.flat.grad.clone()
        scale = lean_grad.abs().max().item()
        print(f"gradient: largest difference {(lean_grad - fused_grad).abs().max().item() / scale:.1e} of its "
              f"largest entry; surrogate rows equal within {(stats.surrogate[0] - stats.surrogate[1]).abs().max().item():.1e}")
        rounds = []
        for _ in range(3):
            lean = best_us(lambda: updater._policy_step(x, a, adv, old_logp, config, 0.0, 0.0, stats, 0))
            fused = best_us(lambda: fused_step(updater, kernel, x, a, adv, old_logp, config, stats, 1, d_mu))
            rounds.append((lean, fused))
        for lean, fused in rounds:
            print(f"1,024-row policy step: lean {lean:,.0f} us, loss fused {fused:,.0f} us ({lean / fused:.2f}x)")


if __name__ == "__main__":
    main()
